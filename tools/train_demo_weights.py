#!/usr/bin/env python3
"""Train the weights shipped in `pipeline/weights/` (the demo's), on advo's synthetic world only.

    .venv/bin/python tools/train_demo_weights.py --work /tmp/advo-weights

Steps (each a stage `main`, so this is also a worked example of the Python API):
1. `advo synth`: slices of the real KITTI ground-truth trajectories 00-07 (../shared/kitti/poses),
   rendered at --size: --slices per trajectory for the depth net, --vo-slices (other start frames, a
   world of their own) for AD-VO. The demo drives a procedural route with another seed, never trained on.
2. `advo depth train`: the Monodepth net on those stereo pairs (self-supervised: no depth used), with the
   recipe BENCHMARKS.md measured (issue 15): ResNet-18 encoder, the photometric loss at full resolution,
   Adam 3e-4 with warm-up + cosine (`DEPTH_RECIPE`).
3. `advo cache`: its disparities of every left frame of the AD-VO slices, post-processed as `advo run`
   does by default, so the VO learns from what it will be given.
4. `advo vo train`: AD-VO (ad-vo.yaml: attention, skip-ordering) on the cached disparities, with the
   recipe the AD-VO probe and the validation windows measured (issues 16, 17): targets normalised by their
   training statistics, warm-up + cosine learning rate at a peak of Adam 1e-3 (--vo-lr), time reversal (every pair also trained
   backwards; the net then reads pairs both ways), BatchNorm after every hidden conv, read with PyTorch's
   running statistics (on the depth net's disparity they measured 0.3 points better on the validation
   windows than the median batch's, the trainer's default for exact disparity) (`VO_RECIPE`).
4a. With --vo-narrow-slices N (off by default): N narrow-street slices per trajectory rendered and cached
   beside the AD-VO slices and trained on with them from the start (the same recipe and epochs).
4b. With --vo-finetune-slices N (off by default): N narrow-street slices per trajectory (`advo synth --streets
   narrow`: turns that face a near facade, 0.5 % of the AD-VO slices' frames) rendered and cached beside the
   AD-VO slices, then the trained net fine-tuned (`VOTrainConfig.init`) on them and every other AD-VO slice.
5. Export: model weights only (no optimiser state) to pipeline/weights/{depth,vo}.pt + weights.json.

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
# The recipes on top of the stage defaults; --depth-set / --vo-set override them key by key.
DEPTH_RECIPE = {"train.model.encoder": "resnet18", "train.loss.full_resolution": True, "train.lr_schedule": "cosine"}
VO_RECIPE = {"normalise_targets": True, "optim.schedule": "cosine", "time_reversal": True,
             "net.norm": "batch", "norm_statistics": "running"}
# Stretches of 00-07 kept out of training (sequence name -> trajectory, first frame; VALIDATION_FRAMES each):
# bench_shipped's validation windows, on which recipes are chosen. A slice touching one is not rendered.
VALIDATION_WINDOWS = {"40": ("00", 1022), "41": ("00", 3217), "42": ("02", 1052), "43": ("02", 3308)}
VALIDATION_FRAMES = 300
NARROW_SEED = 1000  # the narrow-street slices of --vo-narrow-slices and --vo-finetune-slices: seeds 1000+ (the other slices' are 100+)


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--work", default="/tmp/advo-weights", help="working folder (data, cache, runs)")
    p.add_argument("--size", default="320x96", help="render, depth and VO size WxH (default 320x96)")
    p.add_argument("--frames", type=int, default=150, help="frames per trajectory slice (default 150)")
    p.add_argument("--slices", type=int, default=4, help="slices per KITTI trajectory 00-07 for the depth net (default 4)")
    p.add_argument("--vo-slices", type=int, default=32,
                   help="slices per trajectory for AD-VO (default 32: more distinct frames measured better on bench_shipped's "
                        "validation windows, 8 over 4 and 16 over 8 at equal steps; 32 over 16 only with the steps doubled "
                        "(32 x 3 lost to 16 x 6, 32 x 6 won); slices touching a window are left out; "
                        "a count other than --slices renders its own slices)")
    p.add_argument("--depth-epochs", type=int, default=16)
    p.add_argument("--depth-steps", type=int, default=200, help="steps per depth epoch (batches of 8; 0 = all)")
    p.add_argument("--depth-lr", type=float, default=3e-4)
    p.add_argument("--vo-epochs", type=int, default=6, help="AD-VO epochs (default 6: 26,640 steps over the 240 slices of 32 kept)")
    p.add_argument("--vo-lr", type=float, default=1e-3,
                   help="AD-VO peak learning rate (default 1e-3: chosen over 5e-4 on the validation and hard windows, BENCHMARKS.md)")
    p.add_argument("--vo-narrow-slices", type=int, default=0,
                   help="narrow-street slices per trajectory mixed into AD-VO's training from the start (default 0: none; "
                        "the same slices, names and seeds as --vo-finetune-slices' at the same count)")
    p.add_argument("--vo-finetune-slices", type=int, default=0,
                   help="a fine-tuning stage after AD-VO's training (default 0: none): this many narrow-street slices per "
                        "trajectory (turns facing a near facade), then --vo-finetune-epochs over them and every other "
                        "AD-VO slice from the trained net, at --vo-finetune-lr (warm-up + cosine, as the main run)")
    p.add_argument("--vo-finetune-epochs", type=int, default=1)
    p.add_argument("--vo-finetune-lr", type=float, default=1e-4)
    p.add_argument("--export", default=str(REPO / "pipeline" / "weights"), help="where depth.pt/vo.pt go")
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: default)")
    p.add_argument("--depth-set", action="append", default=[], metavar="KEY=VALUE",
                   help="override of the depth stage config (advo depth train's keys, e.g. train.model.encoder=resnet18, "
                        "train.lr_schedule=cosine, train.loss.full_resolution=true); repeatable")
    p.add_argument("--vo-set", action="append", default=[], metavar="KEY=VALUE",
                   help="override of the AD-VO config (e.g. normalise_targets=true, optim.schedule=cosine); repeatable")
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


def held_out(traj: str, start: int, frames: int) -> bool:
    """Whether frames [start, start + frames) of trajectory ``traj`` touch a validation window."""
    return any(t == traj and start < first + VALIDATION_FRAMES and first < start + frames
               for t, first in VALIDATION_WINDOWS.values())


def synthesize(data: Path, size: tuple[int, int], frames: int, slices: int, streets: str = "drawn",
               first: int = 0, seed: int = 100) -> tuple[Path, list[str]]:
    """Slices of each training trajectory, spread along it; one synthetic sequence per slice, under ``data``,
    named ``first`` + its place and seeded ``seed`` + its place, with the street profile ``streets``.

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
            name = f"{first + k * slices + s:02d}"
            if held_out(seq, start, frames):
                logging.getLogger(__name__).info("slice %s (trajectory %s from frame %d) touches a validation window: left out", name, seq, start)
                continue
            names.append(name)
            # Complete when every frame of both cameras is there (synth writes the poses first).
            if all(len(list((data / "sequences" / name / f"image_{c}").glob("*.png"))) == frames for c in (2, 3)):
                continue
            synth_main(SynthConfig(out=str(data), seq=name, trajectory=str(traj), start=start, frames=frames,
                                   size=size, seed=seed + k * slices + s, rebase=True, streets=streets))
    return data, names


def train_depth(work: Path, data: Path, names: list[str], size: tuple[int, int], epochs: int, steps: int, lr: float,
                overrides: dict | None = None) -> Path:
    from advo.depth.engine.config import resolve_config
    from advo.pipeline.stages.depth_train import DepthTrainStageConfig
    from advo.pipeline.stages.depth_train import main as train_main

    out = work / "depth"
    conf = resolve_config(DepthTrainStageConfig, None, {
        "data.root": str(data), "data.sequences": tuple(names),
        "train.model.encoder": "lite", "train.width": size[0], "train.height": size[1],
        "train.epochs": epochs, "train.lr": lr, "train.num_workers": 1, "train.max_steps_per_epoch": steps or None,
        "out": str(out), "resume": (out / "checkpoints" / "last.pt").exists(),
    } | dict(overrides or {}))
    if (out / "model.pt").exists() and not conf.resume:
        return out / "model.pt"
    return train_main(conf)


def cache(work: Path, data: Path, names: list[str], depth_ckpt: Path) -> Path:
    from advo.pipeline.cache import CacheConfig
    from advo.pipeline.cache import main as cache_main

    from advo.pipeline.stages.run import RunConfig

    # the VO learns from the disparity `advo run` will hand it: the same post-processing setting
    return cache_main(CacheConfig(ckpt=str(depth_ckpt), data=str(data), seqs=tuple(names), out=str(work / "cache"),
                                  batch_size=16, workers=1, post_process=RunConfig().post_process))


def finetune_names(vo_names: list[str], narrow: list[str]) -> list[str]:
    """The fine-tuning stage's slices: every other AD-VO slice (by name) and the narrow-street ones."""
    return sorted(vo_names)[::2] + list(narrow)


def train_vo(work: Path, data: Path, cache_dir: Path, names: list[str], size: tuple[int, int], epochs: int, lr: float,
             overrides: dict | None = None, out_name: str = "vo") -> Path:
    from advo.depth.engine.config import resolve_config
    from advo.pipeline.sources.vo_inputs import VOInputs
    from advo.pipeline.stages.vo_train import VOTrainStageConfig
    from advo.pipeline.stages.vo_train import main as train_main
    from advo.vo.train import VOTrainConfig
    from advo.vo.variants import config_path

    out = work / out_name
    conf = resolve_config(VOTrainConfig, config_path("ad-vo"), {
        "net.input_size": size, "epochs": epochs, "optim.lr": lr, "optim.lr_step_epochs": max(1, epochs // 3),
        "data.train": tuple(names), "data.test": (),
    } | dict(overrides or {}))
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


def main(argv=None) -> int:
    args = parse_args(argv)
    from advo.pipeline.cli import disable_numpy_hugepage_advice

    disable_numpy_hugepage_advice()  # as the advo command does (page-fault compaction in large arrays)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    import torch

    from advo.pipeline.data.sizes import parse_size
    from advo.pipeline.stages.run import RunConfig

    if args.threads:
        torch.set_num_threads(args.threads)
    from advo.depth.engine.device import resolve_device
    from advo.depth.engine.precision import resolve_precision

    if resolve_precision("auto", resolve_device("auto")).name == "fp32":
        # weights.json's timings are bf16 on an AMX CPU: say up front that this machine is slower
        logging.getLogger(__name__).warning(
            "this CPU has no fast bf16 (AMX/AVX512-BF16): training runs in fp32, several times slower than the "
            "timings in weights.json (a 2-core AVX2 EPYC: AD-VO 3.0 against 9.7 steps/s, BENCHMARKS.md)")
    if args.vo_narrow_slices and args.vo_finetune_slices and args.vo_narrow_slices != args.vo_finetune_slices:
        # both render narrow slices under the same names: other counts would put other frames under them
        from advo.depth.errors import InputError

        raise InputError(f"--vo-narrow-slices {args.vo_narrow_slices} and --vo-finetune-slices {args.vo_finetune_slices}: "
                         "give them the same count (they render the same slices)")
    size = parse_size(args.size)
    work = Path(args.work)
    timings = {}
    t0 = time.perf_counter()
    data, names = synthesize(work / "data", size, args.frames, args.slices)
    vo_data, vo_names = data, names
    if args.vo_slices != args.slices:  # other slices: other start frames, so a second world of its own
        vo_data, vo_names = synthesize(work / f"data-vo-{args.vo_slices}", size, args.frames, args.vo_slices)
    narrow_first = max(args.slices, args.vo_slices) * len(TRAIN_SEQS)  # names after every drawn slice's
    drawn_names = vo_names
    if args.vo_narrow_slices:
        _, mixed = synthesize(vo_data, size, args.frames, args.vo_narrow_slices, streets="narrow",
                              first=narrow_first, seed=NARROW_SEED)
        vo_names = vo_names + mixed
    timings["synth_s"] = round(time.perf_counter() - t0, 1)
    t0 = time.perf_counter()
    depth_overrides = DEPTH_RECIPE | parse_overrides(args.depth_set, "--depth-set")
    vo_overrides = VO_RECIPE | parse_overrides(args.vo_set, "--vo-set")
    depth_ckpt = train_depth(work, data, names, size, args.depth_epochs, args.depth_steps, args.depth_lr, depth_overrides)
    timings["depth_train_s"] = round(time.perf_counter() - t0, 1)
    t0 = time.perf_counter()
    cache_dir = cache(work, vo_data, vo_names, depth_ckpt)
    timings["cache_s"] = round(time.perf_counter() - t0, 1)
    t0 = time.perf_counter()
    vo_ckpt = train_vo(work, vo_data, cache_dir, vo_names, size, args.vo_epochs, args.vo_lr, vo_overrides)
    timings["vo_train_s"] = round(time.perf_counter() - t0, 1)
    finetune = None
    if args.vo_finetune_slices:
        t0 = time.perf_counter()
        _, narrow = synthesize(vo_data, size, args.frames, args.vo_finetune_slices, streets="narrow",
                               first=narrow_first, seed=NARROW_SEED)
        names_ft = finetune_names(drawn_names, narrow)
        cache_dir = cache(work, vo_data, names_ft, depth_ckpt)
        timings["vo_finetune_data_s"] = round(time.perf_counter() - t0, 1)
        t0 = time.perf_counter()
        vo_ckpt = train_vo(work, vo_data, cache_dir, names_ft, size, args.vo_finetune_epochs, args.vo_finetune_lr,
                           vo_overrides | {"init": str(vo_ckpt)}, out_name="vo-finetune")
        timings["vo_finetune_s"] = round(time.perf_counter() - t0, 1)
        finetune = {"narrow_slices": len(narrow), "slices": len(names_ft), "epochs": args.vo_finetune_epochs,
                    "lr": args.vo_finetune_lr, "streets": "narrow"}
    record = {
        "what": "advo demo weights, trained on advo's SYNTHETIC world only (not KITTI images)",
        "command": "tools/train_demo_weights.py " + " ".join(sys.argv[1:] if argv is None else argv),
        "training_data": f"synthetic renders along real KITTI ground-truth trajectories {', '.join(TRAIN_SEQS)} "
                         f"(depth: {len(names)} slices x {args.frames} frames; AD-VO: {len(drawn_names)} slices of --vo-slices "
                         f"{args.vo_slices} per trajectory, those touching a validation window left out, "
                         f"plus {len(vo_names) - len(drawn_names)} narrow-street slices; {args.size})",
        "depth": {"encoder": depth_overrides.get("train.model.encoder", "lite"), "epochs": args.depth_epochs,
                  "steps_per_epoch": args.depth_steps, "batch": 8, "lr": args.depth_lr, "size": list(size),
                  "overrides": depth_overrides},
        "vo": {"variant": "ad-vo", "epochs": args.vo_epochs, "lr": args.vo_lr, "size": list(size), "slices": args.vo_slices,
               "sequences": len(vo_names), "narrow_slices": args.vo_narrow_slices, "overrides": vo_overrides, "cache_post_process": RunConfig().post_process,
               "finetune": finetune},
        "export_dtype": args.export_dtype,
        "timings": timings, "torch": torch.__version__,
    }
    from advo.pipeline.cache import DisparityCache
    from advo.pipeline.cache.provenance import training_inputs

    vo_inputs = training_inputs(DisparityCache(cache_dir).identity, Path(cache_dir).name)
    export(depth_ckpt, vo_ckpt, Path(args.export), record, args.export_dtype, vo_inputs)
    print(json.dumps(record, indent=2))
    return 0


if __name__ == "__main__":
    from advo.depth.errors import InputError

    try:
        sys.exit(main())
    except InputError as err:  # bad input (size, override, data): one line and exit 2, as the advo command does
        print(f"train_demo_weights.py: {err}", file=sys.stderr)
        sys.exit(2)
