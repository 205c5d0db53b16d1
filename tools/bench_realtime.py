#!/usr/bin/env python3
"""`advo run` with its defaults (blends on, cloud on), end to end on one drive: per-stage seconds, frames/s, process
CPU seconds, peak resident memory and the CPU's arithmetic flags, in one JSON line per run.

    .venv/bin/advo synth --out bench-out/rt --seq 40 --trajectory ../shared/kitti/poses/00.txt --start 1022 --frames 300
    .venv/bin/python tools/bench_realtime.py --input bench-out/rt --seq 40 --frames 300 --runs 3
    .venv/bin/python tools/bench_realtime.py --input bench-out/rt --seq 40 --frames 300 --runs 3 --schedule plain

Each run starts in a fresh process with a fresh output folder (the depth stage runs, nothing is cached), so the peak
memory is the run's own. ``--frames`` caps the drive (``advo run --max-frames``); a drive rendered with
``advo synth --size 640x192`` gives the issue's case. Wall seconds on a shared machine are noise; CPU seconds and
the peak are far steadier. Needs no GPU.

``--tracker KEY=VALUE`` (keys of `TrackerConfig`, e.g. ``lk_window=15``) changes the fallback's tracker for an A/B
of its settings' cost; interleave the arms (``--runs 1`` each, in turn), as the machine's speed drifts.

``--isa avx2`` runs the child as an AVX2-only CPU would, on a CPU with more (`emulation`): a proxy for that
machine kind (its cores and memory are not this one's), never a number to report as that machine's.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

FLAGS = ("avx2", "avx512f", "avx512_vnni", "avx512_bf16", "amx_bf16", "amx_int8", "avx_vnni")


def cpu_flags(cpuinfo: str) -> dict:
    """/proc/cpuinfo text -> {"model": its first model name, "flags": those of FLAGS it lists, "cores": processors}."""
    model, flags, cores = "", set(), 0
    for line in cpuinfo.splitlines():
        key, _, value = line.partition(":")
        key = key.strip()
        if key == "processor":
            cores += 1
        elif key == "model name" and not model:
            model = value.strip()
        elif key == "flags" and not flags:
            flags = set(value.split())
    return {"model": model, "flags": [f for f in FLAGS if f in flags], "cores": cores}


# What `--isa avx2` caps, each library by its own switch: oneDNN (torch's convolutions, OpenVINO's kernels), ATen's
# vector kernels, OpenCV's and NumPy's dispatch; advo's precision policy reads the CPU flags without these.
AVX512_OPENCV = "AVX512_COMMON,AVX512_SKX,AVX512_KNL,AVX512_KNM,AVX512_CNL,AVX512_CLX,AVX512_ICL"
AVX512_NUMPY = "AVX512F AVX512CD AVX512_KNL AVX512_KNM AVX512_SKX AVX512_CLX AVX512_CNL AVX512_ICL AVX512_SPR"


def emulation(isa: str) -> dict:
    """Environment of a child that runs as a CPU of ``isa`` ("native": as this one; "avx2": AVX2 and FMA only)."""
    if isa == "native":
        return {}
    return {"ONEDNN_MAX_CPU_ISA": "AVX2", "ATEN_CPU_CAPABILITY": "avx2", "OPENCV_CPU_DISABLE": AVX512_OPENCV,
            "NPY_DISABLE_CPU_FEATURES": AVX512_NUMPY}


def capped_flags(flags: set[str]) -> set[str]:
    """CPU flags as an AVX2-only CPU reports them: no AVX512, AMX or AVX-VNNI."""
    return {f for f in flags if not f.startswith(("avx512", "amx", "avx_vnni"))}


def frames_per_second(frames: int, seconds: float) -> float:
    return round(frames / seconds, 2) if seconds > 0 else float("nan")


def _vm(key: str) -> float:
    """This process's /proc/self/status entry ``key`` (VmRSS, VmHWM) in MB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return round(int(line.split()[1]) / 1024, 1)
    return float("nan")


def _metered(owner, name: str, stage: str, meter: dict):
    """Replace ``owner.name`` by a wrapper that adds the process CPU seconds of each call to ``meter[stage]`` and
    records the peak resident memory after it (``meter[stage + "_peak_mb"]``)."""
    import time

    inner = getattr(owner, name)

    def wrapped(*a, **k):
        c0 = time.process_time()
        try:
            return inner(*a, **k)
        finally:
            meter[stage + "_cpu_s"] = round(meter.get(stage + "_cpu_s", 0.0) + time.process_time() - c0, 2)
            meter[stage + "_peak_mb"] = _vm("VmHWM")

    setattr(owner, name, wrapped)


def _child(args) -> int:
    """One run in this process: prints the JSON line."""
    import resource
    import time

    import cv2
    import torch

    from advo.pipeline.stages import run, run_outputs
    from advo.pipeline.stages.run import RunConfig, main

    meter: dict = {}  # depth's CPU includes the tracker's thread beside it
    _metered(run, "cache_main", "depth_and_tracking", meter)
    _metered(run.PosePredictor, "run_sequence", "vo", meter)
    _metered(run, "classical_fallback", "fallback", meter)
    _metered(run_outputs, "build_cloud", "cloud_build", meter)  # inside write_cloud: the build alone
    _metered(run_outputs, "write_cloud", "cloud", meter)

    if args.schedule == "plain":  # the net on every core and the tracker on OpenCV's default threads beside it
        from advo.pipeline.classical import background

        background.TRACKER_OPENCV_THREADS = 0
        background.SharedCores.threads = lambda self: self._cores
    if args.isa == "avx2":  # the precision policy as on that CPU (auto: int8 depth net, fp32 AD-VO)
        from advo.depth.engine import precision

        real = precision.cpu_flags
        precision.cpu_flags = lambda *a: capped_flags(real(*a))
    if args.tracker:
        use_tracker(tracker_settings(args.tracker))
    if args.cv2_threads is not None:
        cv2.setNumThreads(args.cv2_threads)
    if args.torch_threads is not None:
        torch.set_num_threads(args.torch_threads)
    out = Path(args.out)
    t0, c0 = time.perf_counter(), time.process_time()
    main(RunConfig(input=args.input, seq=args.seq, out=str(out), max_frames=args.frames, precision=args.precision))
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    summary = json.loads((out / "summary.json").read_text())
    usage = resource.getrusage(resource.RUSAGE_SELF)
    row = {"frames": summary["frames"], "wall_s": round(wall, 2), "cpu_s": round(cpu, 2),
           "frames_per_s": frames_per_second(summary["frames"], wall), "peak_rss_mb": round(usage.ru_maxrss / 1024, 1),
           "timings": summary["timings"], "stage_cpu_and_peak": meter, "torch_threads": torch.get_num_threads(), "cv2_threads": cv2.getNumThreads(),
           "precision": summary["precision"], "vo_precision": summary.get("vo_precision"), "isa": args.isa,
           "trajectory": str(out / "trajectory.txt")}
    print("BENCH " + json.dumps(row), flush=True)
    return 0


def tracker_settings(items: list[str]) -> dict:
    """``--tracker KEY=VALUE`` items -> {key: value} of `TrackerConfig` fields (YAML values); SystemExit otherwise."""
    import dataclasses

    from advo.depth.engine.config import parse_set_overrides
    from advo.depth.errors import InputError
    from advo.pipeline.classical.config import TrackerConfig

    keys = {f.name for f in dataclasses.fields(TrackerConfig)}
    try:
        out = parse_set_overrides(items, flag="--tracker")
    except InputError as exc:
        raise SystemExit(f"bench_realtime: {exc}") from None
    for key in out.keys() - keys:
        raise SystemExit(f"bench_realtime: --tracker {key!r}: expected KEY=VALUE with KEY one of {', '.join(sorted(keys))}")
    return out


def use_tracker(changed: dict) -> None:
    """The fallback's tracker (`RotationFallbackConfig.tracker`: advo baseline's defaults) with ``changed`` settings, in
    this process."""
    from dataclasses import replace

    from advo.pipeline.classical.config import ClassicalVOConfig
    from advo.pipeline.classical.fallback_config import RotationFallbackConfig

    base = ClassicalVOConfig()
    RotationFallbackConfig.tracker = property(lambda self: replace(base, tracker=replace(base.tracker, **changed)))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--input", required=True, help="KITTI-layout root or sequence folder (advo run's input)")
    p.add_argument("--seq", default=None)
    p.add_argument("--frames", type=int, default=300)
    p.add_argument("--runs", type=int, default=1)
    p.add_argument("--cv2-threads", type=int, default=None, help="cv2.setNumThreads before the run (default: OpenCV's)")
    p.add_argument("--torch-threads", type=int, default=None, help="torch.set_num_threads (default: torch's)")
    p.add_argument("--schedule", choices=("shared", "plain"), default="shared",
                   help="shared: advo run's (the net one thread fewer while the tracker runs, the tracker on one "
                        "OpenCV thread); plain: the net on every core, OpenCV's default threads beside it")
    p.add_argument("--precision", default="auto", help="advo run --precision (default: auto)")
    p.add_argument("--isa", choices=("native", "avx2"), default="native",
                   help="avx2: run as an AVX2-only CPU would (oneDNN, ATen, OpenCV, NumPy and advo's flags capped): "
                        "a proxy for that machine kind on this one")
    p.add_argument("--tracker", action="append", default=[], metavar="KEY=VALUE",
                   help="a TrackerConfig setting of the fallback's tracker changed (an A/B of its cost), repeatable")
    p.add_argument("--keep", default=None, metavar="DIR", help="write the (last) run's outputs here and keep them")
    p.add_argument("--out", default=None, help=argparse.SUPPRESS)  # the child's output folder
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    tracker_settings(args.tracker)  # a bad key fails here, not in the child
    if args.child:
        return _child(args)
    print(json.dumps({"cpu": cpu_flags(Path("/proc/cpuinfo").read_text()) if Path("/proc/cpuinfo").exists() else {}}))
    for k in range(args.runs):
        with tempfile.TemporaryDirectory(prefix="bench-realtime-") as tmp:
            out = args.keep or tmp
            cmd = [sys.executable, __file__, "--child", "--input", args.input, "--frames", str(args.frames), "--out", out]
            cmd += ["--seq", args.seq] if args.seq else []
            cmd += ["--schedule", args.schedule, "--precision", args.precision, "--isa", args.isa]
            cmd += ["--cv2-threads", str(args.cv2_threads)] if args.cv2_threads is not None else []
            cmd += ["--torch-threads", str(args.torch_threads)] if args.torch_threads is not None else []
            cmd += [f"--tracker={item}" for item in args.tracker]
            done = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, **emulation(args.isa)})
            rows = [line[6:] for line in done.stdout.splitlines() if line.startswith("BENCH ")]
            if done.returncode or not rows:
                print(done.stderr[-2000:], file=sys.stderr)
                return done.returncode or 1
            print(rows[-1], flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
