#!/usr/bin/env python
"""Benchmark of `advo synth`: stereo frames per second and memory, on this machine.

Renders ``--frames`` frames along a real KITTI trajectory (default: 100 frames of 08 from frame 1000,
a street with buildings on both sides) at ``--size`` (default 640x192) with the automatic worker
count, and reports
- end-to-end stereo frames/s (start-up included: imports, textures, the first scenes),
- steady-state frames/s (from the first to the last PNG written),
- CPU seconds per stereo frame (all processes), the marginal CPU seconds per frame (from a 20-frame
  run before it: start-up excluded) and the rate that gives on two idle cores, and the machine's
  load average before/after (the machine may be shared: measured frames/s then understate the code),
- peak resident memory of the whole process tree, sampled while it runs, at 10/50/90/100 % of the
  frames (flat = bounded: frames are streamed, scenes are local).

``--long`` adds a KITTI-length run (default: all 4541 frames of 00 at 160x48) to show that long
sequences work with bounded memory.

    .venv/bin/python tools/bench_synth.py                      # 100 frames of 08 at 640x192
    .venv/bin/python tools/bench_synth.py --long               # + 4541 frames of 00 at 160x48
    .venv/bin/python tools/bench_synth.py --frames 300 --workers 1 --json bench-out/synth.json
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
SHARED = HERE.parent.parent / "shared"
sys.path.insert(0, str(HERE.parent))


class TreeRSS(threading.Thread):
    """Samples the resident memory of this process and all its children every ``period`` seconds."""

    def __init__(self, period: float = 0.25):
        super().__init__(daemon=True)
        import psutil

        self._proc = psutil.Process()
        self.period = period
        self.samples: list[tuple[float, float]] = []  # (time, MiB)
        self._halt = threading.Event()

    def rss_mib(self) -> float:
        total = 0
        for p in [self._proc] + self._proc.children(recursive=True):
            try:
                total += p.memory_info().rss
            except Exception:  # a child that just exited
                pass
        return total / 2 ** 20

    def run(self) -> None:
        while not self._halt.is_set():
            self.samples.append((time.perf_counter(), self.rss_mib()))
            self._halt.wait(self.period)

    def stop(self) -> None:
        self._halt.set()
        self.join()


def _cpu_seconds() -> float:
    a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime


def run_once(trajectory: Path, seq: str, start: int, frames: int, size: tuple[int, int], workers: int,
             out: Path) -> dict:
    import logging

    from advo.pipeline.synth import SynthConfig, main

    logging.basicConfig(level=logging.WARNING)
    conf = SynthConfig(out=str(out), seq=seq, trajectory=str(trajectory), start=start, frames=frames,
                       size=size, workers=workers)
    load0 = os.getloadavg()
    mon = TreeRSS()
    mon.start()
    cpu0, t0 = _cpu_seconds(), time.perf_counter()
    seq_dir = main(conf)
    wall = time.perf_counter() - t0
    cpu = _cpu_seconds() - cpu0
    mon.stop()
    load1 = os.getloadavg()
    stamps = sorted(p.stat().st_mtime for p in (seq_dir / "image_2").glob("*.png"))
    steady = (len(stamps) - 1) / max(stamps[-1] - stamps[0], 1e-9) if len(stamps) > 1 else float("nan")
    samples = mon.samples
    t_first = samples[0][0]
    marks = {}
    for pct in (10, 50, 90, 100):  # the peak RSS seen up to that share of the run
        t_cut = t_first + (samples[-1][0] - t_first) * pct / 100
        marks[f"{pct}%"] = round(max(m for t, m in samples if t <= t_cut), 1)
    return {
        "trajectory": str(trajectory), "start": start, "frames": frames, "size": f"{size[0]}x{size[1]}",
        "workers": workers or "auto", "cpu_total_s": round(cpu, 2), "wall_s": round(wall, 2), "fps_end_to_end": round(frames / wall, 2),
        "fps_steady": round(steady, 2), "cpu_s_per_frame": round(cpu / frames, 3),
        "peak_rss_mib": marks, "loadavg_before": [round(x, 2) for x in load0],
        "loadavg_after": [round(x, 2) for x in load1], "cores": os.cpu_count(),
        "bytes_per_frame": int(sum(p.stat().st_size for p in seq_dir.rglob("*.png")) / frames),
    }


def run_isolated(trajectory: Path, seq: str, start: int, frames: int, size: str, workers: int, out: Path) -> dict:
    """`run_once` in a fresh interpreter, so memory and CPU time are this run's alone."""
    import subprocess

    cmd = [sys.executable, __file__, "--_one", json.dumps([str(trajectory), seq, start, frames, size, workers, str(out)])]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode:
        raise RuntimeError(f"benchmark run failed:\n{res.stderr[-2000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) == 2 and argv[0] == "--_one":
        from advo.pipeline.data.sizes import parse_size

        traj, seq, start, frames, size, workers, out = json.loads(argv[1])
        print(json.dumps(run_once(Path(traj), seq, start, frames, parse_size(size), workers, Path(out))))
        return 0
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trajectory", default=str(SHARED / "kitti/poses/08.txt"))
    ap.add_argument("--start", type=int, default=1000)
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--size", default="640x192")
    ap.add_argument("--workers", type=int, default=0, help="0 = automatic (as advo synth)")
    ap.add_argument("--long", action="store_true", help="also a KITTI-length run (memory stays bounded)")
    ap.add_argument("--long-trajectory", default=str(SHARED / "kitti/poses/00.txt"))
    ap.add_argument("--long-size", default="160x48")
    ap.add_argument("--out", help="keep the rendered data here (default: a temporary folder, removed)")
    ap.add_argument("--json", help="also write the results as JSON")
    args = ap.parse_args(argv)
    from advo.pipeline.data.sizes import parse_size

    tmp = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="bench_synth_"))
    results = []
    try:
        # A 20-frame run first: the difference in CPU time is the marginal cost of a frame (start-up
        # excluded), from which an idle-machine rate follows (cores / marginal CPU seconds).
        workers = args.workers or (1 if args.frames < 40 else min(2, os.cpu_count() or 1))  # as advo synth
        parse_size(args.size)
        warm = run_isolated(Path(args.trajectory), "08", args.start, 20, args.size, workers, tmp / "warm")
        main_run = run_isolated(Path(args.trajectory), "08", args.start, args.frames, args.size, workers, tmp / "short")
        cpu_w, cpu_m = warm["cpu_total_s"], main_run["cpu_total_s"]
        marginal = (cpu_m - cpu_w) / max(args.frames - 20, 1)
        main_run["cpu_s_per_frame_marginal"] = round(marginal, 4)
        main_run["fps_idle_estimate"] = round(min(main_run["cores"], 2) / max(marginal, 1e-9), 1)
        results.append(main_run)
        if args.long:
            from advo.vo.pose_io import read_kitti_poses

            n = len(read_kitti_poses(args.long_trajectory))
            parse_size(args.long_size)
            results.append(run_isolated(Path(args.long_trajectory), "00", 0, n, args.long_size, args.workers, tmp / "long"))
    finally:
        if not args.out:
            shutil.rmtree(tmp, ignore_errors=True)
    for r in results:
        print(f"{r['frames']} stereo frames {r['size']} along {Path(r['trajectory']).name} from {r['start']} "
              f"(workers {r['workers']}, {r['cores']} cores):")
        print(f"  {r['fps_end_to_end']:.2f} frames/s end to end ({r['wall_s']:.1f} s), "
              f"{r['fps_steady']:.2f} frames/s steady, {r['cpu_s_per_frame']:.3f} CPU s/frame")
        if "fps_idle_estimate" in r:
            print(f"  marginal {r['cpu_s_per_frame_marginal']:.3f} CPU s/frame (start-up excluded): "
                  f"{r['fps_idle_estimate']:.1f} frames/s on {min(r['cores'], 2)} idle cores")
        print(f"  peak RSS (all processes) at 10/50/90/100%: {r['peak_rss_mib']} MiB; "
              f"{r['bytes_per_frame'] / 1e3:.0f} kB of PNG per frame")
        print(f"  load average before {r['loadavg_before']} after {r['loadavg_after']}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
