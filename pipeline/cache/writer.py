"""Stage two, `main(conf) -> Path`: fill a disparity cache, resumable and sharded over torchrun ranks.

Order of work, so that bad input never changes anything on disk and a kill at any moment is harmless:

1. Check everything first (sequences, cameras, every frame file, the checkpoint, an existing cache's
   identity and manifests, and each manifest's input fingerprint against the frames on disk: see
   `advo.pipeline.cache.layout`). Any problem: InputError, nothing written. A sequence whose input changed
   is refused (``on_changed_input="refuse"``, `advo cache`) or recomputed (``"recompute"``, `advo run`).
2. Rank 0 writes ``cache.json`` (once) and ``config.yaml``, and per sequence ``.partial/layout.json``
   and the preallocated ``image_<cam>.npy`` files (created under a temporary name, then renamed).
3. Every rank takes its share of the chunks not yet done (round robin over the pending chunks), runs
   the network one chunk per batch and ``pwrite``s the bytes at the chunk's offset; about every
   ``sync_seconds`` it fsyncs and then marks the written chunks in its own bitmap (atomic rename).
   Batches are always whole chunks, so each frame is computed in the same batch whatever the number
   of ranks or restarts: the bytes are identical.
4. After a barrier, rank 0 checks that every chunk is marked and writes ``manifest.json`` atomically:
   only then is the sequence visible as complete to `DisparityCache`.
"""
from __future__ import annotations

import datetime as _dt
import logging
import os
import shutil
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from advo.depth.engine import distributed as dist
from advo.depth.engine.config import save_config
from advo.depth.engine.device import resolve_device, set_cpu_threads
from advo.depth.errors import InputError
from advo.pipeline.cache import layout as L
from advo.pipeline.cache.config import CacheConfig
from advo.pipeline.cache.frames import FrameDataset, collate_frames, disparity_batch
from advo.pipeline.cache.model import Predictor, checkpoint_sha, depth_config, load_predictor, predictor_precision, training_rig
from advo.pipeline.cache.progress import RankProgress, chunk_range, load_done, n_chunks

log = logging.getLogger(__name__)


@dataclass
class _SeqPlan:
    seq: Any                     # pipeline.data.kitti.Sequence
    name: str
    frames: int
    cams_done: tuple[int, ...]   # already complete (from an existing manifest)
    cams_todo: tuple[int, ...]
    fingerprints: dict[str, str]  # cam -> input fingerprint (layout.input_fingerprint) of its frames + calib
    stale: bool = False          # an existing manifest of another input: recompute the sequence from scratch


CHANGED_INPUT = ("refuse", "recompute")


def main(conf: CacheConfig, predictor: Predictor | None = None, sequences: list | None = None,
         on_changed_input: str = "refuse", worker_start: str | None = None) -> Path:
    """Fill ``conf.out/disp-<sha12>-<W>x<H>[-pp]-<precision>`` and return that folder.

    ``predictor`` (optional) replaces the network loaded from ``conf.ckpt`` (tests, benchmarks, and
    `advo run`, which has loaded it already); the checkpoint file still names the cache. ``sequences``
    (optional) are already opened
    `advo.pipeline.data.kitti.Sequence` objects (image folders, decoded videos: `advo run`) used instead of
    ``conf.data``/``conf.seqs``. ``on_changed_input``: what to do with a cached sequence whose input
    fingerprint differs from the input's ("refuse": InputError; "recompute": compute it again, as
    `advo run` does with its own cache). ``worker_start``: how the decoding workers start (None: the platform's
    default, fork on Linux; "spawn" where the caller runs another thread, as `advo run`'s tracker: fork copies only
    the calling thread, and a lock another thread holds inside OpenCV would stay locked in the child forever).
    Under torchrun each rank calls this; all return the path.
    """
    if on_changed_input not in CHANGED_INPUT:
        raise ValueError(f"on_changed_input must be one of {CHANGED_INPUT}, got {on_changed_input!r}")
    _check_conf(conf, need_data=sequences is None)
    device = resolve_device(conf.device)
    set_cpu_threads(conf.threads)
    owns_group = not (torch.distributed.is_available() and torch.distributed.is_initialized())
    info = dist.init_distributed(device)
    try:
        return _run(conf, predictor, device, info, sequences, on_changed_input, worker_start)
    finally:
        if owns_group:
            dist.shutdown()


def _check_conf(conf: CacheConfig, need_data: bool = True) -> None:
    if not conf.ckpt:
        raise InputError("cache: no depth checkpoint given (--ckpt)")
    if need_data and not conf.data:
        raise InputError("cache: no data root given (--data)")
    if conf.batch_size < 1:
        raise InputError(f"cache: batch_size must be >= 1, got {conf.batch_size}")
    if not conf.cams or any(c not in (0, 1, 2, 3) for c in conf.cams):  # 0/1: KITTI's grey pair, promoted to RGB
        raise InputError(f"cache: cams must be among 0-3 (2, 3 colour; 0, 1 grey), got {list(conf.cams)}")
    if conf.size is not None and (len(conf.size) != 2 or min(conf.size) < 1):
        raise InputError(f"cache: size must be W H > 0, got {conf.size}")


def _run(conf: CacheConfig, predictor: Predictor | None, device: torch.device, info: dist.DistInfo,
         sequences: list | None = None, on_changed_input: str = "refuse", worker_start: str | None = None) -> Path:
    cams = tuple(dict.fromkeys(conf.cams))
    sequences = _open_sequences(conf, cams) if sequences is None else _check_sequences(sequences, cams, conf.data or "cache")
    sha = checkpoint_sha(conf.ckpt)
    if predictor is None:
        from advo.depth.engine.precision import resolve_precision

        precision = resolve_precision(conf.precision, device, conf.channels_last, inference=True)
        predictor = load_predictor(conf.ckpt, device, conf.post_process, precision)
    input_size = tuple(int(v) for v in predictor.input_size)
    out_size = tuple(int(v) for v in (conf.size or input_size))
    post_process = bool(getattr(predictor, "post_process", conf.post_process))
    precision = predictor_precision(predictor, conf.precision, device, conf.channels_last)  # bf16, fp32 bytes differ
    identity = {
        "format": L.FORMAT, "version": L.FORMAT_VERSION, "checkpoint_sha256": sha,
        "checkpoint": str(Path(conf.ckpt).resolve()), "depth_config": depth_config(predictor, conf.ckpt),
        "input_size": list(input_size), "output_size": list(out_size), "post_process": post_process,
        "dtype": L.DTYPE, "precision": precision, "unit": L.UNIT,
        "training_rig": training_rig(predictor, conf.ckpt),  # the baseline the disparities encode (depth.rig)
    }
    cache_dir = Path(conf.out) / L.cache_name(sha, out_size, post_process, precision)
    plans = _plan(cache_dir, identity, sequences, cams, (out_size[1], out_size[0]), on_changed_input)

    if info.is_main:
        if not (cache_dir / L.IDENTITY_FILE).is_file():
            L.write_json(cache_dir / L.IDENTITY_FILE, {**identity, "created": _now()})
    if precision == "int8" and getattr(predictor, "int8", False) is None and any(p.cams_todo for p in plans):
        from advo.pipeline.cache.calibration import calibrate_int8

        calibrate_int8(predictor, sequences, cams, input_size)  # the same frames on every rank and every resume
    if precision == "int8" and getattr(predictor, "int8", None) is not None:  # the manifests record what calibrated it
        identity["int8"] = getattr(predictor.int8, "provenance", {})
    predict = predictor.predict  # DisparityPredictor sets eval mode, precision and channels_last itself
    for plan in plans:
        if plan.cams_todo:
            _fill_sequence(conf, plan, cache_dir, identity, predict, device, info, worker_start)
        elif info.is_main:
            shutil.rmtree(cache_dir / plan.name / L.PARTIAL_DIR, ignore_errors=True)  # left by a kill after completion
    dist.barrier()
    if info.is_main:  # last: a run that fails leaves the config of the last complete one
        save_config(replace(conf, cams=cams, seqs=tuple(s.name for s in sequences), post_process=post_process,
                            precision=precision),
                    cache_dir / "config.yaml")
    log.info("disparity cache complete: %s", cache_dir)
    return cache_dir


def _open_sequences(conf: CacheConfig, cams: tuple[int, ...]) -> list[Any]:
    from advo.pipeline.data.kitti import open_sequence, sequence_names

    root = Path(conf.data)
    if not root.exists():
        raise InputError(f"{root}: data root not found")
    names = list(conf.seqs)
    if not names:
        names = sequence_names(root)  # odometry sequences/* or raw DATE/DATE_drive_*
        if not names:
            raise InputError(f"{root}: no sequences/* folders or raw drives; name the sequences with --seq")
    return _check_sequences([open_sequence(root, name) for name in names], cams, root)


def _check_sequences(sequences: list, cams: tuple[int, ...], root) -> list:
    """Every sequence has frames and every frame file of each camera; no sequence twice."""
    for seq in sequences:
        if len(seq) == 0:
            raise InputError(f"{root}: sequence {seq.name} has no frames")
        for cam in cams:
            if not seq.has_camera(cam):
                raise InputError(f"{root}: sequence {seq.name} has no camera {cam} (image_{cam})")
            _check_frames(seq, cam)
    if len({s.name for s in sequences}) != len(sequences):
        raise InputError(f"cache: sequence listed twice in {[s.name for s in sequences]}")
    return sequences


def _check_frames(seq, cam: int) -> None:
    """Every frame file exists, and numbered frames (KITTI's 000123.png) have no gap in the numbering."""
    paths = [Path(seq.image_path(i, cam)) for i in range(len(seq))]
    for i, path in enumerate(paths):
        if not path.is_file():
            raise InputError(f"{path}: frame {i} of sequence {seq.name} is missing")
    stems = [p.stem for p in paths]
    if all(s.isdigit() for s in stems):
        first = int(stems[0])
        for i, stem in enumerate(stems):
            if int(stem) != first + i:
                missing = paths[i].with_name(f"{first + i:0{len(stem)}d}{paths[i].suffix}")
                raise InputError(f"{missing}: frame missing from sequence {seq.name} (numbering jumps from "
                                 f"{stems[i - 1]} to {stem})")


def _fingerprint(seq, cam: int) -> str:
    """`layout.input_fingerprint` of camera ``cam``'s frame files and the sequence's calibration file."""
    files = [Path(seq.image_path(i, cam)) for i in range(len(seq))] if seq.has_camera(cam) else []
    calib = Path(str(getattr(getattr(seq, "calib", None), "source", "") or ""))
    if str(calib) and calib.is_file():
        files.append(calib)
    return L.input_fingerprint(getattr(seq, "path", "."), files) if files else "no frames"


def _plan(cache_dir: Path, identity: dict, sequences: list, cams: tuple[int, ...],
          shape: tuple[int, int], on_changed_input: str = "refuse") -> list[_SeqPlan]:
    """What is left to do per sequence; InputError (before any write) when the cache on disk disagrees."""
    if cache_dir.exists():
        ident = cache_dir / L.IDENTITY_FILE
        if ident.is_file():
            L.check_identity(L.read_json(ident, "cache identity"), identity, ident)
        elif any(not p.name.endswith(".tmp") for p in cache_dir.iterdir()):
            raise InputError(f"{cache_dir}: exists but is not a disparity cache (no {L.IDENTITY_FILE}); "
                             "use another --out")
    plans = []
    for seq in sequences:
        done: tuple[int, ...] = ()
        stale = False
        prints = {str(c): _fingerprint(seq, c) for c in cams}
        manifest_path = cache_dir / seq.name / L.MANIFEST_FILE
        if manifest_path.is_file():
            manifest = L.read_json(manifest_path, "sequence manifest")
            L.check_identity(manifest, identity, manifest_path)
            cached = {str(c) for c in manifest.get("cams", [])}
            stored = manifest.get("input_fingerprint") if isinstance(manifest.get("input_fingerprint"), dict) else {}
            prints.update({c: _fingerprint(seq, int(c)) for c in cached if c not in prints})
            changed = sorted(c for c in cached if stored.get(c) != prints[c])
            other = manifest.get("frames") != len(seq) or manifest.get("shape") != list(shape)
            if (changed or other) and on_changed_input == "recompute":
                log.warning("%s: cached from another input (%s); recomputing sequence %s", manifest_path,
                            manifest.get("source"), seq.name)
                stale = True
                prints = {str(c): prints[str(c)] for c in cams}
            elif changed:
                raise InputError(f"{manifest_path}: the input changed since it was cached (camera {', '.join(changed)} "
                                 f"frames or calibration differ in name, size or time; cached from "
                                 f"{manifest.get('source')}); use another --out, or delete {manifest_path.parent}")
            elif other:
                raise InputError(f"{manifest_path}: cached {manifest.get('frames')} frames of {manifest.get('shape')}, "
                                 f"the data has {len(seq)} of {list(shape)}: other data; use another --out")
            else:
                done = tuple(int(c) for c in manifest.get("cams", []))
        plans.append(_SeqPlan(seq, seq.name, len(seq), done, tuple(c for c in cams if c not in done), prints, stale))
    return plans


def _fill_sequence(conf: CacheConfig, plan: _SeqPlan, cache_dir: Path, identity: dict, predict,
                   device: torch.device, info: dist.DistInfo, worker_start: str | None = None) -> None:
    seq_dir = cache_dir / plan.name
    partial = seq_dir / L.PARTIAL_DIR
    height, width = identity["output_size"][1], identity["output_size"][0]
    if info.is_main:
        if plan.stale:  # another input's results: never let a kill leave them looking complete
            (seq_dir / L.MANIFEST_FILE).unlink(missing_ok=True)
            shutil.rmtree(partial, ignore_errors=True)
            for old in seq_dir.glob("image_*.npy"):
                if old.name not in {L.cam_file(c) for c in plan.cams_todo}:
                    old.unlink()
        _prepare_partial(partial, seq_dir, plan, conf.batch_size, (height, width))
    dist.barrier()
    chunk = int(L.read_json(partial / "layout.json", "cache layout")["chunk"])
    chunks = n_chunks(plan.frames, chunk)
    frame_bytes = height * width * np.dtype(L.DTYPE).itemsize

    for cam in plan.cams_todo:
        done = load_done(partial, cam, chunks)
        mine = np.flatnonzero(~done)[info.rank::info.world_size]
        log.info("%s image_%d: %d frames, %d of %d chunks left (rank %d/%d does %d)", plan.name, cam,
                 plan.frames, int((~done).sum()), chunks, info.rank, info.world_size, len(mine))
        if len(mine) == 0:
            continue
        progress = RankProgress(partial, cam, info.rank, done, conf.sync_seconds)
        path = seq_dir / L.cam_file(cam)
        offset = _data_offset(path)
        loader = torch.utils.data.DataLoader(
            FrameDataset(plan.seq, cam, identity["input_size"]),
            batch_sampler=[list(range(*chunk_range(int(k), chunk, plan.frames))) for k in mine],
            num_workers=conf.workers, collate_fn=collate_frames, pin_memory=device.type == "cuda",
            multiprocessing_context=worker_start if conf.workers > 0 else None)
        from tqdm import tqdm

        bar = tqdm(total=sum(chunk_range(int(k), chunk, plan.frames)[1] - chunk_range(int(k), chunk, plan.frames)[0]
                             for k in mine), desc=f"cache {plan.name} image_{cam}", unit="frame",
                   disable=None if info.is_main else True, leave=False)
        fd = os.open(path, os.O_RDWR)
        try:
            with torch.inference_mode():
                for indices, images in loader:
                    disp = disparity_batch(predict, images, (width, height), device)
                    data = disp.numpy().tobytes()
                    if len(data) != len(indices) * frame_bytes:
                        raise RuntimeError(f"chunk of {len(indices)} frames gave {len(data)} bytes")
                    os.pwrite(fd, data, offset + indices[0] * frame_bytes)
                    progress.add(indices[0] // chunk)
                    if progress.due():
                        progress.sync(fd)
                    bar.update(len(indices))
        finally:
            progress.sync(fd)  # also on an exception: the chunks written so far are kept (a kill skips this)
            os.close(fd)
            bar.close()
    dist.barrier()
    if info.is_main:
        _finish_sequence(partial, seq_dir, plan, identity, chunk, chunks, (height, width))


def _prepare_partial(partial: Path, seq_dir: Path, plan: _SeqPlan, chunk: int, shape: tuple[int, int]) -> None:
    """Layout (chunk size) and preallocated NPY files; reuse what a killed run left when it still fits."""
    layout_path = partial / "layout.json"
    todo_prints = {str(c): plan.fingerprints[str(c)] for c in plan.cams_todo}
    wanted = {"frames": plan.frames, "shape": list(shape), "chunk": chunk, "input_fingerprint": todo_prints}
    layout = L.read_json(layout_path, "cache layout") if layout_path.is_file() else None
    known = layout.get("input_fingerprint") if layout is not None and isinstance(layout.get("input_fingerprint"), dict) else {}
    if (layout is not None and (layout.get("frames"), layout.get("shape")) == (plan.frames, list(shape))
            and all(known.get(c, fp) == fp for c, fp in todo_prints.items())):  # a killed run of this same input
        if layout.get("chunk") != chunk:
            log.info("%s: resuming with the chunk size it was started with (%s, not %d)", plan.name,
                     layout.get("chunk"), chunk)
        if any(c not in known for c in todo_prints):
            L.write_json(layout_path, {**layout, "input_fingerprint": {**known, **todo_prints}})
    else:
        # no layout, or the state of other data: start this sequence's partial state over
        shutil.rmtree(partial, ignore_errors=True)
        L.write_json(layout_path, wanted)
    for stale in list(partial.glob(".*.tmp")) + list(seq_dir.glob(".*.tmp")):
        stale.unlink(missing_ok=True)
    for cam in plan.cams_todo:
        path = seq_dir / L.cam_file(cam)
        if path.is_file() and _npy_fits(path, (plan.frames, *shape)):
            continue
        for stale in partial.glob(f"image_{cam}.rank*.bin"):
            stale.unlink()  # progress without its data file means nothing
        tmp = seq_dir / f".{path.name}.tmp"
        array = np.lib.format.open_memmap(tmp, mode="w+", dtype=L.DTYPE, shape=(plan.frames, *shape))
        del array  # a sparse, zero-filled file of the final size
        os.replace(tmp, path)


def _npy_fits(path: Path, shape: tuple[int, ...]) -> bool:
    try:
        array = np.load(path, mmap_mode="r")
    except (ValueError, OSError):
        return False
    return array.shape == shape and array.dtype == np.dtype(L.DTYPE) and array.flags.c_contiguous


def _data_offset(path: Path) -> int:
    """Byte offset of frame 0 in an NPY file (after the magic and the header)."""
    with open(path, "rb") as handle:
        version = np.lib.format.read_magic(handle)
        if version == (1, 0):
            np.lib.format.read_array_header_1_0(handle)
        else:
            np.lib.format.read_array_header_2_0(handle)
        return handle.tell()


def _finish_sequence(partial: Path, seq_dir: Path, plan: _SeqPlan, identity: dict, chunk: int, chunks: int,
                     shape: tuple[int, int]) -> None:
    for cam in plan.cams_todo:
        done = load_done(partial, cam, chunks)
        if not done.all():
            raise RuntimeError(f"{seq_dir}: image_{cam} chunks {np.flatnonzero(~done)[:8].tolist()} not written "
                               "(a rank stopped early); run the same command again to resume")
    cams = sorted(set(plan.cams_done) | set(plan.cams_todo))
    manifest = {
        **{k: identity[k] for k in ("format", "version", "checkpoint_sha256", "checkpoint", "depth_config",
                                    "input_size", "output_size", "post_process", "dtype", "precision", "unit",
                                    "training_rig")},
        "sequence": plan.name, "frames": plan.frames, "shape": list(shape), "cams": cams,
        "files": {str(c): L.cam_file(c) for c in cams},
        "bytes_per_frame": shape[0] * shape[1] * np.dtype(L.DTYPE).itemsize,
        "chunk": chunk, "source": str(getattr(plan.seq, "path", "")),
        "input_fingerprint": {str(c): plan.fingerprints[str(c)] for c in cams},
        **({"int8": identity["int8"]} if "int8" in identity else {}),
        "created": _now(),
    }
    L.write_json(seq_dir / L.MANIFEST_FILE, manifest)
    shutil.rmtree(partial, ignore_errors=True)
    log.info("%s: %d frames cached (cams %s)", plan.name, plan.frames, cams)


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
