"""AD-VO speed: inference frames/s of `PosePredictor.run_sequence` and training triples/s, default net.

    .venv/bin/python tools/bench_vo.py [--size 320 96] [--frames 200] [--threads N] [--device cpu|cuda]

Inputs are random disparity maps at the net's input size (reading a cache is not part of this: see
tools/bench_cache.py). Inference is timed for several batch sizes, and against the naive pairwise
form (each pair encodes both frames) that the encode-once design avoids.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch


def _time(fn, repeat: int = 3) -> float:
    fn()  # warm-up
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def main(argv=None) -> None:
    from advo.depth.engine.device import resolve_device
    from advo.vo.inference import PosePredictor
    from advo.vo.loss import pose_loss
    from advo.vo.network import VONet, VONetConfig, count_parameters
    from advo.vo.sources import ArraySequence

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", nargs=2, type=int, default=[320, 96], metavar=("W", "H"))
    p.add_argument("--frames", type=int, default=200)
    p.add_argument("--threads", type=int, default=0)
    p.add_argument("--device", default="auto")
    args = p.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    device = resolve_device(args.device)
    w, h = args.size
    conf = VONetConfig(input_size=(w, h))
    torch.manual_seed(0)
    net = VONet(conf)
    predictor = PosePredictor(net, device)
    seq = ArraySequence(np.random.default_rng(0).uniform(0, 0.2, (args.frames, h, w)).astype(np.float32))
    print(f"AD-VO {w}x{h}, {count_parameters(net) / 1e6:.2f} M parameters, {device}, {torch.get_num_threads()} threads")
    for bs in (1, 8, 32):
        s = _time(lambda: predictor.run_sequence(seq, batch_size=bs))
        print(f"  run_sequence batch {bs:3d}: {args.frames / s:8.1f} frames/s")
    frames = torch.from_numpy(seq.frames[:, None])

    def naive():
        for i in range(0, args.frames - 1, 32):
            j = min(i + 32, args.frames - 1)
            predictor.predict_pairs(frames[i:j], frames[i + 1 : j + 1])

    print(f"  naive pairwise batch  32: {args.frames / _time(naive):8.1f} frames/s (encodes every frame twice)")

    net.train()
    opt = torch.optim.Adam(net.parameters(), lr=1e-5)
    x = torch.rand(8, 3, 1, h, w, device=device) * 0.2
    target = torch.zeros(8, 3, 3, device=device)
    pairs = ((0, 1), (1, 2), (0, 2))

    def step():
        opt.zero_grad()
        e, t = net(x, pairs)
        pose_loss(e, t, target, target)[0].backward()
        opt.step()

    s = _time(step)
    print(f"  training step, 8 triples (skip-ordering): {s * 1e3:7.1f} ms = {8 / s:6.1f} triples/s")


if __name__ == "__main__":
    main()
