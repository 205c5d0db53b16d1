"""On-disk layout of a disparity cache: names, the identity file and the per-sequence manifests.

::

    OUT/disp-<sha12>-<W>x<H>[-pp]-<precision>/   named after what produced it (precision: fp32|bf16|fp16)
        cache.json          identity: format + version, checkpoint sha256, depth config, input/output
                            size, post-processing, dtype, precision, unit, the training rig the
                            disparities encode (``training_rig``: baseline_m, fx_over_width, from the
                            checkpoint's meta; null for an old checkpoint), creation time (written first)
        config.yaml         resolved CacheConfig of the latest complete run (written last)
        <seq>/
            image_2.npy     float16 (N, H, W) C-order NPY: np.load(mmap_mode="r") reads single frames
            image_3.npy     only with --cams 2 3
            manifest.json   written last, atomically: the listed cams of <seq> are complete; holds the
                            identity, and ``input``: the fingerprint of the frames it was computed from
            .partial/       resume state while a run is in progress (removed on completion)

Why NPY and not HDF5: h5py is not a dependency; an NPY file is one header plus a raw C-order array,
so frame i is the byte range ``offset + i * H * W * 2``: numpy memory-maps it (random access without
loading the sequence), any rank can ``pwrite`` its own frames in parallel without a library lock, and
a preallocated file has the same bytes whatever order the frames are filled in.

Input fingerprint (`input_fingerprint`): sha256 over the sorted (path relative to the sequence folder,
size, mtime_ns) of the camera's frame files and of the sequence's calibration file; ``os.stat`` only,
no image is read. A manifest whose fingerprint differs from the input's (another input with the same
sequence name and frame count, or frames replaced or touched) is not reused: `advo cache` refuses
with one line, `advo run` (whose cache lives in its own OUT/cache) recomputes that sequence.
"""
from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

from advo.depth.engine.atomic import atomic_write_text
from advo.depth.errors import InputError

FORMAT = "advo-disparity-cache"
FORMAT_VERSION = 3  # 3: training rig in the identity, input fingerprint in the manifest; 2: precision (was: amp)
DTYPE = "float16"
UNIT = "disparity as a fraction of image width"
IDENTITY_FILE = "cache.json"
MANIFEST_FILE = "manifest.json"
PARTIAL_DIR = ".partial"
# identity keys that must agree between a cache on disk and a run that wants to add to it
IDENTITY_KEYS = ("format", "version", "checkpoint_sha256", "depth_config", "input_size", "output_size",
                 "post_process", "dtype", "precision", "training_rig")


def cache_name(sha: str, size: tuple[int, int], post_process: bool, precision: str) -> str:
    """``disp-<sha12>-<W>x<H>[-pp]-<precision>``: a different checkpoint, size or precision (bf16 and
    fp32 give different bytes) never shares a folder."""
    return f"disp-{sha[:12]}-{size[0]}x{size[1]}" + ("-pp" if post_process else "") + f"-{precision}"


def cam_file(cam: int) -> str:
    return f"image_{cam}.npy"


def read_json(path: Path, what: str) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: {what} not found") from None
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise InputError(f"{path}: {what} is not valid JSON") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: {what} is not a JSON object")
    return data


def write_json(path: Path, data: dict[str, Any]) -> Path:
    return atomic_write_text(path, json.dumps(data, indent=2, sort_keys=False) + "\n")


def check_format(data: dict[str, Any], path: Path) -> None:
    """InputError unless ``data`` is this advo's cache format and version."""
    if data.get("format") != FORMAT:
        raise InputError(f"{path}: not an advo disparity cache (format {data.get('format')!r})")
    if data.get("version") != FORMAT_VERSION:
        raise InputError(f"{path}: disparity cache format version {data.get('version')} "
                         f"(this advo reads and writes version {FORMAT_VERSION}); use another --out")


def check_identity(found: dict[str, Any], wanted: dict[str, Any], path: Path) -> None:
    """InputError naming the first identity key on which an existing cache differs from this run."""
    check_format(found, path)
    for key in IDENTITY_KEYS:
        if _plain(found.get(key)) != _plain(wanted.get(key)):
            raise InputError(f"{path}: existing cache has {key}={_short(found.get(key))}, this run has "
                             f"{_short(wanted.get(key))}; use another --out (nothing was changed)")


def _plain(value):
    # JSON turns tuples into lists: compare through a JSON round trip
    return json.loads(json.dumps(value))


def _short(value) -> str:
    text = json.dumps(value)
    return text if len(text) <= 80 else text[:77] + "..."


def input_fingerprint(root: str | os.PathLike, files: list) -> str:
    """sha256 (hex) over the sorted (path relative to ``root``, size, mtime_ns) of ``files``; a missing
    file counts as (path, -1, -1). Cheap: one ``stat`` per file, no file is read."""
    root = Path(root)
    rows = []
    for f in files:
        f = Path(f)
        try:
            st = f.stat()
            size, mtime = st.st_size, st.st_mtime_ns
        except OSError:
            size, mtime = -1, -1
        rows.append((os.path.relpath(f, root), size, mtime))
    digest = hashlib.sha256()
    for rel, size, mtime in sorted(rows):
        digest.update(f"{rel}\0{size}\0{mtime}\n".encode("utf-8", "surrogateescape"))
    return digest.hexdigest()


def resolve_cache_dir(path: str | os.PathLike) -> Path:
    """The cache folder itself, or a parent (``--out``) holding exactly one ``disp-*`` cache."""
    path = Path(path)
    if (path / IDENTITY_FILE).is_file():
        return path
    if not path.is_dir():
        raise InputError(f"{path}: disparity cache not found")
    children = sorted(p for p in path.glob("disp-*") if (p / IDENTITY_FILE).is_file())
    if len(children) == 1:
        return children[0]
    if not children:
        raise InputError(f"{path}: not a disparity cache (no {IDENTITY_FILE}, no disp-* cache inside)")
    raise InputError(f"{path}: holds {len(children)} caches ({', '.join(p.name for p in children)}); name one")
