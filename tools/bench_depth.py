#!/usr/bin/env python
"""Benchmark of stage one on the synthetic world along real KITTI trajectories (CPU, bounded time).

1. Renders short slices of KITTI odometry trajectories 00-10 with `advo synth --trajectory
   ../shared/kitti/poses/NN.txt` (skipped when ``--world`` points at an existing world).
2. Trains the network on 00-07 for at most ``--train-seconds`` of wall time (stopping at an epoch end;
   the lr schedule is laid out for ``--epochs`` and is cut short by the budget).
3. Evaluates on 08-10 against the world's exact depth (caps 80 m and 50 m, no median scaling).
4. Measures training images/s, inference frames/s (batch 1 and 8, with and without Godard's
   post-processing), the network's FLOPs per frame (torch.utils.flop_counter) and the fraction of this
   machine's fp32 matmul peak (measured here with a large matmul) that inference reaches.

Synthetic-world numbers are NOT comparable with Godard et al.'s KITTI Eigen-split results.
Example (a few minutes on 2 cores):
    .venv/bin/python tools/bench_depth.py --out bench-out/depth --frames 40 --size 320x96 --train-seconds 120
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
SHARED = HERE.parent.parent / "shared"


class BudgetReached(Exception):
    pass


def render_world(out: Path, frames: int, size: str, start: int) -> float:
    """Render sequences 00-10 (``frames`` frames from ``start``) unless present; returns seconds spent."""
    t0 = time.perf_counter()
    for n in range(11):
        seq = f"{n:02d}"
        if (out / "sequences" / seq / "image_3").is_dir() and len(list((out / "sequences" / seq / "image_3").glob("*.png"))) >= frames:
            continue
        cmd = [str(Path(sys.executable).parent / "advo"), "-q", "synth", "--out", str(out), "--seq", seq,
               "--trajectory", str(SHARED / "kitti" / "poses" / f"{seq}.txt"), "--start", str(start),
               "--frames", str(frames), "--size", size, "--seed", str(n), "--overwrite"]  # our own work folder
        subprocess.run(cmd, check=True)
    return time.perf_counter() - t0


def matmul_peak_gflops(n: int = 2048, repeats: int = 10) -> float:
    """Best-of fp32 matmul throughput of this machine (GFLOP/s), 2 n^3 FLOPs per product."""
    import torch

    a, b = torch.randn(n, n), torch.randn(n, n)
    torch.mm(a, b)
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        torch.mm(a, b)
        best = min(best, time.perf_counter() - t)
    return 2 * n**3 / best / 1e9


def model_gflops(model, width: int, height: int) -> float:
    """FLOPs of one forward pass at (height, width), batch 1 (FlopCounterMode counts a MAC as 2)."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    counter = FlopCounterMode(display=False)
    with torch.inference_mode(), counter:
        model(torch.rand(1, 3, height, width, dtype=next(model.parameters()).dtype))  # a bf16 predictor's copy is bf16
    return counter.get_total_flops() / 1e9


def inference_fps(predictor, width: int, height: int, batch: int, seconds: float = 8.0) -> dict[str, float]:
    """Frames/s of `predictor.predict` over ``seconds``: median and best call (robust to other jobs' bursts)."""
    import statistics

    import torch

    images = torch.rand(batch, 3, height, width)
    predictor.predict(images)
    times, start = [], time.perf_counter()
    while time.perf_counter() - start < seconds or len(times) < 5:
        t = time.perf_counter()
        predictor.predict(images)
        times.append(time.perf_counter() - t)
    return {"median": batch / statistics.median(times), "best": batch / min(times)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="bench-out/depth")
    parser.add_argument("--world", help="existing synthetic world root (skips rendering)")
    parser.add_argument("--frames", type=int, default=40, help="frames per sequence slice")
    parser.add_argument("--start", type=int, default=0, help="first frame of every slice")
    parser.add_argument("--size", default="320x96", help="rendered and training size WxH")
    parser.add_argument("--encoder", default="lite")
    parser.add_argument("--epochs", type=int, default=30, help="schedule length (the time budget usually stops earlier)")
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--lr", type=float, default=1e-4)
    parser.add_argument("--train-seconds", type=float, default=120.0)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: default)")
    parser.add_argument("--ckpt", help="evaluate and time this checkpoint instead of training (training rate from its history)")
    args = parser.parse_args(argv)

    import torch

    from advo.depth.inference import DisparityPredictor
    from advo.depth.networks import DepthNetConfig
    from advo.depth.train import DepthTrainConfig, train
    from advo.pipeline.data.stereo_pairs import StereoDataConfig, StereoPairDataset, rig_meta
    from advo.pipeline.stages.depth_eval import NOT_COMPARABLE, DepthEvalConfig
    from advo.pipeline.stages.depth_eval import evaluate as eval_main

    if args.threads:
        torch.set_num_threads(args.threads)
    width, height = (int(v) for v in args.size.lower().split("x"))
    out = Path(args.out)
    world = Path(args.world) if args.world else out / "world"
    render_s = 0.0 if args.world else render_world(world, args.frames, args.size, args.start)

    train_seqs = tuple(f"{n:02d}" for n in range(8))
    data = StereoPairDataset.from_config(StereoDataConfig(root=str(world), sequences=train_seqs, max_frames=args.frames), (width, height))
    conf = DepthTrainConfig(model=DepthNetConfig(encoder=args.encoder), width=width, height=height, epochs=args.epochs,
                            batch_size=args.batch_size, lr=args.lr, num_workers=1, device="cpu")
    run_dir = out / "run"
    if not args.ckpt and (run_dir / "checkpoints" / "last.pt").exists():
        for f in (run_dir / "checkpoints" / "last.pt", run_dir / "model.pt"):
            f.unlink(missing_ok=True)
    start = time.perf_counter()

    def budget(epoch: int, record: dict) -> None:
        if time.perf_counter() - start > args.train_seconds:
            raise BudgetReached

    if args.ckpt:
        ckpt = Path(args.ckpt)
    else:
        try:
            ckpt = train(conf, data, run_dir, meta=rig_meta(data.sequences), on_epoch_end=budget)
        except BudgetReached:
            ckpt = run_dir / "checkpoints" / "last.pt"
    state = torch.load(ckpt, weights_only=True)
    history = state["history"]
    train_s = sum(r["seconds"] for r in history)
    conf_dict = state["config"]
    steady = history[1:] or history
    train_ips = sum(r["images_per_s"] for r in steady) / len(steady)

    report = eval_main(DepthEvalConfig(ckpt=str(ckpt), data=str(world), sequences=("08", "09", "10"), max_frames=args.frames,
                                       device="cpu", out=str(out / "eval")))
    predictor = DisparityPredictor.from_checkpoint(ckpt, device="cpu", post_process=False)
    gflops = model_gflops(predictor.model, width, height)
    peak = matmul_peak_gflops()
    fps = {f"batch{b}": inference_fps(predictor, width, height, b) for b in (1, 8)}
    predictor.post_process = True
    fps["batch8_postprocess"] = inference_fps(predictor, width, height, 8)
    result = {
        "machine": {"cpu_count": os.cpu_count(), "torch_threads": torch.get_num_threads(), "platform": platform.platform(),
                    "torch": torch.__version__, "note": "shared 2-core machine; other jobs ran at the same time"},
        "world": {"root": str(world), "frames_per_sequence": args.frames, "start": args.start, "size": [width, height],
                  "render_seconds": render_s},
        "training": {"config": conf_dict, "pairs": len(data), "checkpoint": str(ckpt), "epochs_done": len(history), "seconds": train_s,
                     "images_per_s": train_ips, "final_loss": history[-1]["total"]},
        "eval_08_10": report["caps"], "eval_frames": report["frames"], "note": NOT_COMPARABLE,
        "inference": {"frames_per_s": fps, "gflops_per_frame": gflops, "matmul_peak_gflops": peak,
                      "fraction_of_peak_batch8": {k: v * gflops / peak for k, v in fps["batch8"].items()}},
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_depth.json").write_text(json.dumps(result, indent=2) + "\n")
    m = report["caps"]["80"]
    print(f"trained {len(history)} epoch(s) on {len(data)} pairs in {train_s:.0f} s: {train_ips:.1f} images/s")
    print("08-10, cap 80 m: " + ", ".join(f"{k} {v:.3f}" for k, v in m.items()))
    print(f"inference {width}x{height} (median / best call): " + ", ".join(f"{k} {v['median']:.1f} / {v['best']:.1f} fps" for k, v in fps.items()))
    frac = result["inference"]["fraction_of_peak_batch8"]
    print(f"{gflops:.3f} GFLOP/frame; matmul peak {peak:.1f} GFLOP/s; batch-8 inference reaches {100 * frac['median']:.1f} % "
          f"(median) / {100 * frac['best']:.1f} % (best call) of it")
    print("note: " + NOT_COMPARABLE)
    return 0


if __name__ == "__main__":
    sys.exit(main())
