"""Benchmark of stage two (`advo cache`): is caching bound by depth inference, and how fast are reads?

Builds an odometry-layout sequence from the real KITTI frames in ../shared (1241x376, cycled to
``--frames`` frames), then measures, each on its own:

1. image decoding + resize to the network size through the cache's DataLoader (frames/s),
2. pure network inference on preloaded batches (frames/s; ``predict``, with post-processing if asked),
3. the full `advo.pipeline.cache.main` (frames/s, from start to the manifest) — close to (2) when caching
   is inference-bound,
4. random-access reads `DisparityCache(...).sequence(...)[i]` in a shuffled order over a cache of
   ``--read-frames`` frames at the stored size (frames/s, from the page cache), and the bytes per frame.

    .venv/bin/python tools/bench_cache.py                       # untrained lite net, 512x256, CPU
    .venv/bin/python tools/bench_cache.py --encoder resnet50 --device cuda --frames 512 --batch-size 16
    .venv/bin/python tools/bench_cache.py --ckpt runs/depth/best.pt
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
SHARED = ROOT.parent / "shared" / "kitti" / "real" / "sequences" / "00"

from advo.depth.engine.checkpoint import save_checkpoint  # noqa: E402
from advo.depth.engine.config import to_dict  # noqa: E402
from advo.depth.engine.device import resolve_device, set_cpu_threads  # noqa: E402
from advo.depth.inference import DisparityPredictor  # noqa: E402
from advo.depth.networks.model import DepthNetConfig, build_model  # noqa: E402
from advo.pipeline.cache import CacheConfig, DisparityCache  # noqa: E402
from advo.pipeline.cache import main as cache_main  # noqa: E402
from advo.pipeline.cache.frames import FrameDataset, collate_frames  # noqa: E402
from advo.pipeline.data.kitti import open_sequence  # noqa: E402


def make_sequence(root: Path, frames: int) -> Path:
    """ROOT/sequences/00/image_2: the six real grey frames as RGB, cycled (real PNG decode cost)."""
    import cv2

    seq = root / "sequences" / "00"
    (seq / "image_2").mkdir(parents=True)
    shutil.copy(SHARED / "calib.txt", seq / "calib.txt")
    sources = sorted((SHARED / "image_0").glob("*.png"))
    for i in range(frames):
        grey = cv2.imread(str(sources[i % len(sources)]), cv2.IMREAD_GRAYSCALE)
        cv2.imwrite(str(seq / "image_2" / f"{i:06d}.png"), cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR))
    return root


def make_checkpoint(path: Path, encoder: str, size: tuple[int, int]) -> Path:
    torch.manual_seed(0)
    conf = DepthNetConfig(encoder=encoder)
    return save_checkpoint(path, {"kind": "depth", "config": {"note": "untrained benchmark network"},
                                  "model_config": to_dict(conf), "input_size": list(size),
                                  "model": build_model(conf).state_dict(), "meta": {}})


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def bench_decode(data: Path, size, batch: int, workers: int) -> float:
    seq = open_sequence(data, "00")
    loader = torch.utils.data.DataLoader(FrameDataset(seq, 2, size), batch_size=batch, num_workers=workers,
                                         collate_fn=collate_frames)
    start = time.perf_counter()
    n = sum(len(indices) for indices, _ in loader)
    return n / (time.perf_counter() - start)


def bench_inference(predictor: DisparityPredictor, size, batch: int, device: torch.device, iters: int) -> float:
    x = torch.rand(batch, 3, size[1], size[0], device=device)
    predictor.predict(x)  # warm-up (allocator, cudnn autotune)
    sync(device)
    start = time.perf_counter()
    for _ in range(iters):
        predictor.predict(x)
    sync(device)
    return iters * batch / (time.perf_counter() - start)


class _Synthetic:
    """Fills a large cache fast (reads benchmark only): tiny input, no network, resized to the stored size."""

    post_process = False
    input_size = (16, 8)

    def predict(self, x):
        return 0.01 + 0.2 * x.mean(1, keepdim=True)


def bench_reads(tmp: Path, size, frames: int, ckpt: Path) -> tuple[float, float, int]:
    import cv2

    seq_dir = tmp / "reads_data" / "sequences" / "00"
    (seq_dir / "image_2").mkdir(parents=True)
    shutil.copy(SHARED / "calib.txt", seq_dir / "calib.txt")
    rng = np.random.default_rng(0)
    for i in range(frames):
        cv2.imwrite(str(seq_dir / "image_2" / f"{i:06d}.png"), rng.integers(0, 256, (8, 16, 3), dtype=np.uint8))
    out = cache_main(CacheConfig(ckpt=str(ckpt), data=str(tmp / "reads_data"), out=str(tmp / "reads_cache"),
                           size=tuple(size), batch_size=64, workers=0, device="cpu"), predictor=_Synthetic())
    seq = DisparityCache(out).sequence("00")
    assert seq.shape == (size[1], size[0])
    order = np.random.default_rng(0).permutation(len(seq))
    seq[int(order[0])]
    start = time.perf_counter()
    for i in order:
        seq[int(i)]
    single = len(order) / (time.perf_counter() - start)
    start = time.perf_counter()
    for k in range(0, len(order) - 3, 3):  # AD-VO's triplets (t, t+1, t+2) by fancy index
        t = int(order[k]) % (len(seq) - 2)
        seq[[t, t + 1, t + 2]]
    triplets = 3 * (len(order) // 3) / (time.perf_counter() - start)
    return single, triplets, json.loads((out / "00" / "manifest.json").read_text())["bytes_per_frame"]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--ckpt", help="depth checkpoint (default: an untrained --encoder network)")
    parser.add_argument("--encoder", default="lite", help="vgg | resnet18 | resnet50 | lite (untrained)")
    parser.add_argument("--size", default="512x256", help="network input WxH for the untrained network")
    parser.add_argument("--frames", type=int, default=48)
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--device", default="auto")
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--post-process", action="store_true", help="flip-and-blend (2x network work)")
    parser.add_argument("--read-frames", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=3, help="interleaved repeats; the best of each is shown")
    args = parser.parse_args(argv)

    device = resolve_device(args.device)
    set_cpu_threads(args.threads)
    size = tuple(int(v) for v in args.size.split("x"))
    with tempfile.TemporaryDirectory(prefix="bench_cache_") as tmp_name:
        tmp = Path(tmp_name)
        ckpt = Path(args.ckpt) if args.ckpt else make_checkpoint(tmp / "depth.pt", args.encoder, size)
        predictor = DisparityPredictor.from_checkpoint(ckpt, device=device, post_process=args.post_process)
        size = predictor.input_size
        data = make_sequence(tmp / "data", args.frames)

        # interleaved repeats, best of each: the machine may be shared, so load changes over time
        decode = infer = full = 0.0
        iters = max(2, args.frames // args.batch_size)
        for repeat in range(args.repeats):
            decode = max(decode, bench_decode(data, size, args.batch_size, args.workers))
            infer = max(infer, bench_inference(predictor, size, args.batch_size, device, iters))
            start = time.perf_counter()
            cache_main(CacheConfig(ckpt=str(ckpt), data=str(data), out=str(tmp / f"cache{repeat}"),
                             batch_size=args.batch_size, workers=args.workers, device=str(device),
                             threads=args.threads, post_process=args.post_process))
            full = max(full, args.frames / (time.perf_counter() - start))
        single, triplets, frame_bytes = bench_reads(tmp, size, args.read_frames, ckpt)

    name = Path(args.ckpt).name if args.ckpt else f"untrained {args.encoder}"
    print(f"device {device}, torch threads {torch.get_num_threads()}, network {name} at {size[0]}x{size[1]}, "
          f"post-process {args.post_process}, batch {args.batch_size}, workers {args.workers}, {args.frames} frames")
    print(f"  decode + resize (1241x376 PNG -> network size): {decode:8.1f} frames/s")
    print(f"  network inference alone:                        {infer:8.1f} frames/s")
    print(f"  advo cache end to end (startup, decode, fsync):   {full:8.1f} frames/s "
          f"({100 * full / infer:.0f}% of inference alone)")
    print(f"  random single-frame reads ({args.read_frames} frames, shuffled): {single:8.0f} frames/s")
    print(f"  random triplet reads seq[[t, t+1, t+2]]:          {triplets:8.0f} frames/s")
    print(f"  bytes per frame: {frame_bytes} (float16 {size[1]}x{size[0]}) + one 128-byte NPY header per sequence")


if __name__ == "__main__":
    main()
