"""Frames/s of the depth net, the AD-VO net and end to end, FLOPs per frame, and the fraction of the
machine's measured fp32 matmul peak they reach."""
from __future__ import annotations

import json
import time
from pathlib import Path

from .profiles import Profile


def matmul_peak_gflops(device, n: int = 2048, repeats: int = 10) -> float:
    """Best-of fp32 matmul throughput (GFLOP/s; 2 n^3 FLOPs per product) on ``device``."""
    import torch

    a, b = torch.randn(n, n, device=device), torch.randn(n, n, device=device)
    best = float("inf")
    for _ in range(repeats + 1):
        _sync(device)
        t = time.perf_counter()
        torch.mm(a, b)
        _sync(device)
        best = min(best, time.perf_counter() - t)
    return 2 * n**3 / best / 1e9


def _sync(device) -> None:
    """Wait for ``device``'s queued work (CUDA runs asynchronously; a timer must not stop before it)."""
    import torch

    if getattr(device, "type", str(device)).startswith("cuda"):
        torch.cuda.synchronize()


def timed_fps(fn, frames: int, seconds: float, device) -> dict[str, float]:
    """Frames/s of ``fn`` (``frames`` per call) over ``seconds``: median and best call, after a warm-up."""
    import statistics

    fn()
    times, start = [], time.perf_counter()
    while time.perf_counter() - start < seconds or len(times) < 3:
        _sync(device)
        t = time.perf_counter()
        fn()
        _sync(device)
        times.append(time.perf_counter() - t)
    return {"median": frames / statistics.median(times), "best": frames / min(times), "calls": len(times)}


def gflops_of(fn) -> float:
    """GFLOPs of one call of ``fn`` (torch.utils.flop_counter; a multiply-add counts 2)."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    counter = FlopCounterMode(display=False)
    with torch.inference_mode(), counter:
        fn()
    return counter.get_total_flops() / 1e9


class _FirstFrames:
    """The first ``n`` frames of a `advo.vo.sources.FrameSequence` (the end-to-end speed run)."""

    def __init__(self, seq, n: int):
        self.seq, self.n = seq, min(n, len(seq))

    @property
    def shape(self):
        return self.seq.shape

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int):
        if not 0 <= i < self.n:
            raise IndexError(i)
        return self.seq[i]


def measure_speed(work: Path, data: Path, depth_ckpt: Path, cache_dir: Path, advo_ckpt: Path, seq: str,
                  prof: Profile, device_name: str) -> dict:
    """Depth net, AD-VO net and end-to-end frames/s at the profile's size, FLOPs per frame and the fraction
    of the measured matmul peak; written to WORK/speed.json (kept on --resume)."""
    import numpy as np
    import torch

    from advo.depth.engine.atomic import atomic_write_text
    from advo.depth.engine.device import resolve_device
    from advo.depth.inference import DisparityPredictor
    from advo.pipeline.cache import DisparityCache
    from advo.pipeline.sources.live import LiveDisparity
    from advo.vo.inference import PosePredictor
    from advo.vo.sources import ArraySequence

    path = work / "speed.json"
    if path.is_file():
        return json.loads(path.read_text())
    device = resolve_device(device_name)
    peak = matmul_peak_gflops(device)
    depth = DisparityPredictor.from_checkpoint(depth_ckpt, device=device, post_process=True)
    vo = PosePredictor.from_checkpoint(advo_ckpt, device)
    w, h = depth.input_size
    rows = []

    def add(what, fps, gflop):
        rows.append({"what": what, "fps_median": round(fps["median"], 2), "fps_best": round(fps["best"], 2),
                     "gflop_per_frame": round(gflop, 3), "gflops_median": round(gflop * fps["median"], 2),
                     "peak_fraction": round(gflop * fps["median"] / peak, 4)})

    for batch in (1, 8):
        images = torch.rand(batch, 3, h, w)
        fps = timed_fps(lambda: depth.predict(images), batch, prof.speed_seconds, device)
        add(f"depth net ({prof.depth_encoder}) {w}x{h}, Godard post-processing, batch {batch}", fps,
            gflops_of(lambda: depth.predict(images)) / batch)
    cached = DisparityCache(cache_dir).sequence(seq)
    n = min(len(cached), prof.e2e_frames)
    frames = ArraySequence(np.stack([cached[i] for i in range(n)]))
    vo_gflop = gflops_of(lambda: vo.run_sequence(frames, batch_size=32)) / n
    for batch in (1, 32):
        fps = timed_fps(lambda: vo.run_sequence(frames, batch_size=batch), n, prof.speed_seconds, device)
        add(f"AD-VO net {vo.input_size[0]}x{vo.input_size[1]} on preloaded disparity, batch {batch}"
            f"{' (online: one new frame at a time)' if batch == 1 else ''}", fps, vo_gflop)
    live = LiveDisparity(depth, data, device=device, batch_size=1)
    e2e_n = min(prof.e2e_frames, len(cached))

    def end_to_end():
        return vo.run_sequence(_FirstFrames(live.sequence(seq), e2e_n), batch_size=1)

    depth_gflop = rows[0]["gflop_per_frame"]
    fps = timed_fps(end_to_end, e2e_n, 0.0, device)  # one warm-up, three timed passes over e2e_n frames
    add(f"end to end: PNG decode -> depth net -> AD-VO, frame by frame (batch 1, {e2e_n} frames of {seq})", fps,
        depth_gflop + vo_gflop)
    result = {"device": str(device), "matmul_peak_gflops": round(peak, 1), "matmul": "2048x2048 fp32 torch.mm, best of 10",
              "torch_threads": torch.get_num_threads(), "rows": rows}
    atomic_write_text(path, json.dumps(result, indent=2) + "\n")
    return result
