#!/usr/bin/env python
"""AD-VO recipe ablation on a validation split of 00-07: does the net learn to read motion?

The world (rendered once into WORK/world, reused): ``--slices`` slices of ``--frames`` frames along
each real KITTI trajectory 00-07, each slice with its own world seed. Slice ``--val-slice`` of every
trajectory is held out for validation (8 slices); the others train. 08-10 are not used: recipes are
chosen here, on 00-07, and only then measured on 08-10 by `tools/benchmark_vo.py`.

Every arm trains `ad-vo` (attention, skip-ordering, alpha-weighted MSE on Eq. 1 targets) on the exact
(oracle) disparity of the world for the same number of optimiser steps (``--steps`` of ``--batch``),
so the arms differ only in the recipe. Arms (``--arms``), ``+``-joined changes against ``mini``, the
benchmark's mini recipe (Adam 5e-4, halved once after half the steps):

    norm        target normalisation (`VOTrainConfig.normalise_targets`, TartanVO-style)
    cosine      per-step warm-up + cosine schedule instead of the step halving
    lrX         learning rate X
    tr          time reversal (`VOTrainConfig.time_reversal`: every pair also read backwards)
    alphaX      loss weight X of the rotation part instead of the paper's 350
    wuX         warm-up fraction X of the cosine schedule (with cosine)
    bn          BatchNorm after every hidden conv (`VONetConfig.norm: batch`)
    sizeWxH     the net reads (and is scored on) the exact disparity at W x H instead of ``--size``
    xK          K times ``--steps`` for this arm (e.g. a smaller input at equal training time)
    bsN         batches of N triples instead of ``--batch`` (with x0.5 for bs16: the same triples seen)

Reported per arm, on the validation slices: motion skill (`vo/skill.py`: 1 - MSE / MSE of the
training-mean motion) of forward motion and yaw, their RMSE, and the mean per-frame translation and
rotation errors; also the training-slice skill (memorisation shows as train >> validation).
With ``--seeds N`` every arm trains at seeds ``--seed`` .. ``--seed`` + N - 1 (the first in WORK/ARM, the
others in WORK/seedK/ARM) and the report adds, per arm, the mean +- std over the seeds and the paired
difference against the first arm (the seed spread of one arm is as large as most recipe changes: judge
those by the paired differences over several seeds).
Synthetic-world numbers, not KITTI numbers. Example:

    .venv/bin/python tools/bench_vo_recipe.py --work bench-out/vo-recipe --arms mini norm norm+cosine+adamw
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from bench_depth_recipe import SHARED, TRAIN_TRAJ, synth, write_report  # noqa: E402  (one renderer for the recipe benchmarks)
from world_slices import slice_starts  # noqa: E402


def render_world(root: Path, slices: int, frames: int, size: str) -> list[tuple[str, str, int]]:
    """Render the slices; returns (sequence name, trajectory, slice index) of each."""
    lengths = {t: sum(1 for _ in open(SHARED / "kitti" / "poses" / f"{t}.txt")) for t in TRAIN_TRAJ}
    names = []
    for k, traj in enumerate(TRAIN_TRAJ):
        for j, start in enumerate(slice_starts(lengths[traj], frames, slices)):
            seq = f"{20 + k * slices + j:02d}"
            synth(root, seq, frames, size, seed=300 + k * slices + j, trajectory=traj, start=start)
            names.append((seq, traj, j))
    return names


# prefix of a numeric arm token -> (VOTrainConfig level, field) it sets
NUMBER_TOKENS = {"lr": ("optim", "lr"), "alpha": ("top", "alpha"), "wu": ("optim", "warmup_fraction")}


def _whole_number(arm: str, token: str, prefix: str) -> int:
    """The integer after ``prefix`` in an arm's ``token`` (SystemExit naming the arm when there is none)."""
    try:
        return int(token[len(prefix):])
    except ValueError:
        raise SystemExit(f"arm {arm!r}: bad number in {token!r}") from None


def arm_config(arm: str, base):
    """``base`` (VOTrainConfig of the mini recipe) with the arm's ``+``-joined changes."""
    optim, top, net = {}, {}, {}
    for token in arm.split("+"):
        if token == "mini":
            continue
        if token == "norm":
            top["normalise_targets"] = True
        elif token == "cosine":
            optim["schedule"] = "cosine"
        elif token == "tr":
            top["time_reversal"] = True
        elif token == "bn":
            net["norm"] = "batch"
        elif token.startswith("size"):
            try:
                w, h = (int(v) for v in token[len("size"):].split("x"))
            except ValueError:
                raise SystemExit(f"arm {arm!r}: bad size in {token!r} (e.g. size160x48)") from None
            net["input_size"] = (w, h)
        elif token.startswith("bs"):
            top["batch_size"] = _whole_number(arm, token, "bs")
        elif token.startswith("x"):
            steps_factor(token)  # the steps, not the config (checked here, read by `steps_factor`)
        elif token.startswith(tuple(NUMBER_TOKENS)):
            prefix = next(k for k in NUMBER_TOKENS if token.startswith(k))
            where, field = NUMBER_TOKENS[prefix]
            try:
                (top if where == "top" else optim)[field] = float(token[len(prefix):])
            except ValueError:
                raise SystemExit(f"arm {arm!r}: bad number in {token!r}") from None
        else:
            raise SystemExit(f"arm {arm!r}: unknown change {token!r} (see --help)")
    return dataclasses.replace(base, optim=dataclasses.replace(base.optim, **optim), net=dataclasses.replace(base.net, **net), **top)


def steps_factor(arm: str) -> float:
    """The product of the arm's ``xK`` tokens (1 without any): its steps are ``--steps`` times this."""
    factor = 1.0
    for token in arm.split("+"):
        if token.startswith("x"):
            try:
                factor *= float(token[1:])
            except ValueError:
                raise SystemExit(f"arm {arm!r}: bad number in {token!r}") from None
            if factor <= 0:
                raise SystemExit(f"arm {arm!r}: {token!r} must be positive")
    return factor


SUMMARY_KEYS = ("forward_skill", "yaw_skill", "trans_err_m", "rot_err_deg")


def seed_summary(rows: list[dict], arms: list[str], keys=SUMMARY_KEYS) -> list[dict]:
    """Per arm (in ``arms`` order): [mean, std] over its seeds of each validation key, and for every arm
    after the first ``KEY_diff`` = [mean, std, seeds where it is > 0] of its difference from the first arm
    at the same seed. ``rows``: the benchmark's rows, each with "arm", "seed" and "validation". Sample std
    (0 for one seed)."""
    import statistics

    def spread(values: list[float]) -> list[float]:
        return [statistics.fmean(values), statistics.stdev(values) if len(values) > 1 else 0.0]

    by = {(r["arm"], r["seed"]): r["validation"] for r in rows}
    seeds = sorted({r["seed"] for r in rows})
    out = []
    for arm in arms:
        have = [s for s in seeds if (arm, s) in by]
        entry: dict = {"arm": arm, "seeds": have}
        for key in keys:
            entry[key] = spread([by[(arm, s)][key] for s in have])
            paired = [by[(arm, s)][key] - by[(arms[0], s)][key] for s in have if (arms[0], s) in by]
            if arm != arms[0] and paired:
                entry[f"{key}_diff"] = spread(paired) + [sum(d > 0 for d in paired)]
        out.append(entry)
    return out


def poses_of(world: Path, seq: str):
    from advo.vo.pose_io import read_kitti_poses

    return read_kitti_poses(world / "poses" / f"{seq}.txt")


def skill_of(model, world: Path, seqs: list[str], reference: dict, size: tuple[int, int], batch_size: int = 32) -> dict:
    """Pooled motion skill and per-frame errors on ``seqs`` (exact disparity) of ``model``: a checkpoint
    path or a `advo.vo.inference.PosePredictor` (frames read ``batch_size`` at a time)."""
    import numpy as np

    from advo.pipeline.sources.oracle import OracleDisparity
    from advo.vo.inference import PosePredictor
    from advo.vo.skill import frame_motions, motion_skill, pooled_skill

    predictor = model if isinstance(model, PosePredictor) else PosePredictor.from_checkpoint(model, device="cpu")
    oracle = OracleDisparity(world, size)
    per_seq, counts, t_err, r_err, yaw_pred, yaw_true = [], [], [], [], [], []
    for seq in seqs:
        gt = poses_of(world, seq)
        gt = np.linalg.inv(gt[0]) @ gt
        pred = predictor.run_sequence(oracle.sequence(seq), batch_size=batch_size)
        per_seq.append(motion_skill(pred, gt, reference))
        counts.append(len(gt) - 1)
        (pe, pt), (ge, gt_t) = frame_motions(pred), frame_motions(gt)
        t_err.append(np.linalg.norm(pt - gt_t, axis=1))
        r_err.append(np.degrees(np.linalg.norm(pe - ge, axis=1)))
        yaw_pred.append(pe[:, 1])
        yaw_true.append(ge[:, 1])
    out = {f"{k}_skill": round(v, 4) for k, v in pooled_skill(per_seq, counts).items()}
    out["trans_err_m"] = round(float(np.concatenate(t_err).mean()), 4)
    out["rot_err_deg"] = round(float(np.concatenate(r_err).mean()), 4)
    # least-squares slope of predicted on true yaw through 0: 1 reads turns in full, < 1 under-reads them
    yp, yt = np.concatenate(yaw_pred), np.concatenate(yaw_true)
    out["yaw_gain"] = round(float((yp * yt).sum() / max((yt * yt).sum(), 1e-12)), 4)
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work", default="bench-out/vo-recipe")
    parser.add_argument("--arms", nargs="+", default=["mini", "norm"], help="arms, e.g. norm+cosine+lr1e-3 (see above)")
    parser.add_argument("--slices", type=int, default=4, help="slices per trajectory 00-07")
    parser.add_argument("--frames", type=int, default=120, help="frames per slice")
    parser.add_argument("--val-slice", type=int, default=2, help="which slice of every trajectory validates")
    parser.add_argument("--size", default="320x96")
    parser.add_argument("--steps", type=int, default=1200, help="optimiser steps per arm")
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--precision", default="auto")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--seeds", type=int, default=1, help="train every arm at this many seeds from --seed on")
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error("--seeds must be >= 1")
    from advo.pipeline.cli import disable_numpy_hugepage_advice

    disable_numpy_hugepage_advice()  # as the advo command does (page-fault compaction in large arrays)

    from torch.utils.data import ConcatDataset

    from advo.depth.engine.config import resolve_config
    from advo.pipeline.sources.oracle import OracleDisparity
    from advo.vo.dataset import TripleDataset
    from advo.vo.skill import mean_motion
    from advo.vo.train import DataConfig, VOTrainConfig, train
    from advo.vo.variants import config_path

    width, height = (int(v) for v in args.size.split("x"))
    size = (width, height)
    base = resolve_config(VOTrainConfig, config_path("ad-vo"), {})
    base = dataclasses.replace(base, net=dataclasses.replace(base.net, input_size=size), batch_size=args.batch,
                               optim=dataclasses.replace(base.optim, lr=5e-4, lr_gamma=0.5),
                               precision=args.precision, device="cpu", seed=args.seed, log_every=50,
                               data=DataConfig(train=(), test=(), num_workers=1))
    confs = {arm: arm_config(arm, base) for arm in args.arms}  # every arm's spelling checked before any work
    work = Path(args.work)
    world = work / "world"
    t0 = time.perf_counter()
    slices = render_world(world, args.slices, args.frames, args.size)
    render_s = time.perf_counter() - t0
    train_seqs = [s for s, _, j in slices if j != args.val_slice]
    val_seqs = [s for s, _, j in slices if j == args.val_slice]
    sets: dict = {}

    def train_set_at(arm_size: tuple[int, int]):
        """The training triples on the exact disparity at ``arm_size`` (one set per size)."""
        if arm_size not in sets:
            oracle = OracleDisparity(world, arm_size)
            sets[arm_size] = ConcatDataset([TripleDataset(oracle.sequence(s), poses_of(world, s), True, arm_size, s) for s in train_seqs])
        return sets[arm_size]

    base_set = train_set_at(size)
    reference = mean_motion([poses_of(world, s) for s in train_seqs])
    rows = []
    runs = [(seed, arm, dataclasses.replace(conf, seed=seed)) for seed in range(args.seed, args.seed + args.seeds)
            for arm, conf in confs.items()]
    for seed, arm, conf in runs:
        arm_size = tuple(conf.net.input_size)
        train_set = train_set_at(arm_size)
        arm_per_epoch = -(-len(train_set) // conf.batch_size)
        arm_epochs = max(1, round(args.steps * steps_factor(arm) / arm_per_epoch))
        # the mini recipe's halving after half the steps: lr_step_epochs = epochs / 2
        conf = dataclasses.replace(conf, epochs=arm_epochs, optim=dataclasses.replace(conf.optim, lr_step_epochs=max(1, arm_epochs // 2)))
        out = work / arm if seed == args.seed else work / f"seed{seed}" / arm
        done = out / "arm.json"
        if done.is_file():
            rows.append({"seed": seed, **json.loads(done.read_text())})  # arm.json of older runs has no seed
            continue
        print(f"arm {arm} (seed {seed}): {arm_epochs} epochs x {arm_per_epoch} steps on {len(train_set)} triples", flush=True)
        start = time.perf_counter()
        resume = (out / "checkpoints" / "last.pt").is_file()
        ckpt = train(conf, train_set, out, resume=resume)
        row = {"arm": arm, "seed": seed, "steps": arm_epochs * arm_per_epoch, "train_seconds": round(time.perf_counter() - start, 1),
               "size": f"{arm_size[0]}x{arm_size[1]}",
               "validation": skill_of(ckpt, world, val_seqs, reference, arm_size),
               "training": skill_of(ckpt, world, train_seqs[:: max(1, len(train_seqs) // 8)], reference, arm_size)}
        done.write_text(json.dumps(row, indent=2) + "\n")
        rows.append(row)
        v = row["validation"]
        print(f"  {arm}: val forward skill {v['forward_skill']:.3f}, yaw skill {v['yaw_skill']:.3f}, "
              f"trans err {v['trans_err_m']:.3f} m, rot err {v['rot_err_deg']:.3f} deg, yaw gain {v['yaw_gain']:.3f}", flush=True)
    result = {"command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]), "render_seconds": round(render_s, 1),
              "train": train_seqs, "validation": val_seqs, "triples": len(base_set), "arms": rows}
    if args.seeds > 1:
        result["summary"] = seed_summary(rows, list(confs))
    write_report(work, result, ["arm", "seed", "steps", "train s", "val forward skill", "val yaw skill", "val lateral skill",
                                "val trans err [m]", "val rot err [deg]", "val yaw gain", "train forward / yaw skill"],
                 lambda r: [r["arm"], str(r["seed"]), str(r["steps"]), str(r["train_seconds"]),
                            *(f"{r['validation'][k]:.3f}" for k in ("forward_skill", "yaw_skill", "lateral_skill", "trans_err_m", "rot_err_deg")),
                            f"{r['validation']['yaw_gain']:.3f}" if "yaw_gain" in r["validation"] else "-",
                            f"{r['training']['forward_skill']:.3f} / {r['training']['yaw_skill']:.3f}"])
    if args.seeds > 1:
        print(f"\nover seeds {args.seed}..{args.seed + args.seeds - 1}: mean +- std; paired difference from {next(iter(confs))} "
              "(mean +- std, seeds where > 0)")
        print("| arm | " + " | ".join(SUMMARY_KEYS) + " |")
        print("|" + " --- |" * (len(SUMMARY_KEYS) + 1))
        for e in result["summary"]:
            cells = [f"{e[k][0]:.3f} +- {e[k][1]:.3f}" + (f" ({e[k + '_diff'][0]:+.3f} +- {e[k + '_diff'][1]:.3f}, {e[k + '_diff'][2]}/{len(e['seeds'])})"
                                                        if k + "_diff" in e else "") for k in SUMMARY_KEYS]
            print(f"| {e['arm']} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
