#!/usr/bin/env python3
"""Which half of a trajectory errs, its rotations or its translations? Devkit errors of two finished
trajectories of the same drives and of the two hybrids made by swapping their frame-to-frame rotations.

    .venv/bin/python tools/probe_rotation_swap.py --gt bench-out/shipped/world-val/poses \\
        --a bench-out/shipped/shipped-32bn/advo --b bench-out/shipped/classical-val

For every NAME.txt in both A and B (KITTI pose files) with GT/NAME.txt, the motions m_t = P_{t-1}^-1 P_t
of each are split into rotation and translation (the translation stays in the frame of t-1), and the
hybrids "R of A, t of B" and "R of B, t of A" are chained again. A hybrid with A's translations and B's
rotations that beats A says B's rotations are better than A's: e.g. whether the classical baseline's
essential-matrix rotations would help AD-VO. With ``--blend W ...`` also "R of A blended W toward B": each of A's
rotations moved W of the way (geodesic) toward B's, A's translations kept (`advo run`'s ``fallback.blend`` on
finished trajectories; a pair B's tracker failed on is blended too, where `advo run` keeps A's). Printed: t_err / r_err per drive and pooled per group (names
below 80: windows of KITTI trajectories; 80 and up: procedural drives). Synthetic-world numbers, not KITTI
numbers. Needs no GPU and no model: seconds on a CPU.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


def swap_rotations(rotations_from, translations_from):
    """Poses (N, 4, 4) chained from the motions' rotations of one trajectory and translations of another,
    both (N, 4, 4); the result starts at the second's first pose (`advo.pipeline.classical.fallback.with_classical_motions`
    with every pair swapped)."""
    import numpy as np

    from advo.pipeline.classical.fallback import with_classical_motions
    from advo.vo.geometry import relative_poses

    if rotations_from.shape != translations_from.shape:
        raise ValueError(f"the trajectories differ in shape: {rotations_from.shape} vs {translations_from.shape}")
    return with_classical_motions(translations_from, relative_poses(rotations_from), np.ones(len(rotations_from) - 1, bool))


def blend_toward(a, b, weight: float):
    """Poses (N, 4, 4) of A with every motion's rotation moved ``weight`` of the way toward B's (N, 4, 4), A's
    translations kept (`advo.pipeline.classical.fallback.with_classical_motions` with every pair blended)."""
    import numpy as np

    from advo.pipeline.classical.fallback import with_classical_motions
    from advo.vo.geometry import relative_poses

    if a.shape != b.shape:
        raise ValueError(f"the trajectories differ in shape: {a.shape} vs {b.shape}")
    pairs = len(a) - 1
    return with_classical_motions(a, relative_poses(b), np.zeros(pairs, bool), "advo", np.ones(pairs, bool), weight)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("--gt", required=True, type=Path, help="folder of NAME.txt ground-truth poses")
    p.add_argument("--a", required=True, type=Path, help="folder of NAME.txt poses of trajectory A (e.g. AD-VO)")
    p.add_argument("--b", required=True, type=Path, help="folder of NAME.txt poses of trajectory B (e.g. classical)")
    p.add_argument("--blend", type=float, nargs="*", default=[], metavar="W",
                   help="also A's rotations blended W of the way toward B's (W in [0, 1]), e.g. --blend 0.25 0.5 0.75")
    args = p.parse_args(argv)
    if any(not 0.0 <= w <= 1.0 for w in args.blend):
        print(f"probe_rotation_swap: error: --blend weights must lie in [0, 1], got {args.blend}", file=sys.stderr)
        return 2

    from probe_skip_fusion import print_group_averages  # tools/ is on sys.path when a script runs
    from advo.vo.devkit import evaluate_sequence
    from advo.depth.errors import InputError
    from advo.vo.pose_io import read_kitti_poses

    names = sorted(f.stem for f in args.a.glob("*.txt") if (args.b / f.name).is_file() and (args.gt / f.name).is_file())
    if not names:
        print(f"probe_rotation_swap: error: no NAME.txt in all of {args.a}, {args.b} and {args.gt}", file=sys.stderr)
        return 2
    results: dict[str, dict] = {}
    for name in names:
        try:
            gt, a, b = (read_kitti_poses(d / f"{name}.txt") for d in (args.gt, args.a, args.b))
        except InputError as e:
            print(f"probe_rotation_swap: error: {e}", file=sys.stderr)
            return 2
        if not len(gt) == len(a) == len(b):
            print(f"probe_rotation_swap: error: {name}.txt: {len(gt)} / {len(a)} / {len(b)} poses in gt / a / b",
                  file=sys.stderr)
            return 2
        variants = {"A": a, "B": b, "R of B, t of A": swap_rotations(b, a), "R of A, t of B": swap_rotations(a, b)}
        variants |= {f"R of A blended {w:g} toward B": blend_toward(a, b, w) for w in args.blend}
        for label, poses in variants.items():
            results.setdefault(label, {})[name] = evaluate_sequence(gt, poses)
        row = "  ".join(f"{label}: {r[name].t_err_pct:.2f} % / {r[name].r_err_deg_per_m:.4f}" for label, r in results.items())
        print(f"{name}: {row}", flush=True)
    print_group_averages(results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
