#!/usr/bin/env python3
"""What the rotation and length blends cost `advo run`: the same drive run end to end (fresh output folder each time,
so the depth stage runs too) with ``fallback.blend`` and ``fallback.length_blend`` 0 (the tracker only over near
spans), with the blends' tracker run after the VO stage in the main thread, and with it in its worker thread beside
the depth net (the default).
Interleaved A B C A B C ... in one process, so a drifting machine's speed hits all three alike.

    .venv/bin/python tools/bench_blend_speed.py --input bench-out/shipped/world-val --seq 41 --rounds 2

Prints each variant's wall seconds per round, its median frames/s, and the ratios to the first. Needs no GPU.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def _no_background(run_module):
    """The blend's tracker in the main thread, after the VO stage (what `advo run` did before the worker thread)."""
    original = run_module._background_tracking

    @contextmanager
    def none(conf, seq, cam):
        yield None

    run_module._background_tracking = none
    try:
        yield
    finally:
        run_module._background_tracking = original


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("--input", required=True, help="KITTI-format root (e.g. a rendered world)")
    p.add_argument("--seq", required=True)
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--out", type=Path, help="write the results as JSON here")
    args = p.parse_args(argv)
    if args.rounds < 1:
        p.error("--rounds must be at least 1")

    import logging

    from advo.pipeline.cli import disable_numpy_hugepage_advice
    from advo.pipeline.classical.fallback import RotationFallbackConfig
    from advo.pipeline.stages import run as run_module
    from advo.pipeline.stages.run import RunConfig

    disable_numpy_hugepage_advice()
    logging.basicConfig(level=logging.WARNING)
    blends = RotationFallbackConfig()  # the defaults: both blends on
    variants = {"no blends (near spans only)": (RotationFallbackConfig(blend=0.0, length_blend=0.0), False),
                "blends, tracker after VO": (blends, False), "blends, tracker beside depth (default)": (blends, True)}
    walls: dict[str, list[float]] = {k: [] for k in variants}
    frames = None
    for r in range(args.rounds):
        for name, (fallback, background) in variants.items():
            with tempfile.TemporaryDirectory() as tmp:
                conf = RunConfig(input=args.input, seq=args.seq, out=tmp, fallback=fallback)
                t0 = time.perf_counter()
                if background:
                    run_module.main(conf)
                else:
                    with _no_background(run_module):
                        run_module.main(conf)
                walls[name].append(time.perf_counter() - t0)
                summary = json.loads((Path(tmp) / "summary.json").read_text())
                frames = summary["frames"]
                print(f"round {r + 1}: {name}: {walls[name][-1]:.1f} s wall, timings {summary['timings']}", flush=True)
    base = statistics.median(walls[next(iter(variants))])
    results = {}
    for name, w in walls.items():
        med = statistics.median(w)
        results[name] = {"wall_s": [round(x, 2) for x in w], "median_s": round(med, 2), "frames_per_s": round(frames / med, 1),
                         "ratio_to_no_blends": round(med / base, 3)}
        print(f"{name}: median {med:.1f} s, {frames / med:.1f} frames/s, {med / base:.2f}x the first")
    if args.out:
        args.out.write_text(json.dumps({"input": args.input, "seq": args.seq, "frames": frames, "results": results}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
