#!/usr/bin/env python
"""Depth-recipe ablation: train each arm for the same wall-clock budget, evaluate on held-out drives.

The world (rendered once into WORK/world, reused by later runs):

- training: ``--slices`` slices of ``--frames`` stereo pairs along each real KITTI trajectory 00-07,
  every slice with its own world seed (scene styles, colours and lighting vary by seed);
- test: one slice along each of 08, 09, 10 (seeds no training slice has);
- unseen styles: ``--unseen`` procedural drives with seeds far from the training ones.

Arms (``--arms``): ``+``-joined changes against Godard's recipe with the `lite` encoder (Godard's
losses at 4 scales, Adam 1e-4 with step decays, batch 8, starting disparity 0.03):

    lite | resnet18 | resnet50 | vgg   the encoder
    fullres     Monodepth2's full-resolution appearance/consistency (`LossConfig.full_resolution`)
    lrX         learning rate X (e.g. lr3e-4)
    cosine      linear warm-up + cosine annealing instead of Godard's step decays
    initX       the decoder heads' starting disparity (e.g. init0.15, Godard's code)
    bsN         batch size N

e.g. ``resnet18+fullres+lr3e-4+cosine``. Old names: godard = lite, fullres = lite+fullres,
resnet18-fullres = resnet18+fullres, lr2e-4 = lite+lr2e-4.

Each arm trains for ``--minutes`` of wall time (the lr schedule is laid out for ``--epochs`` of
``--steps`` steps and is cut by the budget), at ``--precision`` (auto: bf16 on AMX CPUs), and is
evaluated at 80 m without median scaling on the test and unseen drives. Synthetic-world numbers, not
KITTI numbers. Example:

    .venv/bin/python tools/bench_depth_recipe.py --work bench-out/depth-recipe --minutes 10 --arms godard fullres resnet18
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from world_slices import slice_starts  # tools/ is on sys.path (this script's folder)

HERE = Path(__file__).resolve().parent
SHARED = HERE.parent.parent / "shared"
TRAIN_TRAJ = tuple(f"{n:02d}" for n in range(8))
TEST_TRAJ = ("08", "09", "10")


class BudgetReached(Exception):
    pass


def render_stamp(root: Path, seq: str) -> Path:
    """The file in which `synth` records the settings that rendered ROOT's sequence ``seq``."""
    return root / "sequences" / f".{seq}.bench"


def synth(root: Path, seq: str, frames: int, size: str, seed: int, trajectory: str | None = None, start: int = 0,
          streets: str = "drawn", family: str = "streets") -> None:
    """Render one sequence unless it was rendered with these settings (same settings: the same bytes);
    ``streets``, ``family``: `advo synth --streets/--family`."""
    cmd = [str(Path(sys.executable).parent / "advo"), "-q", "synth", "--out", str(root), "--seq", seq,
           "--frames", str(frames), "--size", size, "--seed", str(seed), "--overwrite"]
    cmd += ["--trajectory", str(SHARED / "kitti" / "poses" / f"{trajectory}.txt"), "--start", str(start)] if trajectory else ["--procedural"]
    if streets != "drawn":  # (the defaults stay off the command, so earlier stamps still match)
        cmd += ["--streets", streets]
    if family != "streets":
        cmd += ["--family", family]
    stamp = render_stamp(root, seq)  # what rendered it: a world of other --slices/--frames is re-rendered
    from advo.pipeline.synth import WORLD_REVISION

    # without "-q synth --out ROOT": a world moved or linked elsewhere is still itself; the revision: one rendered
    # by older world code is made again
    settings = " ".join(cmd[5:]) + f" --world-revision {WORLD_REVISION}"
    if stamp.is_file() and stamp.read_text() == settings and (root / "sequences" / seq / "image_3").is_dir():
        return
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    stamp.write_text(settings)


def render_world(root: Path, slices: int, frames: int, unseen: int, size: str, test_frames: int | None = None) -> dict[str, list[str]]:
    """Render the training, test and unseen-style sequences; returns their names."""
    lengths = {t: sum(1 for _ in open(SHARED / "kitti" / "poses" / f"{t}.txt")) for t in TRAIN_TRAJ + TEST_TRAJ}
    names: dict[str, list[str]] = {"train": [], "test": [], "unseen": []}
    for k, traj in enumerate(TRAIN_TRAJ):
        for j, start in enumerate(slice_starts(lengths[traj], frames, slices)):
            seq = f"{20 + k * slices + j:02d}"
            synth(root, seq, frames, size, seed=100 + k * slices + j, trajectory=traj, start=start)
            names["train"].append(seq)
    for traj in TEST_TRAJ:
        synth(root, traj, test_frames or frames, size, seed=500 + int(traj), trajectory=traj, start=lengths[traj] // 3)
        names["test"].append(traj)
    for j in range(unseen):
        seq = f"{90 + j:02d}"
        synth(root, seq, test_frames or frames, size, seed=9000 + j)
        names["unseen"].append(seq)
    return names


ENCODERS = ("lite", "resnet18", "resnet50", "vgg")
ALIASES = {"godard": "lite", "fullres": "lite+fullres", "resnet18": "resnet18", "lr2e-4": "lite+lr2e-4",
           "resnet18-fullres": "resnet18+fullres"}


def arm_config(arm: str, base):
    """The config of an arm: ``+``-joined changes against ``base`` (Godard's recipe, lite encoder).

    Tokens: an encoder name (lite, resnet18, resnet50, vgg); ``fullres`` (Monodepth2's full-resolution
    loss); ``lrX`` (learning rate X); ``cosine`` (warm-up + cosine schedule instead of Godard's step
    decays); ``initX`` (decoder heads' starting disparity X, fraction of width); ``bsN`` (batch size);
    ``pairsN`` (train on the first N pairs of each training slice only: fewer distinct frames, same
    steps; read by `arm_pairs`).
    """
    from advo.depth.losses import LossConfig

    spec = ALIASES.get(arm, arm)
    model, loss, train = {}, {}, {}
    for token in spec.split("+"):
        try:
            if token in ENCODERS:
                model["encoder"] = token
            elif token == "fullres":
                loss["full_resolution"] = True
            elif token == "cosine":
                train["lr_schedule"] = "cosine"
            elif token.startswith("lr"):
                train["lr"] = float(token[2:])
            elif token.startswith("init"):
                model["init_disparity"] = float(token[4:])
            elif token.startswith("bs"):
                train["batch_size"] = int(token[2:])
            elif token.startswith("pairs"):
                int(token[5:])  # the data's setting (arm_pairs), checked here with the others
            else:
                raise ValueError
        except ValueError:
            raise SystemExit(f"arm {arm!r}: unknown change {token!r} (see --help)") from None
    return dataclasses.replace(base, model=dataclasses.replace(base.model, **model),
                               loss=dataclasses.replace(base.loss, **loss) if loss else LossConfig(), **train)


def arm_pairs(arm: str) -> int | None:
    """The ``pairsN`` of an arm (pairs per training slice), or None: every pair."""
    tokens = [t for t in ALIASES.get(arm, arm).split("+") if t.startswith("pairs")]
    return int(tokens[-1][5:]) if tokens else None


def train_arm(arm: str, conf, data, meta: dict, run_dir: Path, minutes: float) -> tuple[Path, dict]:
    """Train (or reuse a finished) arm within the budget; returns (checkpoint, training summary)."""
    import torch

    from advo.depth.train import train

    done = run_dir / "arm.json"
    if done.is_file():
        summary = json.loads(done.read_text())
        return Path(summary["checkpoint"]), summary
    for stale in (run_dir / "checkpoints" / "last.pt", run_dir / "model.pt"):
        stale.unlink(missing_ok=True)  # an interrupted arm starts over: its budget must be one run
    start = time.perf_counter()

    def budget(epoch: int, record: dict) -> None:
        if time.perf_counter() - start > minutes * 60:
            raise BudgetReached

    try:
        ckpt = train(conf, data, run_dir, meta=meta, on_epoch_end=budget)
    except BudgetReached:
        ckpt = run_dir / "checkpoints" / "last.pt"
    history = torch.load(ckpt, weights_only=True)["history"]
    summary = {"arm": arm, "checkpoint": str(ckpt), "epochs": len(history), "steps": history[-1]["step"],
               "train_seconds": round(sum(r["seconds"] for r in history), 1), "final_loss": history[-1]["total"],
               "images_per_s": round(sum(r["images_per_s"] for r in history) / len(history), 2),
               "precision": conf.precision, "loadavg": [round(v, 2) for v in os.getloadavg()]}
    done.write_text(json.dumps(summary, indent=2) + "\n")
    return ckpt, summary


def write_report(work: Path, result: dict, header: list[str], cells) -> None:
    """WORK/recipe.json, then a markdown table of ``result["arms"]`` with ``cells(arm) -> list[str]``."""
    (work / "recipe.json").write_text(json.dumps(result, indent=2) + "\n")
    print("| " + " | ".join(header) + " |")
    print("|" + " --- |" * len(header))
    for row in result["arms"]:
        print("| " + " | ".join(cells(row)) + " |")


def evaluate(ckpt: Path, world: Path, seqs: list[str], out: Path) -> dict:
    from advo.pipeline.stages.depth_eval import DepthEvalConfig, evaluate as eval_main

    report = eval_main(DepthEvalConfig(ckpt=str(ckpt), data=str(world), sequences=tuple(seqs), device="cpu", out=str(out)))
    return report["caps"]["80"]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work", default="bench-out/depth-recipe")
    parser.add_argument("--arms", nargs="+", default=["godard", "fullres"], help="arms, e.g. resnet18+fullres+lr3e-4 (see above)")
    parser.add_argument("--minutes", type=float, default=10.0, help="wall-clock training budget per arm")
    parser.add_argument("--slices", type=int, default=2, help="training slices per trajectory 00-07")
    parser.add_argument("--frames", type=int, default=60, help="frames per training slice")
    parser.add_argument("--test-frames", type=int, default=None, help="frames per test / unseen drive (default: --frames)")
    parser.add_argument("--unseen", type=int, default=2, help="procedural drives of unseen seeds")
    parser.add_argument("--size", default="320x96")
    parser.add_argument("--epochs", type=int, default=30, help="schedule length in epochs (the budget cuts it)")
    parser.add_argument("--steps", type=int, default=50, help="steps per epoch (the budget is checked per epoch)")
    parser.add_argument("--precision", default="auto")
    parser.add_argument("--seed", type=int, default=0, help="training seed (initial weights, batch order, augmentation)")
    args = parser.parse_args(argv)
    from advo.pipeline.cli import disable_numpy_hugepage_advice

    disable_numpy_hugepage_advice()  # as the advo command does (page-fault compaction in large arrays)

    from advo.depth.networks import DepthNetConfig
    from advo.depth.train import DepthTrainConfig
    from advo.pipeline.data.stereo_pairs import StereoDataConfig, StereoPairDataset, rig_meta

    width, height = (int(v) for v in args.size.split("x"))
    base = DepthTrainConfig(model=DepthNetConfig(encoder="lite"), width=width, height=height, epochs=args.epochs,
                            max_steps_per_epoch=args.steps, batch_size=8, num_workers=1, device="cpu", precision=args.precision,
                            seed=args.seed)
    confs = {arm: arm_config(arm, base) for arm in args.arms}  # every arm's spelling checked before any work
    work = Path(args.work)
    world = work / "world"
    t0 = time.perf_counter()
    names = render_world(world, args.slices, args.frames, args.unseen, args.size, args.test_frames)
    render_s = time.perf_counter() - t0
    rows, pairs = [], {}
    for arm, conf in confs.items():
        data = StereoPairDataset.from_config(StereoDataConfig(root=str(world), sequences=tuple(names["train"]),
                                                              max_frames=arm_pairs(arm)), (width, height))
        meta = rig_meta(data.sequences) | {"sequences": names["train"]}
        pairs[arm] = len(data)
        print(f"arm {arm}: training for {args.minutes:g} min on {len(data)} pairs", flush=True)
        ckpt, summary = train_arm(arm, conf, data, meta, work / arm, args.minutes)
        summary["pairs"] = len(data)
        summary["test_08_10"] = evaluate(ckpt, world, names["test"], work / arm / "eval_test")
        summary["unseen"] = evaluate(ckpt, world, names["unseen"], work / arm / "eval_unseen")
        rows.append(summary)
        t, u = summary["test_08_10"], summary["unseen"]
        print(f"  {arm}: {summary['steps']} steps; 08-10 abs rel {t['abs_rel']:.3f} d1 {t['a1']:.3f}; "
              f"unseen abs rel {u['abs_rel']:.3f} d1 {u['a1']:.3f}", flush=True)
    result = {"command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]), "render_seconds": round(render_s, 1),
              "world": names, "pairs": pairs, "arms": rows}
    write_report(work, result, ["arm", "pairs", "steps in budget", "images/s", "08-10 abs rel", "sq rel", "RMSE", "d<1.25",
                                "unseen abs rel", "unseen d<1.25"],
                 lambda r: [r["arm"], str(r.get("pairs", "")), str(r["steps"]), str(r["images_per_s"]), *(f"{r['test_08_10'][k]:.3f}" for k in ("abs_rel", "sq_rel")),
                            f"{r['test_08_10']['rmse']:.2f}", f"{r['test_08_10']['a1']:.3f}", f"{r['unseen']['abs_rel']:.3f}",
                            f"{r['unseen']['a1']:.3f}"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
