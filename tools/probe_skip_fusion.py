#!/usr/bin/env python3
"""Does the skip pair's reading help at inference? AD-VO's consecutive motions against motions fused with
the (t, t+2) readings that skip-ordering trains, on finished `advo run` folders (their disparity caches).

    .venv/bin/python tools/probe_skip_fusion.py --runs bench-out/shipped/val-w32x6-pp/runs \\
        --gt bench-out/shipped/world-val/poses --vo-ckpt pipeline/weights/vo.pt

For every run folder RUNS/NAME (with NAME/cache from `advo run` and GT/NAME.txt) the net reads each
consecutive pair c_t = M(t -> t+1) and each skip pair s_t = M(t -> t+2) (both ways, if the net was trained
with time reversal). A fused c_t averages, in Euler angles and translation, c_t with the two estimates the
skip pairs give of it, c_{t-1}^-1 s_{t-1} and s_t c_{t+1}^-1, each weighted ``w`` (``--weights``). Printed:
devkit t_err / r_err per drive and pooled per group (names below 80: windows of KITTI trajectories; 80 and
up: procedural drives), and per drive the summed yaw and the mean forward step of c and of s / 2 against
the ground truth. Synthetic-world numbers, not KITTI numbers.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


def fuse(c, s, weight: float):
    """(N-1, 4, 4) consecutive and (N-2, 4, 4) skip motions -> (N-1, 4, 4) fused consecutive motions."""
    import numpy as np

    from advo.vo.geometry import euler_to_matrix, matrix_to_euler, to_homogeneous

    n = len(c)
    euler, trans, total = matrix_to_euler(c[:, :3, :3]), c[:, :3, 3].copy(), np.ones(n)
    from_before = np.linalg.inv(c[:-1]) @ s  # estimates of c_1 .. c_{n-1}
    from_after = s @ np.linalg.inv(c[1:])  # estimates of c_0 .. c_{n-2}
    for est, idx in ((from_before, np.arange(1, n)), (from_after, np.arange(0, n - 1))):
        euler[idx] += weight * matrix_to_euler(est[:, :3, :3])
        trans[idx] += weight * est[:, :3, 3]
        total[idx] += weight
    return to_homogeneous(euler_to_matrix(euler / total[:, None]), trans / total[:, None])


def read_pairs(predictor, frames, step: int):
    """Motions (N - step, 4, 4) of frame t + step relative to t, read by the net in batches."""
    import numpy as np
    import torch

    from advo.vo.geometry import euler_to_matrix, to_homogeneous

    eulers, transes = [], []
    with torch.inference_mode():
        for i in range(0, len(frames) - step, 64):
            j = min(i + 64, len(frames) - step)
            euler, trans = predictor.predict_pairs(frames[i:j], frames[i + step:j + step])
            eulers.append(euler.double().numpy())
            transes.append(trans.double().numpy())
    return to_homogeneous(euler_to_matrix(np.concatenate(eulers)), np.concatenate(transes))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("--runs", required=True, type=Path, help="folder of `advo run` outputs, one per drive")
    p.add_argument("--gt", required=True, type=Path, help="folder of NAME.txt ground-truth poses")
    p.add_argument("--vo-ckpt", default="pipeline/weights/vo.pt")
    p.add_argument("--weights", type=float, nargs="+", default=[0.5, 1.0], help="weights of the skip estimates")
    p.add_argument("--threads", type=int, default=0)
    args = p.parse_args(argv)
    import numpy as np
    import torch

    from advo.pipeline.cache import DisparityCache
    from advo.vo.dataset import FrameDataset
    from advo.vo.devkit import evaluate_sequence
    from advo.vo.geometry import integrate, matrix_to_euler
    from advo.vo.inference import PosePredictor
    from advo.vo.pose_io import read_kitti_poses

    if args.threads:
        torch.set_num_threads(args.threads)
    predictor = PosePredictor.from_checkpoint(args.vo_ckpt, "cpu")
    runs = sorted(d for d in args.runs.iterdir() if (d / "cache").is_dir())
    if not runs:
        print(f"probe_skip_fusion: error: {args.runs}: no run folder with a cache", file=sys.stderr)
        return 2
    results: dict[str, dict] = {}
    for run in runs:
        cache_dir = next(d for d in (run / "cache").iterdir() if d.is_dir())
        seq = DisparityCache(cache_dir).sequence(run.name, cam=2)
        data = FrameDataset(seq, predictor.input_size)
        frames = torch.stack([data[k] for k in range(len(data))])
        c, s = read_pairs(predictor, frames, 1), read_pairs(predictor, frames, 2)
        gt = read_kitti_poses(args.gt / f"{run.name}.txt")
        variants = {"consecutive": c, **{f"fused w={w:g}": fuse(c, s, w) for w in args.weights}}
        for label, motions in variants.items():
            results.setdefault(label, {})[run.name] = evaluate_sequence(gt, integrate(motions[:, :3, :3], motions[:, :3, 3]))
        gt1, gt2 = np.linalg.inv(gt[:-1]) @ gt[1:], np.linalg.inv(gt[:-2]) @ gt[2:]
        yaw = lambda m: float(np.degrees(matrix_to_euler(m[:, :3, :3])[:, 1].sum()))  # noqa: E731
        errors = "  ".join(f"{label} {r[run.name].t_err_pct:.2f} % / {r[run.name].r_err_deg_per_m:.4f}" for label, r in results.items())
        print(f"{run.name}: {errors}  | yaw sum c {yaw(c):.1f}, s/2 {yaw(s) / 2:.1f}, gt {yaw(gt1):.1f} deg;"
              f" forward c {c[:, 2, 3].mean():.3f}, s/2 {s[:, 2, 3].mean() / 2:.3f}, gt {gt1[:, 2, 3].mean():.3f} m"
              f" (gt s/2 {gt2[:, 2, 3].mean() / 2:.3f})", flush=True)
    print_group_averages(results)
    return 0


def print_group_averages(results: dict[str, dict[str, object]]) -> None:
    """Print the devkit average of each variant ({label: {drive name: SequenceResult}}) per group of
    bench_shipped's drives: names below 80 are windows of KITTI trajectories, 80 and up procedural drives."""
    from advo.vo.devkit import summarize

    for group, keep in (("KITTI windows", lambda n: int(n) < 80), ("procedural", lambda n: int(n) >= 80)):
        for label, per_drive in results.items():
            chosen = [r for name, r in per_drive.items() if name.isdigit() and keep(name)]
            if chosen:
                avg = summarize(chosen)["avg"]
                print(f"{group}, {label}: {avg['t_err_pct']:.2f} % / {avg['r_err_deg_per_m']:.4f} deg/m")


if __name__ == "__main__":
    sys.exit(main())
