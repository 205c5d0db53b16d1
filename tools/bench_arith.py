#!/usr/bin/env python
"""The nets of `advo run` against the measured peak of their kind of arithmetic, on this CPU.

    .venv/bin/python tools/bench_arith.py [--threads 1 2] [--seconds 3]

For each thread count: the machine's matmul peak (2048^2, best of 8) in int8 (`torch._int_mm`, int32 sums: VNNI's
or AMX's dot products where the CPU has them), fp32 and bf16; the shipped depth net as `advo run` runs it (int8
through OpenVINO where `auto` picks it, on its checkpoint's ranges, at its input size, batch 32) and AD-VO in the
float precision `auto` gives it (`PosePredictor.run_sequence`, batch 16, random disparity): milliseconds per pass,
GFLOP per pass (FlopCounterMode, a multiply-add 2) and the share of the same arithmetic's peak. One pass: one image
of the depth net (`advo run` makes two a frame, Godard's post-processing), one frame of AD-VO. The tracker and the
cloud are not arithmetic-bound (OpenCV's Lucas-Kanade and RANSAC, numpy's searches): their seconds are
`bench_realtime.py`'s. Prints one JSON object and a markdown table. Needs no GPU.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from bench_precision import forward_gflops, timed_calls  # noqa: E402


def peak(dtype: str, n: int, repeats: int = 8) -> float:
    """Best-of GOP/s of an n x n x n product in ``dtype`` ("int8", "fp32", "bf16"; 2 n^3 operations)."""
    import torch

    if dtype == "int8":
        a, b = (torch.randint(-100, 100, (n, n), dtype=torch.int8) for _ in range(2))
        product = lambda: torch._int_mm(a, b)  # noqa: E731
    else:
        a, b = (torch.rand(n, n).to(torch.float32 if dtype == "fp32" else torch.bfloat16) for _ in range(2))
        product = lambda: a @ b  # noqa: E731
    product()
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        product()
        best = min(best, time.perf_counter() - t)
    return 2 * n**3 / best / 1e9


def share(ms_per_pass: float, gflop_per_pass: float, peak_gops: float) -> float:
    """The share of ``peak_gops`` a pass of ``gflop_per_pass`` in ``ms_per_pass`` reaches."""
    return gflop_per_pass / (ms_per_pass / 1e3) / peak_gops


def depth_row(seconds: float) -> dict:
    """The shipped depth net as `advo run` runs it on this CPU: {precision, ms_per_pass, gflop_per_pass}."""
    import torch

    from advo.depth.inference import DisparityPredictor
    from advo.depth.quantize import LeftDisparity
    from advo.pipeline.cache.calibration import quantize_on_checkpoint_ranges
    from advo.pipeline.weights import shipped

    net = DisparityPredictor.from_checkpoint(shipped("depth.pt"), device="cpu", post_process=False, precision="auto")
    width, height = net.input_size
    x = torch.rand(32, 3, height, width)
    quantize_on_checkpoint_ranges(net)
    gflop = forward_gflops(lambda: LeftDisparity(net.model)(x[:1]))
    return {"precision": net.precision.name, "size": [width, height], "gflop_per_pass": gflop,
            "ms_per_pass": 1e3 * timed_calls(lambda: net.predict(x), seconds) / len(x)}


def vo_row(seconds: float) -> dict:
    """The shipped AD-VO in `auto`'s float precision: {precision, ms_per_pass, gflop_per_pass} (a pass: a frame)."""
    import numpy as np
    import torch

    from advo.pipeline.weights import shipped
    from advo.vo.inference import PosePredictor
    from advo.vo.sources import ArraySequence

    counted = PosePredictor.from_checkpoint(shipped("vo.pt"), device="cpu", precision="fp32")  # FLOPs in float32
    width, height = counted.net.config.input_size
    gflop = forward_gflops(lambda: counted.net.encode(torch.rand(1, 1, height, width)))
    vo = PosePredictor.from_checkpoint(shipped("vo.pt"), device="cpu", precision="auto")
    frames = 64
    seq = ArraySequence(np.random.default_rng(0).uniform(0, 0.2, (frames, height, width)).astype(np.float32))
    ms = 1e3 * timed_calls(lambda: vo.run_sequence(seq, batch_size=16), seconds) / frames
    return {"precision": vo.precision.name, "size": [width, height], "gflop_per_pass": gflop, "ms_per_pass": ms}


def markdown(result: dict) -> str:
    lines = ["| threads | net (precision) | ms a pass | GFLOP a pass | GOP/s | its peak GOP/s | share |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for row in result["rows"]:
        rate = row["gflop_per_pass"] / (row["ms_per_pass"] / 1e3)
        lines.append(f"| {row['threads']} | {row['net']} ({row['precision']}) | {row['ms_per_pass']:.2f} | "
                     f"{row['gflop_per_pass']:.3f} | {rate:.0f} | {row['peak_gops']:.0f} | {100 * row['share']:.0f} % |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="torch / OpenVINO threads (default 1 2)")
    p.add_argument("--seconds", type=float, default=3.0, help="seconds of timed calls per net and count (default 3)")
    p.add_argument("--n", type=int, default=2048, help="side of the peak's matmul (default 2048)")
    args = p.parse_args(argv)
    if min(args.threads) < 1 or args.seconds <= 0 or args.n < 16:
        raise SystemExit("bench_arith: --threads >= 1, --seconds > 0 and --n >= 16")
    import torch

    from bench_realtime import cpu_flags

    result = {"cpu": cpu_flags(Path("/proc/cpuinfo").read_text()) if Path("/proc/cpuinfo").exists() else {},
              "torch": torch.__version__, "peaks_gops": {}, "rows": []}
    for threads in args.threads:
        torch.set_num_threads(threads)
        peaks = {kind: peak(kind, args.n) for kind in ("int8", "fp32", "bf16")}
        result["peaks_gops"][str(threads)] = peaks
        for name, row in (("depth", depth_row(args.seconds)), ("AD-VO", vo_row(args.seconds))):
            top = peaks[row["precision"]]
            result["rows"].append({"threads": threads, "net": name, **row, "peak_gops": top,
                                   "share": share(row["ms_per_pass"], row["gflop_per_pass"], top)})
    print(json.dumps(result))
    print(markdown(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
