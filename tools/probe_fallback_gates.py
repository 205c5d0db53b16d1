#!/usr/bin/env python3
"""Which pairs should take a classical motion, and which one? Devkit errors of AD-VO's trajectories with the
motions of the essential matrix or of the joint refinement (`advo.pipeline.classical.pnp`) swapped in under several gates.

    .venv/bin/python tools/probe_fallback_gates.py --world bench-out/shipped/world-hard \\
        --runs bench-out/shipped/hard-lr1e3-alone/runs --seqs 44,45,46,47

RUNS/NAME holds a finished `advo run --rotation-fallback none` of drive NAME of WORLD (bench_shipped's
``--run-set rotation_fallback=none``): its trajectory.txt (AD-VO alone), its disparity cache and summary.json
(the metric baseline). For every drive, the classical tracker runs over every frame once per source
("essential": `advo baseline`'s two-view estimate; "joint": the epipolar errors refined with the reprojection
errors of the tracks lifted by the cached depth), and each gate below takes that source's rotation (with AD-VO's
step, and for "joint" also its metric step) in the pairs it opens:

- near < 11 m, |yaw| >= 0.42 deg: `advo run`'s gate (`RotationFallbackConfig`'s defaults);
- near < 20 m, |yaw| >= 0.42 deg; |yaw| >= 0.42 deg at any depth; every pair.

``--oracle`` adds the ground truth's motions under each gate: what a perfect reading of those pairs would give.
The essential matrix under the default gate reproduces `advo run --rotation-blend 0 --length-blend 0` offline (its
tracker, heading coupling included, over every frame instead of the near spans: within a few hundredths of a point
when it was written, before the coupling); `advo run`'s defaults also
blend every pair, which this probe does not (tools/probe_fallback_variants.py tries those settings). Printed: t_err per drive
(pairs swapped) and the mean over the drives. Synthetic-world numbers, not KITTI numbers. CPU: about a minute
a drive at 640x192 (the joint refinement's least squares).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

GATES = {  # name -> (near_m, min_yaw_deg); near_m None: any depth
    "near < 11 m, yaw >= 0.42 (advo run's)": (11.0, 0.42),
    "near < 20 m, yaw >= 0.42": (20.0, 0.42),
    "yaw >= 0.42, any depth": (None, 0.42),
    "every pair": (None, 0.0),
}


def classical_motions(world: Path, name: str, run: Path) -> dict:
    """The essential matrix's and the joint refinement's motions of camera 2 over every pair of drive ``name``,
    as camera 0's (N-1, 4, 4) (the identity where the camera stood or the pair failed), which pairs did not fail
    (N-1,) bool each, and the facing depth of every frame (N,)."""
    import numpy as np

    from advo.depth.rig import disparity_to_depth
    from advo.pipeline.cache.reader import DisparityCache
    from advo.pipeline.classical.fallback import RotationFallbackConfig, facing_depth
    from advo.pipeline.classical.odometry import estimate_steps, to_cam0
    from advo.pipeline.classical.pnp import pnp_steps
    from advo.pipeline.data.kitti import CameraImages, open_sequence
    from advo.pipeline.stages.run import fallback_tracker
    from advo.vo.geometry import to_homogeneous

    seq, cam = open_sequence(world, name), 2
    caches = sorted((run / "cache").glob("disp-*"))
    if not caches:
        raise FileNotFoundError(f"{run / 'cache'}: no disparity cache (run advo run there first)")
    disparity = DisparityCache(caches[0]).sequence(name, cam)
    baseline = json.loads((run / "summary.json").read_text())["baseline_m"]
    fx_w, K, conf = seq.calib.fx_over_width(cam), seq.calib.K(cam), fallback_tracker(RotationFallbackConfig())  # advo run's
    depths = [disparity_to_depth(disparity[t], fx_w, baseline).reshape(disparity[t].shape[-2:]) for t in range(len(disparity))]
    images = CameraImages(seq, cam)
    out = {"facing": np.array([facing_depth(disparity[t], fx_w, baseline) for t in range(len(disparity))])}
    for source, steps in (("essential", estimate_steps(images, K, conf, progress=False)),
                          ("joint", pnp_steps(images, depths, K, conf, method="joint"))):
        motions = to_homogeneous(np.stack([s.R for s in steps]), np.stack([s.t for s in steps]))
        motions[[s.status != "ok" for s in steps]] = np.eye(4)  # a standing camera's motion; a failed pair's placeholder
        out[source] = to_cam0(motions, seq.calib.T_cam_cam0(cam))
        out[f"{source}_ok"] = np.array([s.status != "failed" for s in steps])  # a failed pair keeps AD-VO's motion
    return out


def gate_mask(facing, motions, near_m: float | None, min_yaw_deg: float):
    """facing (N,) metres, motions (N-1, 4, 4) -> (N-1,) bool: the pairs a gate opens on, by `advo run`'s own
    `fallback_mask` (near_m None: any depth, sky included)."""
    import numpy as np

    from advo.pipeline.classical.fallback import RotationFallbackConfig, fallback_mask

    facing = np.asarray(facing, dtype=np.float64)
    if near_m is None:  # every frame "faces" something nearer than any bound
        facing, near_m = np.zeros_like(facing), 1.0
    return fallback_mask(facing, motions, RotationFallbackConfig(near_m=near_m, min_yaw_deg=min_yaw_deg))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("--world", required=True, type=Path, help="the rendered world (WORLD/poses/NAME.txt, WORLD/sequences/NAME)")
    p.add_argument("--runs", required=True, type=Path, help="folder of finished AD-VO-alone runs, one per drive (RUNS/NAME)")
    p.add_argument("--seqs", required=True, help="comma-separated drive names, e.g. 44,45,46,47")
    p.add_argument("--oracle", action="store_true",
                   help="also swap in the ground truth's motions under each gate (essential matrix's gate): a diagnostic of "
                        "what a perfect reading of those pairs would give these drives, not a method")
    args = p.parse_args(argv)

    import numpy as np

    from advo.depth.errors import InputError
    from advo.pipeline.classical.fallback import with_classical_motions
    from advo.vo.devkit import evaluate_sequence
    from advo.vo.geometry import relative_poses
    from advo.vo.pose_io import read_kitti_poses

    rows: dict[str, list[tuple[float, int]]] = {}
    for name in [s for s in args.seqs.split(",") if s]:
        try:
            gt = read_kitti_poses(args.world / "poses" / f"{name}.txt")
            alone = read_kitti_poses(args.runs / name / "trajectory.txt")
            motions = classical_motions(args.world, name, args.runs / name)
        except (InputError, FileNotFoundError, KeyError) as e:
            print(f"probe_fallback_gates: error: {name}: {e}", file=sys.stderr)
            return 2
        if len(gt) != len(alone):
            print(f"probe_fallback_gates: error: {name}: {len(gt)} ground-truth poses, {len(alone)} in the run", file=sys.stderr)
            return 2
        gt = np.linalg.inv(gt[0]) @ gt  # the runs start at the identity
        rows.setdefault("AD-VO alone", []).append((evaluate_sequence(gt, alone).t_err_pct, 0))
        readings = [("essential", motions["essential"], motions["essential"], motions["essential_ok"], ("advo",)),
                    ("joint", motions["joint"], motions["joint"], motions["joint_ok"], ("advo", "classical"))]
        if args.oracle:  # the essential matrix's gate, the ground truth's motions swapped in
            readings.insert(0, ("ground truth (diagnostic)", relative_poses(gt), motions["essential"],
                                motions["essential_ok"], ("advo", "classical")))
        for gate, (near_m, min_yaw) in GATES.items():
            for source, swapped, gated_by, ok, steps in readings:
                mask = gate_mask(motions["facing"], gated_by, near_m, min_yaw) & ok
                for step in steps:
                    poses = with_classical_motions(alone, swapped, mask, step)
                    label = f"{source}, {'its own step' if step == 'classical' else 'AD-VO step'}, {gate}"
                    rows.setdefault(label, []).append((evaluate_sequence(gt, poses).t_err_pct, int(mask.sum())))
        print(f"{name}: done", file=sys.stderr, flush=True)
    print("| gate and source | " + " | ".join(args.seqs.split(",")) + " | mean |")
    print("| --- |" + " --- |" * (len(args.seqs.split(",")) + 1))
    for label, values in rows.items():
        cells = " | ".join(f"{t:.2f} ({n})" for t, n in values)
        print(f"| {label} | {cells} | {np.mean([t for t, _ in values]):.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
