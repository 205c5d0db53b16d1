#!/usr/bin/env python
"""Benchmark: the vectorised devkit (`advo.vo.devkit`) on all 11 KITTI ground-truth sequences (00-10).

Each ground truth is evaluated against a perturbed copy (frame-to-frame motions re-integrated with
rotation noise and a 1 % scale drift, fixed seed). Loading and perturbing are excluded from the
timings. Reported: the minimum over ``--repeats`` calls of
- ``devkit``: `sequence_errors` + the pooled `mean_errors` for all 11 sequences (what the C++
  ``evaluate_odometry`` computes),
- ``full``: `evaluate_sequence` (devkit + ATE + RPE) for all 11 and `summarize`,
- ``loop``: a plain Python loop port of the C++ code, as in kitti-odom-eval,
and the loop/devkit ratio.

    .venv/bin/python tools/bench_eval.py [--poses ../shared/kitti/poses] [--repeats 7]
"""
from __future__ import annotations

import argparse
import math
import os
import platform
import time
from pathlib import Path

import numpy as np

from advo.vo import devkit
from advo.vo.pose_io import read_kitti_poses

DEFAULT_POSES = Path(__file__).resolve().parents[1].parent / "shared" / "kitti" / "poses"


def perturb(gt: np.ndarray, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    rel = np.linalg.inv(gt[:-1]) @ gt[1:]
    w = rng.normal(0, 2e-4, (len(rel), 3))
    th = np.linalg.norm(w, axis=1, keepdims=True)
    k = w / np.maximum(th, 1e-15)
    K = np.zeros((len(rel), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K -= np.swapaxes(K, 1, 2)
    s, c = np.sin(th)[:, :, None], np.cos(th)[:, :, None]
    noise = np.eye(3) + s * K + (1 - c) * K @ K
    rel[:, :3, :3] = noise @ rel[:, :3, :3]
    rel[:, :3, 3] *= 1.01 + rng.normal(0, 0.02, (len(rel), 1))
    out = np.empty_like(gt)
    out[0] = gt[0]
    for i in range(len(rel)):
        out[i + 1] = out[i] @ rel[i]
    return out


def loop_eval(poses_gt, poses_result):
    """kitti-odom-eval style: Python loops over first frames, lengths and the last-frame search."""
    lengths = [100, 200, 300, 400, 500, 600, 700, 800]
    dist = [0.0]
    for i in range(1, len(poses_gt)):
        d = poses_gt[i - 1][:3, 3] - poses_gt[i][:3, 3]
        dist.append(dist[i - 1] + math.sqrt(d[0] ** 2 + d[1] ** 2 + d[2] ** 2))
    errs = []
    for first in range(0, len(poses_gt), 10):
        for length in lengths:
            last = -1
            for i in range(first, len(dist)):
                if dist[i] > dist[first] + length:
                    last = i
                    break
            if last == -1:
                continue
            dg = np.linalg.inv(poses_gt[first]) @ poses_gt[last]
            dr = np.linalg.inv(poses_result[first]) @ poses_result[last]
            e = np.linalg.inv(dr) @ dg
            r = math.acos(max(min(0.5 * (e[0, 0] + e[1, 1] + e[2, 2] - 1.0), 1.0), -1.0))
            t = math.sqrt(e[0, 3] ** 2 + e[1, 3] ** 2 + e[2, 3] ** 2)
            errs.append((first, r / length, t / length, length, length / (0.1 * (last - first + 1))))
    return errs


def best_of(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--poses", type=Path, default=DEFAULT_POSES, help="folder with 00.txt .. 10.txt")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--loop-repeats", type=int, default=3)
    args = ap.parse_args(argv)

    gts = [read_kitti_poses(args.poses / f"{s:02d}.txt") for s in range(11)]
    preds = [perturb(g, seed) for seed, g in enumerate(gts)]
    frames = sum(len(g) for g in gts)

    def run_devkit():
        parts = [devkit.sequence_errors(g, p) for g, p in zip(gts, preds)]
        return devkit.mean_errors(devkit.concat_errors(parts)), sum(len(x) for x in parts)

    def run_full():
        return devkit.summarize([devkit.evaluate_sequence(g, p) for g, p in zip(gts, preds)])

    def run_loop():
        errs = [e for g, p in zip(gts, preds) for e in loop_eval(g, p)]
        return float(np.mean([e[2] for e in errs])), len(errs)

    (t_mean, _), n_seg = run_devkit()
    loop_mean, n_loop = run_loop()
    assert n_loop == n_seg and abs(loop_mean - t_mean) < 1e-5 * abs(loop_mean), (loop_mean, t_mean)
    run_full()  # warm-up
    t_devkit = best_of(run_devkit, args.repeats)
    t_full = best_of(run_full, args.repeats)
    t_loop = best_of(run_loop, args.loop_repeats)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cpus, "
          f"numpy {np.__version__}, python {platform.python_version()}")
    print(f"11 sequences 00-10, {frames} frames, {n_seg} sub-sequences, pooled t_err {100 * t_mean:.3f} %")
    print(f"devkit (sequence_errors + pooled mean), min of {args.repeats}: {t_devkit * 1e3:8.1f} ms")
    print(f"full   (devkit + ATE + RPE + summary),  min of {args.repeats}: {t_full * 1e3:8.1f} ms")
    print(f"loop   (Python port, kitti-odom-eval),  min of {args.loop_repeats}: {t_loop * 1e3:8.1f} ms")
    print(f"speed-up vs loop: devkit {t_loop / t_devkit:.0f}x, full {t_loop / t_full:.0f}x")


if __name__ == "__main__":
    main()
