#!/usr/bin/env python3
"""Train the weights shipped in `pipeline/weights/` (the demo's), on advo's synthetic world only.

    .venv/bin/python tools/train_demo_weights.py --work /tmp/advo-weights

The recipes are package data: `depth/configs/shipped.yaml` (the depth net) and `vo/configs/shipped.yaml`
(AD-VO); every key they do not set keeps the code's default. --depth-set / --vo-set override them key by key.
Steps (each a stage `main`, so this is also a worked example of the Python API):
1. `advo synth`: slices of the real KITTI ground-truth trajectories 00-07 (../shared/kitti/poses),
   rendered at the recipes' size: --slices per trajectory for the depth net, --vo-slices (other start
   frames, a world of their own) for AD-VO. Slices touching a validation window of bench_shipped are
   left out. The demo drives a procedural route with another seed, never trained on.
2. `advo depth train`: the Monodepth net on those stereo pairs (self-supervised: no depth used).
3. `advo cache`: its disparities of every left frame of the AD-VO slices, post-processed as `advo run`
   does by default, so the VO learns from what it will be given.
4. `advo vo train`: AD-VO on the cached disparities.
5. Export: model weights only (no optimiser state) to pipeline/weights/{depth,vo}.pt + weights.json; depth.pt
   also carries the int8 ranges measured on its training frames (`--stamp-int8` adds them to older weights).

Everything resumes: rerun the same command after an interruption. These are synthetic-world weights:
for real KITTI, train on KITTI with `advo depth train` / `advo cache` / `advo vo train` (README).
"""
from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from world_slices import slice_starts  # noqa: E402  (the slice rule the benchmarks share)

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
TRAIN_SEQS = ("00", "01", "02", "03", "04", "05", "06", "07")
# Stretches of 00-07 kept out of training (sequence name -> trajectory, first frame; VALIDATION_FRAMES each):
# bench_shipped's validation windows, on which recipes are chosen. A slice touching one is not rendered.
VALIDATION_WINDOWS = {"40": ("00", 1022), "41": ("00", 3217), "42": ("02", 1052), "43": ("02", 3308)}
VALIDATION_FRAMES = 300
# Scene families of the training renders (`advo synth --family`), one per slice in turn; the transfer
# protocol (bench_transfer.py) holds out the first family not listed.
TRAIN_FAMILIES = ("streets",)


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--work", default="/tmp/advo-weights", help="working folder (data, cache, runs)")
    p.add_argument("--size", help="render, depth and VO size WxH (default: the recipes' net input size)")
    p.add_argument("--frames", type=int, default=150, help="frames per trajectory slice (default 150)")
    p.add_argument("--slices", type=int, default=4, help="slices per KITTI trajectory 00-07 for the depth net (default 4)")
    p.add_argument("--vo-slices", type=int, default=32,
                   help="slices per trajectory for AD-VO (default 32; a count other than --slices renders its own slices)")
    p.add_argument("--families", nargs="+", default=list(TRAIN_FAMILIES), metavar="FAMILY",
                   help="scene families of the renders, one per slice in turn (default: %(default)s)")
    p.add_argument("--depth-epochs", type=int, help="depth epochs (default: the recipe's)")
    p.add_argument("--depth-steps", type=int, help="steps per depth epoch (default: the recipe's; 0 = all)")
    p.add_argument("--depth-lr", type=float, help="depth learning rate (default: the recipe's)")
    p.add_argument("--vo-epochs", type=int, help="AD-VO epochs (default: the recipe's)")
    p.add_argument("--vo-lr", type=float, help="AD-VO peak learning rate (default: the recipe's)")
    p.add_argument("--export", default=str(REPO / "pipeline" / "weights"), help="where depth.pt/vo.pt go")
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: default)")
    p.add_argument("--depth-set", action="append", default=[], metavar="KEY=VALUE",
                   help="override of the depth recipe (advo.depth.train.DepthTrainConfig keys, e.g. model.encoder=lite, "
                        "lr_schedule=step); repeatable")
    p.add_argument("--vo-set", action="append", default=[], metavar="KEY=VALUE",
                   help="override of the AD-VO recipe (VOTrainConfig keys, e.g. time_reversal=false); repeatable")
    p.add_argument("--stamp-int8", action="store_true",
                   help="only measure the int8 ranges of the exported depth.pt in --export on the depth training slices "
                        "(rendered when missing) and write them into it (weights exported before the ranges existed)")
    p.add_argument("--export-dtype", choices=["float32", "float16"], default="float16",
                   help="dtype of the exported weights (float16 halves the files; inference runs in float32 or bf16 either way)")
    return p.parse_args(argv)


def parse_overrides(pairs: list[str], flag: str) -> dict:
    """["a.b=1", ...] -> {"a.b": 1, ...} with YAML values (true, 3e-4, [1, 2]); a bad item ends the script."""
    from advo.depth.engine.config import parse_set_overrides
    from advo.depth.errors import InputError

    try:
        return parse_set_overrides(pairs, flag)
    except InputError as err:
        raise SystemExit(str(err)) from None


def given(**flags) -> dict:
    """The flags that were given (not None), as config overrides."""
    return {key: value for key, value in flags.items() if value is not None}


def depth_recipe(args, size: tuple[int, int] | None):
    """The depth net's training config: `depth/configs/shipped.yaml` under the flags, then --depth-set."""
    from dataclasses import replace

    from advo.depth.engine.config import resolve_config
    from advo.depth.train import SHIPPED_CONFIG, DepthTrainConfig

    flags = given(epochs=args.depth_epochs, lr=args.depth_lr, max_steps_per_epoch=args.depth_steps or None)
    if size is not None:
        flags |= {"width": size[0], "height": size[1]}
    overrides = parse_overrides(args.depth_set, "--depth-set")
    conf = resolve_config(DepthTrainConfig, SHIPPED_CONFIG, flags | overrides)
    if args.depth_steps == 0 and "max_steps_per_epoch" not in overrides:  # 0: the whole dataset each epoch
        conf = replace(conf, max_steps_per_epoch=None)
    return conf


def vo_recipe(args, size: tuple[int, int] | None, names: list[str]):
    """AD-VO's training config: `vo/configs/shipped.yaml` with the slices as data.train, under the flags, then --vo-set."""
    from advo.depth.engine.config import resolve_config
    from advo.vo.train_config import VOTrainConfig
    from advo.vo.variants import SHIPPED, config_path

    flags = given(**{"net.input_size": size, "epochs": args.vo_epochs, "optim.lr": args.vo_lr})
    return resolve_config(VOTrainConfig, config_path(SHIPPED), {"data.train": tuple(names)} | flags
                          | parse_overrides(args.vo_set, "--vo-set"))


def held_out(traj: str, start: int, frames: int) -> bool:
    """Whether frames [start, start + frames) of trajectory ``traj`` touch a validation window."""
    return any(t == traj and start < first + VALIDATION_FRAMES and first < start + frames
               for t, first in VALIDATION_WINDOWS.values())


def synthesize(data: Path, size: tuple[int, int], frames: int, slices: int, seed: int = 100,
               families: tuple[str, ...] = TRAIN_FAMILIES) -> tuple[Path, list[str]]:
    """Slices of each training trajectory, spread along it; one synthetic sequence per slice, under ``data``,
    named by its place, seeded ``seed`` + its place and rendered in ``families[place % len(families)]``.

    Slices that touch a validation window (`VALIDATION_WINDOWS`) are left out (logged); at 4 and 8
    slices none does. Names and seeds keep the slice's place, so leaving one out changes no other.
    """
    from advo.pipeline.synth import SynthConfig
    from advo.pipeline.synth import main as synth_main
    from advo.vo.pose_io import read_kitti_poses

    names = []
    for k, seq in enumerate(TRAIN_SEQS):
        traj = SHARED / "kitti" / "poses" / f"{seq}.txt"
        n = len(read_kitti_poses(traj))
        for s, start in enumerate(slice_starts(n, frames, slices)):
            place = k * slices + s
            name = f"{place:02d}"
            if held_out(seq, start, frames):
                logging.getLogger(__name__).info("slice %s (trajectory %s from frame %d) touches a validation window: left out", name, seq, start)
                continue
            names.append(name)
            # Complete when every frame of both cameras is there (synth writes the poses first).
            if all(len(list((data / "sequences" / name / f"image_{c}").glob("*.png"))) == frames for c in (2, 3)):
                continue
            synth_main(SynthConfig(out=str(data), seq=name, trajectory=str(traj), start=start, frames=frames,
                                   size=size, seed=seed + place, rebase=True, family=families[place % len(families)]))
    return data, names


def train_depth(work: Path, data: Path, names: list[str], train_conf) -> Path:
    from advo.pipeline.data.stereo_pairs import StereoDataConfig
    from advo.pipeline.stages.depth_train import DepthTrainStageConfig
    from advo.pipeline.stages.depth_train import main as train_main

    out = work / "depth"
    resume = (out / "checkpoints" / "last.pt").exists()
    if (out / "model.pt").exists() and not resume:
        return out / "model.pt"
    return train_main(DepthTrainStageConfig(data=StereoDataConfig(root=str(data), sequences=tuple(names)), train=train_conf,
                                            out=str(out), resume=resume))


def cache(work: Path, data: Path, names: list[str], depth_ckpt: Path) -> Path:
    from advo.pipeline.cache import CacheConfig
    from advo.pipeline.cache import main as cache_main
    from advo.pipeline.stages.run import RunConfig

    # the VO learns from the disparity `advo run` will hand it: the same post-processing setting
    return cache_main(CacheConfig(ckpt=str(depth_ckpt), data=str(data), seqs=tuple(names), out=str(work / "cache"),
                                  batch_size=16, workers=1, post_process=RunConfig().post_process))


def train_vo(work: Path, data: Path, cache_dir: Path, conf) -> Path:
    from advo.pipeline.sources.vo_inputs import VOInputs
    from advo.pipeline.stages.vo_train import VOTrainStageConfig
    from advo.pipeline.stages.vo_train import main as train_main

    out = work / "vo"
    resume = (out / "checkpoints" / "last.pt").exists()
    if (out / "model.pt").exists() and not resume:
        return out / "model.pt"
    return train_main(VOTrainStageConfig(train=conf, inputs=VOInputs(cache=str(cache_dir), data=str(data)), out=str(out),
                                         resume=resume))


def export(depth_ckpt: Path, vo_ckpt: Path, dest: Path, record: dict, dtype: str = "float32",
           vo_inputs: dict | None = None) -> None:
    """Weights only, cast to ``dtype``; ``vo_inputs`` (how its disparities were made) stamped into a VO
    checkpoint that does not record it (runs trained before `advo vo train` stored it)."""
    import torch

    from advo.depth.engine.checkpoint import load_checkpoint, save_checkpoint

    dest.mkdir(parents=True, exist_ok=True)
    for src, kind, name in ((depth_ckpt, "depth", "depth.pt"), (vo_ckpt, "vo", "vo.pt")):
        state = load_checkpoint(src, kind=kind)
        slim = {k: v for k, v in state.items() if k not in ("optimizer", "scheduler", "scaler", "rng", "format", "version")}
        slim["model"] = {k: v.to(getattr(torch, dtype)) if v.is_floating_point() else v for k, v in slim["model"].items()}
        if kind == "vo" and vo_inputs and not slim.get("inputs"):
            slim["inputs"] = dict(vo_inputs)
        save_checkpoint(dest / name, slim)
    (dest / "weights.json").write_text(json.dumps(record, indent=2) + "\n")


def stamp_int8_ranges(depth_pt: Path, data: Path, names: list[str]) -> dict:
    """Measure the int8 ranges of the exported depth net ``depth_pt`` (as it loads: the exported dtype read back in
    float32) on its training frames, camera 2 of the slices ``names`` under ``data`` (two frames a slice and their
    mirrors, as the run post-processes), and write them into it (``int8_ranges``: no drive is calibrated at run time).
    Returns what weights.json records of them."""
    from advo.depth.engine.checkpoint import load_checkpoint, save_checkpoint
    from advo.depth.inference import DisparityPredictor
    from advo.depth.quantize import measured_ranges
    from advo.pipeline.cache.calibration import calibration_images
    from advo.pipeline.data.kitti import open_sequence

    predictor = DisparityPredictor.from_checkpoint(depth_pt, "cpu", post_process=True, precision="fp32")
    sequences = [open_sequence(data, name) for name in names]
    images = calibration_images(sequences, (2,), predictor.input_size, mirrored=True, total=2 * len(names))
    ranges = measured_ranges(predictor.model, images)
    state = load_checkpoint(depth_pt, kind="depth")
    state["int8_ranges"] = ranges
    save_checkpoint(depth_pt, state)
    return {"frames": ranges["frames"], "calibration_sha256": ranges["calibration_sha256"],
            "on": f"camera 2 of the {len(names)} depth training slices, two frames each, and their mirrors"}


def main(argv=None) -> int:
    args = parse_args(argv)
    from advo.pipeline.cli import disable_numpy_hugepage_advice

    disable_numpy_hugepage_advice()  # as the advo command does (page-fault compaction in large arrays)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    import torch

    from advo.depth.engine.checkpoint import load_checkpoint
    from advo.depth.engine.config import to_dict
    from advo.pipeline.data.sizes import parse_size
    from advo.pipeline.stages.run import RunConfig

    if args.threads:
        torch.set_num_threads(args.threads)
    from advo.depth.engine.device import resolve_device
    from advo.depth.engine.precision import resolve_precision

    if resolve_precision("auto", resolve_device("auto")).name == "fp32":
        logging.getLogger(__name__).warning(
            "this CPU has no fast bf16 (AMX/AVX512-BF16): training runs in fp32, several times slower than on one that has")
    size = parse_size(args.size) if args.size else None
    depth_conf = depth_recipe(args, size)
    size = size or (depth_conf.width, depth_conf.height)
    vo_conf = vo_recipe(args, size, [])  # checked before any work; the slices come below
    work = Path(args.work)
    timings = {}
    t0 = time.perf_counter()
    families = tuple(args.families)
    suffix = "" if families == ("streets",) else "-" + "-".join(families)  # the shipped renders keep their folders
    data, names = synthesize(work / f"data{suffix}", size, args.frames, args.slices, families=families)
    if args.stamp_int8:  # exported weights of an earlier recipe: their int8 ranges only
        depth_pt = Path(args.export) / "depth.pt"
        stamped = stamp_int8_ranges(depth_pt, data, names)
        weights_json = Path(args.export) / "weights.json"
        if weights_json.is_file():
            weights_json.write_text(json.dumps({**json.loads(weights_json.read_text()), "int8_ranges": stamped}, indent=2) + "\n")
        print(json.dumps(stamped, indent=2))
        return 0
    vo_data, vo_names = data, names
    if args.vo_slices != args.slices:  # other slices: other start frames, so a second world of its own
        vo_data, vo_names = synthesize(work / f"data-vo-{args.vo_slices}{suffix}", size, args.frames, args.vo_slices,
                                       families=families)
    timings["synth_s"] = round(time.perf_counter() - t0, 1)
    t0 = time.perf_counter()
    depth_ckpt = train_depth(work, data, names, depth_conf)
    timings["depth_train_s"] = round(time.perf_counter() - t0, 1)
    if "int8_ranges" not in load_checkpoint(depth_ckpt, kind="depth"):
        # before the cache: under int8 its disparities are then the ones `advo run` computes with these weights
        stamp_int8_ranges(depth_ckpt, data, names)
    t0 = time.perf_counter()
    cache_dir = cache(work, vo_data, vo_names, depth_ckpt)
    timings["cache_s"] = round(time.perf_counter() - t0, 1)
    t0 = time.perf_counter()
    vo_conf = vo_recipe(args, size, vo_names)
    vo_ckpt = train_vo(work, vo_data, cache_dir, vo_conf)
    timings["vo_train_s"] = round(time.perf_counter() - t0, 1)
    record = {
        "what": "advo demo weights, trained on advo's SYNTHETIC world only (not KITTI images)",
        "command": "tools/train_demo_weights.py " + " ".join(sys.argv[1:] if argv is None else argv),
        "training_data": f"synthetic renders along real KITTI ground-truth trajectories {', '.join(TRAIN_SEQS)} "
                         f"in the scene families {', '.join(families)} (one per slice in turn) "
                         f"(depth: {len(names)} slices x {args.frames} frames; AD-VO: {len(vo_names)} slices of --vo-slices "
                         f"{args.vo_slices} per trajectory, those touching a validation window left out; {size[0]}x{size[1]})",
        "depth": {"recipe": "depth/configs/shipped.yaml", "overrides": parse_overrides(args.depth_set, "--depth-set"),
                  "config": to_dict(depth_conf)},
        "vo": {"recipe": "vo/configs/shipped.yaml", "overrides": parse_overrides(args.vo_set, "--vo-set"),
               "slices": args.vo_slices, "sequences": len(vo_names), "cache_post_process": RunConfig().post_process,
               "config": {k: v for k, v in to_dict(vo_conf).items() if k != "data"}},
        "export_dtype": args.export_dtype,
        "timings": timings, "torch": torch.__version__,
    }
    from advo.pipeline.cache import DisparityCache
    from advo.pipeline.cache.provenance import training_inputs

    vo_inputs = training_inputs(DisparityCache(cache_dir).identity, Path(cache_dir).name)
    export(depth_ckpt, vo_ckpt, Path(args.export), record, args.export_dtype, vo_inputs)
    record["int8_ranges"] = stamp_int8_ranges(Path(args.export) / "depth.pt", data, names)
    (Path(args.export) / "weights.json").write_text(json.dumps(record, indent=2) + "\n")
    print(json.dumps(record, indent=2))
    return 0


if __name__ == "__main__":
    from advo.depth.errors import InputError

    try:
        sys.exit(main())
    except InputError as err:  # bad input (size, override, data): one line and exit 2, as the advo command does
        print(f"train_demo_weights.py: {err}", file=sys.stderr)
        sys.exit(2)
