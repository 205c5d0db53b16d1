"""The fallback's combine replayed offline: finished `advo run` drives, their parts dumped once, any fallback setting
scored again in seconds.

    .venv/bin/python tools/bench_fallback.py dump --runs bench-out/transfer-640-r2/w15 [MORE_FOLDERS ...]
    .venv/bin/python tools/bench_fallback.py score --runs FOLDER [...] [--set blend=0.75 ...] [--calibration-pairs N]

``dump``: for every finished run under --runs (``**/runs/SEQ`` with its run_config.yaml and summary.json, as
`bench_transfer` and `bench_shipped` leave them), what `advo.pipeline.classical.fallback.classical_fallback` combines:
AD-VO's motions (the run's VO checkpoint read again on the run's own cache, in the run's VO precision), the tracker's
steps, their metric lengths on the cached depth, the road's lengths and directions and the facing depth, into
RUN/fallback_parts.npz.
Each dump is checked: combined with the run's own settings the parts must give the run's trajectory (to 1e-6 m),
else the drive is reported and left out. A dump is reused while its run's trajectory is the one it was checked on.

``score``: every dumped drive combined again with the run's fallback settings changed by --set (keys of
`RotationFallbackConfig`, e.g. ``blend=0.75``, ``length_blend=1``, ``max_direction_deg=180``) and, with
--calibration-pairs, the road calibration's window (`fallback.CALIBRATION_PAIRS`); each trajectory scored by the
KITTI devkit (t_err %). Per group (the folder above runs/, its ``-sN`` world seed apart): the mean over drives with
its seed spread (`bench_transfer.summarise`) for the runs' settings and the candidate, and on how many drives the
candidate is better. A screen for choosing what to run, not a verdict: the rule is applied to `bench_transfer` /
`bench_shipped` runs of the chosen setting. Synthetic-world numbers, not KITTI numbers.
"""
from __future__ import annotations

import argparse
import dataclasses
import hashlib
import re
import sys
from pathlib import Path

import numpy as np

TOLERANCE_M = 1e-6
PARTS = "fallback_parts.npz"


def run_dirs(folders: list[Path]) -> list[Path]:
    """Finished runs under ``folders``: ``**/runs/SEQ`` holding run_config.yaml, summary.json and trajectory.txt."""
    found = set()
    for folder in folders:
        for summary in folder.glob("**/runs/*/summary.json"):
            run = summary.parent
            if (run / "run_config.yaml").is_file() and (run / "trajectory.txt").is_file():
                found.add(run)
    return sorted(found)


def group_of(run: Path) -> tuple[str, int]:
    """A run's group and world seed: the folder above runs/ (``open-road-s2`` -> ("open-road", 2)), or the folder
    above that where runs/ is a label's own (`bench_shipped`: (LABEL, 0))."""
    above = run.parent.parent.name
    m = re.fullmatch(r"(.+)-s(\d+)", above)
    return (m.group(1), int(m.group(2))) if m else (above, 0)


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def combine(parts: dict, conf, calibration_pairs: int | None = None) -> np.ndarray:
    """The run's combine on dumped parts -> poses (N, 4, 4) from the identity: `combine_motions`, then the road's
    directions, lengths and calibration where ``conf.scale_source`` is "road" (`fallback.onto_road_motions`, as
    `classical_fallback`)."""
    from advo.pipeline.classical import fallback
    from advo.pipeline.classical.fallback_combine import combine_motions
    from advo.vo.geometry import integrate

    motions, _ = combine_motions(parts["advo"], parts["classical"], parts["status"], parts["lengths"], parts["facing"], conf)
    if conf.scale_source == "road" and conf.length_blend > 0:
        fallback.onto_road_motions(motions, parts["road"], parts["road_directions"], calibration_pairs)
    return integrate(motions[:, :3, :3], motions[:, :3, 3], np.eye(3), np.zeros(3))


def run_config(run: Path):
    from advo.depth.engine.config import resolve_config
    from advo.pipeline.stages.run import RunConfig

    return resolve_config(RunConfig, str(run / "run_config.yaml"), {})


def dump_one(run: Path) -> dict:
    """The parts of one finished run (module docstring), checked against its trajectory."""
    import json

    from advo.pipeline.cache import DisparityCache
    from advo.pipeline.classical.fallback import blended_pairs, read_road
    from advo.pipeline.classical.fallback_tracking import classical_motions, facing_depth, metric_lengths
    from advo.pipeline.classical.odometry import estimate_steps
    from advo.pipeline.classical.scale import MetricDepths
    from advo.pipeline.data.inputs import open_input
    from advo.pipeline.data.kitti import CameraImages
    from advo.vo.geometry import relative_poses
    from advo.vo.inference import PosePredictor
    from advo.vo.pose_io import read_kitti_poses

    conf = run_config(run)
    summary = json.loads((run / "summary.json").read_text())
    if conf.rotation_fallback != "classical":
        raise ValueError("the run kept AD-VO alone (rotation_fallback none): nothing to replay")
    seq = open_input(conf.input, seq=conf.seq, intrinsics=conf.intrinsics, calib_file=conf.calib, max_frames=conf.max_frames)
    frames, calib, cam = CameraImages(seq, conf.cam), seq.calib, conf.cam
    disparity = DisparityCache(run / "cache").sequence(seq.name, cam=cam)
    predictor = PosePredictor.from_checkpoint(conf.vo_ckpt, device="cpu", precision=summary["vo_precision"],
                                              symmetric=conf.vo_symmetric)
    advo = relative_poses(predictor.run_sequence(disparity, batch_size=conf.batch_size))
    fx_w, baseline = calib.fx_over_width(cam), summary["baseline_m"]
    facing = np.array([facing_depth(disparity[t], fx_w, baseline) for t in range(len(disparity))])
    steps = estimate_steps(frames, calib.K(cam), conf.fallback.tracker, progress=False)
    classical, status = classical_motions(steps, calib.T_cam_cam0(cam))
    wanted = np.fromiter(blended_pairs(status, conf.fallback), bool, count=len(steps))
    lengths = metric_lengths(steps, wanted, MetricDepths(disparity, fx_w, baseline), calib.image_size(cam),
                             calib.T_cam_cam0(cam), conf.fallback.tracker)
    road = read_road(frames, steps, calib.K(cam), calib.T_cam_cam0(cam), conf.fallback)
    parts = {"advo": advo, "classical": classical, "status": status.astype(str), "lengths": lengths, "facing": facing,
             "road": road.lengths, "road_directions": road.directions,
             "poses_gt": seq.poses if seq.poses is not None else np.zeros((0, 4, 4)),
             "trajectory_sha256": digest(run / "trajectory.txt")}
    ran = read_kitti_poses(run / "trajectory.txt")
    ran = np.linalg.inv(ran[0]) @ ran
    off = float(np.abs(combine(parts, conf.fallback)[:, :3, 3] - ran[:, :3, 3]).max())
    if not off <= TOLERANCE_M:
        raise ValueError(f"the parts do not give the run's trajectory (off by {off:.3g} m): not the code that ran")
    return parts


def load_parts(run: Path) -> dict | None:
    """A run's dumped parts, None where there is none or its run's trajectory changed since."""
    path = run / PARTS
    if not path.is_file():
        return None
    parts = dict(np.load(path))
    current = "road_directions" in parts  # a dump made before the road gave directions is made again
    return parts if current and str(parts["trajectory_sha256"]) == digest(run / "trajectory.txt") else None


def dump(folders: list[Path]) -> int:
    from tqdm import tqdm

    runs = run_dirs(folders)
    if not runs:
        print(f"no finished runs under {', '.join(map(str, folders))}", file=sys.stderr)
        return 2
    failed = 0
    for run in tqdm(runs, desc="dump", unit="drive"):
        if load_parts(run) is not None:
            continue
        try:
            parts = dump_one(run)
        except (ValueError, OSError) as exc:
            failed += 1
            tqdm.write(f"{run}: {exc}")
            continue
        tmp = run / (PARTS + ".tmp.npz")
        np.savez(tmp, **parts)
        tmp.replace(run / PARTS)
    print(f"{len(runs) - failed} of {len(runs)} drives dumped or current")
    return 1 if failed else 0


def t_err(parts: dict, poses: np.ndarray) -> float | None:
    from advo.vo import devkit

    gt = parts["poses_gt"]
    if len(gt) < len(poses):
        return None
    gt = np.linalg.inv(gt[0]) @ gt[:len(poses)]
    return devkit.evaluate_sequence(gt, poses).t_err_pct


def score(folders: list[Path], settings: dict, calibration_pairs: int | None) -> dict:
    """Per group: {"run": summarise(...), "candidate": summarise(...), "better": k, "drives": n}."""
    from bench_transfer import summarise

    table: dict[str, dict[str, dict[int, list]]] = {}
    for run in run_dirs(folders):
        parts = load_parts(run)
        if parts is None:
            continue
        base = run_config(run).fallback
        candidate = dataclasses.replace(base, **settings)
        group, seed = group_of(run)
        cells = table.setdefault(group, {"run": {}, "candidate": {}})
        cells["run"].setdefault(seed, []).append(t_err(parts, combine(parts, base)))
        cells["candidate"].setdefault(seed, []).append(t_err(parts, combine(parts, candidate, calibration_pairs)))
    out = {}
    for group, cells in sorted(table.items()):
        pairs = [(a, b) for s in cells["run"] for a, b in zip(cells["run"][s], cells["candidate"][s])
                 if a is not None and b is not None]
        out[group] = {"run": summarise(cells["run"]), "candidate": summarise(cells["candidate"]),
                      "better": sum(b < a for a, b in pairs), "drives": len(pairs)}
    return out


def parse_settings(items: list[str]) -> dict:
    from advo.depth.engine.config import parse_set_overrides
    from advo.depth.errors import InputError
    from advo.pipeline.classical.fallback_config import RotationFallbackConfig

    # the road was read on the pairs the run's settings chose: those that choose them are not replayed
    keys = {f.name for f in dataclasses.fields(RotationFallbackConfig)} - {"ground", "scale_source"}
    try:
        settings = parse_set_overrides(items)
    except InputError as exc:
        raise SystemExit(f"bench_fallback: {exc}") from None
    for key in settings.keys() - keys:
        raise SystemExit(f"bench_fallback: --set {key!r}: expected KEY=VALUE with KEY one of {', '.join(sorted(keys))}")
    return settings


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("action", choices=("dump", "score"))
    p.add_argument("--runs", nargs="+", type=Path, required=True, help="folders holding finished runs (**/runs/SEQ)")
    p.add_argument("--set", dest="settings", action="append", default=[], metavar="KEY=VALUE",
                   help="score: a RotationFallbackConfig key changed for the candidate, repeatable")
    p.add_argument("--calibration-pairs", type=int, help="score: the road calibration's window for the candidate (pairs)")
    args = p.parse_args(argv)
    if args.action == "dump":
        return dump(args.runs)
    settings = parse_settings(args.settings)
    if args.calibration_pairs is not None and args.calibration_pairs < 1:
        raise SystemExit("bench_fallback: --calibration-pairs must be >= 1")
    result = score(args.runs, settings, args.calibration_pairs)
    if not result:
        print("no dumped drives: run `dump` first", file=sys.stderr)
        return 2
    print(f"candidate: {settings or 'the runs own settings'}"
          + (f", calibration over {args.calibration_pairs} pairs" if args.calibration_pairs else ""))
    print("| group | drives | runs' t_err % | candidate t_err % | candidate better on |\n| --- | --- | --- | --- | --- |")
    for group, r in result.items():
        a, b = r["run"], r["candidate"]
        print(f"| {group} | {r['drives']} | {a['mean']:.2f} +- {a['spread']:.2f} | {b['mean']:.2f} +- {b['spread']:.2f} "
              f"| {r['better']} of {r['drives']} |")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    raise SystemExit(main())
