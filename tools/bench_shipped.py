#!/usr/bin/env python3
"""The shipped weights tried as a new user would: `advo run` defaults on drives they never saw.

    .venv/bin/python tools/bench_shipped.py --work bench-out/shipped [--depth-ckpt D --vo-ckpt V]

Drives (rendered once into WORK/world by `advo synth`, at --size, default 640x192):
- the first --frames frames along each of KITTI 08, 09, 10 (the real ground-truth trajectories, the
  world's default seed 0: no training slice has it), and
- --unseen procedural drives of seeds 9000+ (street geometry, styles and colours no training run saw).

``--split val`` instead drives the validation windows of 00-07 (`VALIDATION_WINDOWS`: 300-frame stretches with
turns, defined by `tools/train_demo_weights.py`, which renders no training slice touching one)
and --unseen procedural drives of seeds 8000+ (neither the test's nor the demo's):
choose recipes and defaults there, and report 08-10 (``--split test``, the default) only for what was chosen.
``--split hard`` drives the same windows through narrow old-town streets (`advo synth --streets narrow`: one lane
each way, facades a few metres from the road) as sequences 44-47, and --unseen narrow procedural drives of seeds
8100+: the validation drives where turns face a near facade, the frames a disparity-only net reads least and
the shipped training set holds few of.
``--world-seed N`` renders the KITTI windows and drives with other scenery (world seed N, not 0, under
WORK/world[-SPLIT]-sN, the runs under WORK/LABEL-sN): a replication set for a choice made at seed 0.
``--run-set KEY=VALUE`` overrides `advo run`'s config (e.g. ``post_process=false``) for an A/B of a default.

Per drive: `advo run` with its defaults (the given or shipped checkpoints, cloud included, the classical
rotation fallback too: ``--run-set rotation_fallback=none`` is AD-VO alone), the classical baseline twice:
with the metric scale of the run's cached depth (`advo baseline --scale disparity --cache`: no ground truth,
the stronger variant) and handed the ground-truth scale (`advo baseline --scale gt`), and the depth net's error
on the drive's exact depth (`advo depth eval`: 80 m cap, no median scaling, Godard's post-processing as
`advo run` uses it). All trajectories are scored by the KITTI devkit (`advo eval`); `advo run`'s and the
baselines' per-frame motions also by condition (hard frames: all, turning, turning while a near surface
fills the view). A finished run is reused only while its saved ``run_config.yaml`` is what it would run now
and its checkpoints are the same bytes; a baseline only while its saved config is today's and the cache
it read was not rewritten. Writes WORK/LABEL/report.json and prints markdown tables. Synthetic-world numbers,
not KITTI numbers.
"""
from __future__ import annotations

import argparse
import functools
import json
import logging
import shutil
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_depth_recipe import render_stamp, synth  # noqa: E402  (one renderer for the benchmarks, stamped with its settings)
from train_demo_weights import VALIDATION_WINDOWS, parse_overrides  # noqa: E402  (KEY=VALUE items, a bad one ends the script)

KITTI_DRIVES = ("08", "09", "10")
# VALIDATION_WINDOWS (sequence name -> trajectory, first frame; 300 frames each, 180-285 degrees of turning)
# is owned by the training recipe, which never renders a slice touching one (tests/test_recipe_benches.py).
VAL_PROCEDURAL_SEED = 8000  # --split val's procedural drives 80, 81, ...: seeds 8000+
HARD_PROCEDURAL_SEED = 8100  # --split hard's narrow procedural drives 84, 85, ...: seeds 8100+
MAX_WORLD_SEED = 100  # --world-seed stays below the training slices' seeds (train_demo_weights: 100+, narrow 1000+)


def hard_windows() -> dict[str, tuple[str, int]]:
    """--split hard's drives: the validation windows 40-43 as sequences 44-47 (rendered with narrow streets)."""
    return {f"{int(name) + len(VALIDATION_WINDOWS)}": window for name, window in VALIDATION_WINDOWS.items()}
# Per-frame conditions of the hard-frames table: a sharp turn (10 deg/s at 10 Hz: an intersection or a
# tight bend, not a lane change) and a turn while a surface fills the view (the median exact depth of the
# central half of the left frame below 10 m: a facade across the corner, where a disparity-only net has
# little to read).
TURN_DEG_PER_FRAME = 1.0
NEAR_M = 10.0


def check_world_seed(world_seed: int) -> None:
    if not 0 <= world_seed < MAX_WORLD_SEED:
        raise ValueError(f"world_seed must lie in 0-{MAX_WORLD_SEED - 1}: the training slices' seeds start at {MAX_WORLD_SEED}")


def render(world: Path, frames: int, size: str, unseen: int, split: str = "test", world_seed: int = 0) -> dict[str, list[str]]:
    """Render the drives (kept when rendered with the same settings); returns {"kitti": [...], "unseen": [...]}.
    ``world_seed``: the world's seed along the KITTI trajectories (0, the default, is the one every recipe and option
    was chosen on; another renders the same windows and drives with other scenery: a replication set); the procedural
    drives keep their own seeds."""
    check_world_seed(world_seed)
    if split in ("val", "hard"):
        streets = "narrow" if split == "hard" else "drawn"
        windows = hard_windows() if split == "hard" else VALIDATION_WINDOWS
        for seq, (traj, start) in windows.items():
            synth(world, seq, frames, size, seed=world_seed, trajectory=traj, start=start, streets=streets)
        first, seed = (84, HARD_PROCEDURAL_SEED) if split == "hard" else (80, VAL_PROCEDURAL_SEED)
        names = {"kitti": list(windows), "unseen": [f"{first + j}" for j in range(unseen)]}
        for j, seq in enumerate(names["unseen"]):  # nor the test's 9000+, nor the demo's
            synth(world, seq, frames, size, seed=seed + j, streets=streets)
        return names
    names: dict[str, list[str]] = {"kitti": list(KITTI_DRIVES), "unseen": [f"{90 + j}" for j in range(unseen)]}
    for seq in names["kitti"]:
        synth(world, seq, frames, size, seed=world_seed, trajectory=seq)
    for j, seq in enumerate(names["unseen"]):
        synth(world, seq, frames, size, seed=9000 + j)
    return names


def checkpoint_bytes(depth_ckpt: str | None, vo_ckpt: str | None) -> dict[str, str]:
    """{"depth", "vo"}: the sha256 of the checkpoints a run reads (the shipped ones where None)."""
    from advo.pipeline.cache.model import checkpoint_sha
    from advo.pipeline.weights import shipped

    return {"depth": checkpoint_sha(depth_ckpt or shipped("depth.pt")), "vo": checkpoint_sha(vo_ckpt or shipped("vo.pt"))}


def same_config(saved, wanted) -> bool:
    """Whether a run's saved (resolved) config is the one ``wanted`` asks for: every key equal, where a wanted
    None or "auto" (a checkpoint, camera or precision the run resolves) matches whatever the run resolved it to;
    a key only one side has (an option added or removed since) is a difference."""
    if isinstance(wanted, dict):
        return isinstance(saved, dict) and saved.keys() == wanted.keys() and all(
            same_config(saved[k], wanted[k]) for k in wanted)
    return wanted is None or wanted == "auto" or saved == wanted


def finished_run(out: Path, timing: Path, conf, checkpoints: dict[str, str]) -> bool:
    """Whether the `advo run` in ``out`` can be reused for RunConfig ``conf``: its summary and wall time are
    there, the ``run_config.yaml`` it saved is ``conf`` (`same_config`) and it read the same checkpoint bytes."""
    from advo.depth.engine.config import load_yaml, to_dict

    saved = out / "run_config.yaml"
    if not ((out / "summary.json").is_file() and timing.is_file() and saved.is_file()):
        return False
    return same_config(load_yaml(saved), to_dict(conf)) and json.loads(timing.read_text()).get("checkpoints") == checkpoints


def run_drive(world: Path, seq: str, out: Path, depth_ckpt: str | None, vo_ckpt: str | None, base) -> tuple[dict, bool]:
    """`advo run` with the RunConfig ``base`` (its defaults, or those changed by --run-set) on one drive ->
    (its summary with the wall time of the whole call, whether it ran now rather than being reused)."""
    import dataclasses

    from advo.pipeline.stages.run import main as run_main

    timing = out.parent / f"{seq}_wall.json"
    conf = dataclasses.replace(base, input=str(world), seq=seq, out=str(out), depth_ckpt=depth_ckpt, vo_ckpt=vo_ckpt)
    checkpoints = checkpoint_bytes(depth_ckpt, vo_ckpt)
    ran = not finished_run(out, timing, conf, checkpoints)
    if ran:
        t0 = time.perf_counter()
        run_main(conf)
        timing.write_text(json.dumps({"wall_s": round(time.perf_counter() - t0, 2), "checkpoints": checkpoints}))
    summary = json.loads((out / "summary.json").read_text())
    wall = json.loads(timing.read_text())["wall_s"]
    return summary | {"wall_s": wall, "frames_per_s": round(summary["frames"] / wall, 1)}, ran


def classical_drive(world: Path, seq: str, out: Path, cache: str | None = None, rerun: bool = False,
                    scale: str | None = None) -> Path:
    """`advo baseline` on drive ``seq`` of ``world`` into ``out``: ``--scale gt``, ``--scale disparity`` from the
    disparity cache ``cache`` (the default ``scale`` where one is given), or ``scale="ground"`` (the road plane, with
    the drive's own camera height). A finished one is reused only if the config it saved is the one that would run
    now (a changed default reruns it; for ``ground`` with the camera height resolved as the stage resolves it), the
    classical code that made it is today's (`classical_code`) and not ``rerun`` (the cache it read was rewritten)."""
    from advo.depth.engine.config import load_yaml, to_dict
    from advo.pipeline.classical.config import ClassicalVOConfig
    from advo.pipeline.data.kitti import open_sequence
    from advo.pipeline.stages.classical_vo import main as classical_main, with_camera_height

    scale = scale or ("gt" if cache is None else "disparity")
    conf = ClassicalVOConfig(data=str(world), seq=seq, out=str(out), scale=scale, cache=cache).check()
    wanted = with_camera_height(conf, open_sequence(world, seq).path) if scale == "ground" else conf
    path, saved, code = out / f"{seq}.txt", out / f"{seq}_baseline.yaml", out / f"{seq}_code.txt"
    if rerun or not (path.is_file() and saved.is_file() and load_yaml(saved) == to_dict(wanted)
                     and code.is_file() and code.read_text() == classical_code()):
        classical_main(conf)
        code.write_text(classical_code())
    return path


@functools.lru_cache(maxsize=1)
def classical_code() -> str:
    """sha256 of the classical tracker's and the road's source (`advo.pipeline.classical`): a baseline kept across labels
    is reused only while the code that made it is the code that would run (its config alone does not change with it)."""
    import hashlib

    import advo.pipeline.classical as classical

    digest = hashlib.sha256()
    for source in sorted(Path(classical.__file__).parent.glob("*.py")):
        digest.update(source.name.encode() + source.read_bytes())
    return digest.hexdigest()


def depth_error(world: Path, seqs: list[str], ckpt: str, out_root: Path, post_process: bool,
                precision: str = "auto") -> dict:
    """`advo depth eval` of ``ckpt`` on ``seqs`` of ``world`` in ``precision`` (advo run's), kept under
    OUT_ROOT/depth-eval/ by what it depends on (the checkpoint's bytes, the drives' render settings, the
    post-processing, the precision resolved here): an A/B of VO checkpoints with one depth net evaluates it once,
    and another depth net, world or precision is evaluated anew."""
    import hashlib

    from advo.depth.engine.device import resolve_device
    from advo.depth.engine.precision import resolve_precision
    from advo.pipeline.cache.model import checkpoint_sha
    from advo.pipeline.stages.depth_eval import DepthEvalConfig, evaluate

    precision = resolve_precision(precision, resolve_device("auto"), inference=True).name
    key = hashlib.sha256(checkpoint_sha(ckpt).encode())
    key.update(b"" if precision == "bf16" else precision.encode())  # bf16: the key of the evaluations before it
    for seq in seqs:  # what rendered each drive
        stamp = render_stamp(world, seq)
        key.update(f"{seq}:{stamp.read_text() if stamp.is_file() else '?'};".encode())
    key.update(b"pp" if post_process else b"raw")
    out = out_root / "depth-eval" / key.hexdigest()[:16]
    saved = out / "metrics.json"  # the report `evaluate` writes (atomically) beside its config
    if saved.is_file():
        return json.loads(saved.read_text())
    return evaluate(DepthEvalConfig(ckpt=ckpt, data=str(world), sequences=tuple(seqs), caps=(80.0,), out=str(out),
                                    post_process=post_process, precision=precision))


@functools.lru_cache(maxsize=None)  # main scores two methods on the same drives: read their depth once
def facing_depth(world: Path, seq: str, frames: int) -> np.ndarray:
    """(frames,) median exact depth [m] of the central half of each left frame (80 m where none is known);
    read-only, as it is shared between calls."""
    from advo.pipeline.data.kitti import open_sequence

    sequence = open_sequence(world, seq)
    out = np.full(frames, 80.0)
    for i in range(frames):
        depth = sequence.depth(i, cam=2)
        if depth is None:
            continue
        h, w = depth.shape
        centre = depth[h // 4: 3 * h // 4, w // 4: 3 * w // 4]
        if (centre > 0).any():
            out[i] = float(np.median(centre[centre > 0]))
    out.setflags(write=False)
    return out


NEAR_TURN = f"turning, facing < {NEAR_M:g} m"


def frame_conditions(gt_euler: np.ndarray, near_depth: np.ndarray) -> dict[str, np.ndarray]:
    """The hard-frames conditions of M frame-to-frame motions: {name: (M,) bool}, from their true Euler
    angles (M, 3) and the facing depth (M,) of each pair's first frame."""
    turning = np.abs(np.degrees(gt_euler[:, 1])) >= TURN_DEG_PER_FRAME
    return {"all": np.ones(len(turning), bool), "turning": turning,
            NEAR_TURN: turning & (near_depth < NEAR_M), f"turning, facing >= {NEAR_M:g} m": turning & (near_depth >= NEAR_M)}


def hard_frames(world: Path, seqs: list[str], pred: Path) -> dict[str, dict[str, float]]:
    """Per-frame motion errors of the trajectories in ``pred`` (one SEQ.txt each) pooled over ``seqs``, for
    all frames, the turning ones and those turning while facing a near surface (`advo.vo.skill.masked_errors`)."""
    from advo.vo.pose_io import read_kitti_poses
    from advo.vo.skill import frame_motions, masked_errors

    parts = []
    for seq in seqs:
        gt = read_kitti_poses(world / "poses" / f"{seq}.txt")
        est = read_kitti_poses(pred / f"{seq}.txt")
        n = min(len(gt), len(est))
        (ge, gt_t), (pe, pt) = frame_motions(gt[:n]), frame_motions(est[:n])
        parts.append((pe, pt, ge, gt_t, facing_depth(world, seq, n - 1)))
    pe, pt, ge, gt_t, near = (np.concatenate(a) for a in zip(*parts))
    conditions = frame_conditions(ge, near)
    # nan (no such frame) becomes null: report.json stays strict JSON
    return {name: {k: ((None if v != v else round(v, 4)) if isinstance(v, float) else v)
                   for k, v in masked_errors(pe, pt, ge, gt_t, m).items()}
            for name, m in conditions.items()}


def condition_counts(world: Path) -> dict[str, int]:
    """How many frames of every sequence of a rendered world (e.g. a training world) meet the hard-frames
    conditions: {"frames", "turning", "turning, facing < 10 m"}."""
    from advo.pipeline.data.kitti import sequence_names
    from advo.vo.pose_io import read_kitti_poses
    from advo.vo.skill import frame_motions

    seqs = sequence_names(world)
    if not seqs:
        raise SystemExit(f"{world}: no sequences (expected WORLD/sequences/SEQ and WORLD/poses/SEQ.txt)")
    counts = {"frames": 0, "turning": 0, NEAR_TURN: 0}
    for seq in seqs:
        euler, _ = frame_motions(read_kitti_poses(world / "poses" / f"{seq}.txt"))
        masks = frame_conditions(euler, facing_depth(world, seq, len(euler)))
        counts["frames"] += len(euler)
        for name in ("turning", NEAR_TURN):
            counts[name] += int(masks[name].sum())
    return counts


def devkit(gt: Path, preds: dict[str, Path], seqs: list[str]) -> dict[str, dict[str, dict[str, float]]]:
    """{method: {seq: {t_err_pct, r_err_deg_per_m}}} by `advo eval` (devkit segments)."""
    from advo.pipeline.stages.evaluate import EvalConfig, evaluate

    ev = evaluate(EvalConfig(gt=str(gt), pred=tuple(str(p) for p in preds.values()), seqs=tuple(seqs)))
    return {name: {s: {"t_err_pct": round(r.t_err_pct, 3), "r_err_deg_per_m": round(r.r_err_deg_per_m, 5)}
                   for s, r in m.sequences.items()}
            for name, m in zip(preds, ev.methods)}


CLASSICAL_DISPARITY, CLASSICAL_GT = "classical (disparity scale)", "classical (GT scale)"


def headline(scores: dict[str, dict[str, dict[str, float]]], seqs: list[str], fps: dict[str, float]) -> str:
    """The markdown table per drive: `advo run` against both classical baselines (t_err %, r_err deg/m), frames/s."""
    methods = ("advo run", CLASSICAL_DISPARITY, CLASSICAL_GT)
    lines = ["| drive | " + " | ".join(f"{m} t_err % | r_err deg/m" for m in methods) + " | frames/s |",
             "| --- |" + " --- | --- |" * len(methods) + " --- |"]
    for s in seqs:
        cells = [f"{scores[m][s]['t_err_pct']:.2f} | {scores[m][s]['r_err_deg_per_m']:.4f}" for m in methods]
        lines.append(f"| {s} | " + " | ".join(cells) + f" | {fps[s]} |")
    return "\n".join(lines)


def mean(values) -> float:
    values = list(values)
    return round(sum(values) / len(values), 4) if values else float("nan")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--work", default="bench-out/shipped", help="working folder (world, runs, report.json)")
    p.add_argument("--depth-ckpt", help="depth checkpoint (default: the shipped pipeline/weights/depth.pt)")
    p.add_argument("--vo-ckpt", help="VO checkpoint (default: the shipped pipeline/weights/vo.pt)")
    p.add_argument("--frames", type=int, default=300, help="frames per drive (default 300)")
    p.add_argument("--size", default="640x192", help="render size WxH (default 640x192)")
    p.add_argument("--unseen", type=int, default=2, help="procedural drives of unseen seeds (default 2)")
    p.add_argument("--label", default="", help="name of this run in the report (e.g. the weights' commit)")
    p.add_argument("--split", choices=("test", "val", "hard"), default="test",
                   help="test: 08-10 + unseen procedural drives (default); val: the validation windows of 00-07; "
                        "hard: the same windows through narrow streets (turns facing near facades)")
    p.add_argument("--world-seed", type=int, default=0, metavar="N",
                   help="render the KITTI windows/drives at world seed N (0-99; default 0, the seed every recipe and "
                        "option was chosen on): the same trajectories with other scenery, a replication set; its world "
                        "and baseline folders get the suffix -sN")
    p.add_argument("--run-set", action="append", default=[], metavar="KEY=VALUE",
                   help="override of advo run's config (e.g. post_process=false, cloud.stride=4); repeatable")
    p.add_argument("--conditions-of", metavar="WORLD",
                   help="only count the frames of every sequence of WORLD (e.g. a training world) that meet the "
                        "hard-frames conditions, print them and exit")
    args = p.parse_args(argv)
    try:
        check_world_seed(args.world_seed)
    except ValueError as err:
        p.error(f"--world-seed: {err}")
    if args.conditions_of:
        counts = condition_counts(Path(args.conditions_of))
        print(json.dumps(counts | {"fractions": {k: round(v / max(counts["frames"], 1), 4) for k, v in counts.items() if k != "frames"}}))
        return 0
    from advo.pipeline.cli import disable_numpy_hugepage_advice

    disable_numpy_hugepage_advice()  # as the advo command does: timings of what users run
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    from advo.depth.engine.config import resolve_config
    from advo.depth.errors import InputError
    from advo.pipeline.data.sizes import parse_size
    from advo.pipeline.stages.run import RunConfig
    from advo.pipeline.weights import shipped

    run_overrides = parse_overrides(args.run_set, "--run-set")
    try:  # a misspelt or bad key stops here, before any rendering
        run_base = resolve_config(RunConfig, None, run_overrides)
    except InputError as err:
        raise SystemExit(f"--run-set: {err}") from None
    size = parse_size(args.size)
    work = Path(args.work)
    seed_suffix = f"-s{args.world_seed}" if args.world_seed else ""  # never another seed's world, baseline or runs
    suffix = ("" if args.split == "test" else f"-{args.split}") + seed_suffix
    world = work / f"world{suffix}"
    t0 = time.perf_counter()
    names = render(world, args.frames, f"{size[0]}x{size[1]}", args.unseen, args.split, args.world_seed)
    render_s = time.perf_counter() - t0
    depth_ckpt = args.depth_ckpt or str(shipped("depth.pt"))
    tag = (args.label or "run") + seed_suffix
    runs, pred_advo = work / tag / "runs", work / tag / "advo"
    classical = work / f"classical{suffix}"
    # the disparity-scale baseline reads the run's own cache (the same depth net's disparities)
    classical_disparity = work / tag / "classical-disparity"
    summaries = {}
    pred_advo.mkdir(parents=True, exist_ok=True)
    for seq in names["kitti"] + names["unseen"]:
        summaries[seq], ran = run_drive(world, seq, runs / seq, args.depth_ckpt, args.vo_ckpt, run_base)
        shutil.copyfile(runs / seq / "trajectory.txt", pred_advo / f"{seq}.txt")
        classical_drive(world, seq, classical_disparity, cache=summaries[seq]["cache"], rerun=ran)
        classical_drive(world, seq, classical)
    seqs = names["kitti"] + names["unseen"]
    methods = {"advo run": pred_advo, CLASSICAL_DISPARITY: classical_disparity, CLASSICAL_GT: classical}
    scores = devkit(world / "poses", methods, seqs)
    depth = {group: depth_error(world, names[group], depth_ckpt, work, run_base.post_process, run_base.precision)
             for group in names if names[group]}
    report = {"command": "bench_shipped.py " + " ".join(sys.argv[1:] if argv is None else argv),
              "depth_ckpt": depth_ckpt, "vo_ckpt": args.vo_ckpt or str(shipped("vo.pt")), "size": list(size),
              "frames": args.frames, "split": args.split, "world_seed": args.world_seed, "run_overrides": run_overrides, "drives": names, "render_seconds": round(render_s, 1), "trajectories": scores,
              "fps": {s: summaries[s]["frames_per_s"] for s in seqs},
              "precision": sorted({summaries[s]["precision"] for s in seqs}),
              "depth": {g: {"abs_rel": round(d["caps"]["80"]["abs_rel"], 4), "a1": round(d["caps"]["80"]["a1"], 4),
                            "report": d} for g, d in depth.items()}}
    for group in (g for g in names if names[g]):
        for method, rows in scores.items():
            report.setdefault("averages", {}).setdefault(group, {})[method] = {
                "t_err_pct": mean(rows[s]["t_err_pct"] for s in names[group]),
                "r_err_deg_per_m": mean(rows[s]["r_err_deg_per_m"] for s in names[group])}
    # the classical baseline's too: it reads RGB texture, so it tells whether a frame was readable at all
    report["hard_frames"] = {method: {group: hard_frames(world, names[group], where) for group in names if names[group]}
                             for method, where in methods.items()}
    (work / tag).mkdir(parents=True, exist_ok=True)
    (work / tag / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    print(headline(scores, seqs, report["fps"]))
    print("\n| frames (per frame) | method | group | n | yaw gain | yaw rmse deg | forward m: est / true | forward rmse m |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for method, groups in report["hard_frames"].items():
        for group, rows in groups.items():
            for name, e in rows.items():
                f = {k: ("-" if v is None else f"{v:.2f}") for k, v in e.items() if k != "frames"}  # None: no such frame
                print(f"| {name} | {method} | {group} | {e['frames']} | {f['yaw_gain']} | {f['yaw_rmse_deg']} "
                      f"| {f['forward_pred_m']} / {f['forward_gt_m']} | {f['forward_rmse_m']} |")
    print(json.dumps({"averages": report["averages"],
                      "depth": {g: {k: d[k] for k in ("abs_rel", "a1")} for g, d in report["depth"].items()}}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
