#!/usr/bin/env python3
"""The classical baseline's metric scale from the road against the depth net's and the ground truth's.

    .venv/bin/python tools/bench_ground.py --work bench-out/ground [--split val hard] [--scales ground gt disparity]

On the validation windows of 00-07 (``--split val``: `bench_shipped.VALIDATION_WINDOWS`, 300 frames each, rendered by
`bench_shipped.render` at --size, world seed --world-seed) and the same windows through narrow streets (``hard``),
per window: `advo baseline --scale ground` (the road plane and the camera's height, `advo.pipeline.classical.ground`;
no ground truth, no depth net), ``--scale disparity`` (the shipped depth net's disparities, cached by `advo cache`)
and ``--scale gt`` (one factor from the ground truth's position range), each by `bench_shipped.classical_drive`. Each is
scored by the KITTI devkit (`advo eval`: t_err, r_err) and by its path length over the truth's. 08-10 are never
driven here. Writes WORK/report-SPLITS.json and prints a markdown table. Synthetic-world numbers, not KITTI numbers.
"""
from __future__ import annotations

import argparse
import json
import logging
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_shipped import classical_drive, devkit, mean, render  # noqa: E402  (one renderer and one scoring for the benchmarks)

SCALES = ("ground", "disparity", "gt")


def path_ratio(gt: Path, pred: Path) -> float:
    """Length of the estimated path over the truth's (KITTI pose files of one drive)."""
    from advo.vo.pose_io import read_kitti_poses

    lengths = [np.linalg.norm(np.diff(read_kitti_poses(p)[:, :3, 3], axis=0), axis=1).sum() for p in (gt, pred)]
    return float(lengths[1] / lengths[0])


def disparity_cache(world: Path, seqs: list[str], out: Path) -> str:
    """`advo cache` of the shipped depth net over ``seqs`` of ``world`` (resumable: a finished one returns at once)
    -> the cache folder it prints."""
    from advo.pipeline.weights import shipped

    cmd = [str(Path(sys.executable).parent / "advo"), "-q", "cache", "--ckpt", str(shipped("depth.pt")),
           "--data", str(world), "--seq", *seqs, "--out", str(out)]
    return subprocess.run(cmd, check=True, capture_output=True, text=True).stdout.strip().splitlines()[-1]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--work", default="bench-out/ground", help="working folder (worlds, baselines, reports)")
    p.add_argument("--split", nargs="+", choices=("val", "hard"), default=["val", "hard"])
    p.add_argument("--scales", nargs="+", choices=SCALES, default=list(SCALES))
    p.add_argument("--frames", type=int, default=300, help="frames per window (default 300)")
    p.add_argument("--size", default="640x192", help="render size WxH (default 640x192)")
    p.add_argument("--world-seed", type=int, default=0, metavar="N", help="world seed of the renders (0-99; default 0)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    work = Path(args.work)
    report = {"command": "bench_ground.py " + " ".join(sys.argv[1:] if argv is None else argv), "splits": {}}
    for split in args.split:
        suffix = f"-{split}" + (f"-s{args.world_seed}" if args.world_seed else "")
        world = work / f"world{suffix}"
        seqs = render(world, args.frames, args.size, 0, split, args.world_seed)["kitti"]
        folders, seconds = {}, {}
        for scale in args.scales:
            t0 = time.perf_counter()
            out = work / f"classical-{scale}{suffix}"
            cache = disparity_cache(world, seqs, work / "cache") if scale == "disparity" else None
            for seq in seqs:
                classical_drive(world, seq, out, cache=cache, scale=scale)
            folders[scale], seconds[scale] = out, round(time.perf_counter() - t0, 1)
        scores = devkit(world / "poses", folders, seqs)
        rows = {scale: {seq: scores[scale][seq] | {"path_ratio": round(path_ratio(world / "poses" / f"{seq}.txt",
                                                                                  folders[scale] / f"{seq}.txt"), 4)}
                        for seq in seqs} for scale in args.scales}
        ground_stats = {seq: json.loads((folders["ground"] / f"{seq}_baseline.json").read_text())
                        for seq in seqs} if "ground" in folders else {}
        report["splits"][split] = {"windows": seqs, "rows": rows, "seconds": seconds, "ground_stats": ground_stats,
                                   "means": {scale: {"t_err_pct": mean(r[s]["t_err_pct"] for s in seqs),
                                                     "path_ratio": mean(r[s]["path_ratio"] for s in seqs)}
                                             for scale, r in rows.items()}}
        print(f"\n{split} (world seed {args.world_seed}):")
        print("| window | " + " | ".join(f"{s}: t_err % / r_err deg/m / path ratio" for s in args.scales) + " |")
        print("| --- |" + " --- |" * len(args.scales))
        for seq in seqs + ["mean"]:
            cells = []
            for scale in args.scales:
                if seq == "mean":
                    m = report["splits"][split]["means"][scale]
                    cells.append(f"**{m['t_err_pct']:.2f}** / - / {m['path_ratio']:.3f}")
                else:
                    r = rows[scale][seq]
                    cells.append(f"{r['t_err_pct']:.2f} / {r['r_err_deg_per_m']:.4f} / {r['path_ratio']:.3f}")
            print(f"| {seq} | " + " | ".join(cells) + " |")
    work.mkdir(parents=True, exist_ok=True)
    name = "report-" + "-".join(args.split) + (f"-s{args.world_seed}" if args.world_seed else "") + ".json"
    (work / name).write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
