#!/usr/bin/env python
"""fp32 against bf16 autocast, measured in one run, for every net and stage of advo (CPU or CUDA).

Measures, each in fp32 and in bf16 (the `--precision` policy of `advo.depth.engine.precision`, channels_last
included where the policy uses it), alternating the two so that drifting machine load hits both alike:

1. the machine's matmul peak (2048^2 torch.mm, best of 10) in fp32 and in bf16;
2. depth inference frames/s (batch 8, no post-processing) and training steps/s (batch 8, Godard's loss,
   augmentation and Adam) for every encoder at 320x96 and 640x192, with GFLOP/frame (FlopCounterMode)
   and the fraction of the same-precision matmul peak reached;
3. AD-VO inference frames/s (`PosePredictor.run_sequence`, batch 32) and training steps/s (8 triples with
   skip-ordering), the shipped net's architecture (BatchNorm, time-symmetric) and recipe's pairs, fresh weights;
4. the cache stage (`advo cache` with the shipped depth net) and `advo run` end to end (shipped weights,
   point cloud on) over a synthetic drive along real KITTI 09 at 640x192: wall frames/s and the
   trajectory's devkit t_err / r_err in both precisions.

Where bf16 is not fast (a CPU without AMX-BF16/AVX512-BF16: torch emulates it, far slower than fp32) the
bf16 rows would take hours and tell nothing `advo` uses:
``--bf16 auto`` (the default) then times fp32 only (NCHW against channels_last, which `auto` runs), and
records the emulated bf16 matmul rate from a small product; ``--bf16 on`` times it anyway.

Synthetic-world numbers; not KITTI numbers. Example:
    .venv/bin/python tools/bench_precision.py --out bench-out/precision
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
SHARED = HERE.parent.parent / "shared"
ENCODERS = ("lite", "vgg", "resnet18", "resnet50")
SIZES = ((320, 96), (640, 192))
MODES = ("fp32", "bf16")
# The nets are also timed in the pre-policy fp32 path (NCHW, no channels_last): the baseline of the
# "x" columns, what advo ran before `--precision` existed.
NET_MODES = ("fp32-nchw", "fp32", "bf16")


def net_precision(mode: str, device):
    from advo.depth.engine.precision import Precision, resolve_precision

    if mode == "fp32-nchw":
        return Precision("fp32", device.type, channels_last=False)
    return resolve_precision(mode, device)


def timed_calls(fn, min_seconds: float, min_calls: int = 3, warmup: int = 1) -> float:
    """Median seconds of one ``fn()`` call over at least ``min_seconds`` and ``min_calls`` calls."""
    for _ in range(warmup):
        fn()
    times, start = [], time.perf_counter()
    while len(times) < min_calls or time.perf_counter() - start < min_seconds:
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def matmul_peak(dtype, device, n: int = 2048, repeats: int = 10) -> float:
    """Best-of matmul GFLOP/s in ``dtype`` (2 n^3 FLOPs per product)."""
    import torch

    a, b = torch.randn(n, n, device=device).to(dtype), torch.randn(n, n, device=device).to(dtype)
    torch.mm(a, b)
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        torch.mm(a, b)
        if device.type == "cuda":
            torch.cuda.synchronize()
        best = min(best, time.perf_counter() - t)
    return 2 * n**3 / best / 1e9


def forward_gflops(fn) -> float:
    """GFLOPs that ``fn()`` runs (FlopCounterMode counts a multiply-add as 2)."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    counter = FlopCounterMode(display=False)
    with torch.inference_mode(), counter:
        fn()
    return counter.get_total_flops() / 1e9


def speedups(row: dict, key: str, modes) -> None:
    """``row``'s ratios against the fp32 NCHW baseline for ``key`` (e.g. "infer_fps"): "infer_speedup"
    (bf16, where measured) and "infer_channels_last_speedup" (fp32 channels_last)."""
    stem = key.split("_")[0]
    base = row[f"{key}_fp32-nchw"]
    row[f"{stem}_channels_last_speedup"] = row[f"{key}_fp32"] / base
    row[f"{stem}_speedup"] = row[f"{key}_bf16"] / base if "bf16" in modes else None


def slash(row: dict, key: str, modes, fmt: str) -> str:
    """``row[key_mode]`` for every mode of NET_MODES, "-" for one not measured."""
    return " / ".join(format(row[f"{key}_{m}"], fmt) if m in modes else "-" for m in NET_MODES)


def ratio(value, prefix: str = "") -> str:
    """A speed-up to two decimals after ``prefix``, "-" where it was not measured (None)."""
    return "-" if value is None else f"{prefix}{value:.2f}"


def bench_depth(device, seconds: float, encoders, sizes, modes=NET_MODES) -> list[dict]:
    import torch

    from advo.depth.engine.precision import resolve_precision
    from advo.depth.inference import DisparityPredictor
    from advo.depth.networks import DepthNetConfig, build_model
    from advo.depth.train import DepthTrainConfig, train_step

    rows = []
    for encoder in encoders:
        for width, height in sizes:
            torch.manual_seed(0)
            init = build_model(DepthNetConfig(encoder=encoder)).state_dict()
            images = torch.rand(8, 3, height, width)
            left, right = torch.rand(8, 3, height, width), torch.rand(8, 3, height, width)
            row = {"encoder": encoder, "size": f"{width}x{height}"}
            net = build_model(DepthNetConfig(encoder=encoder))
            row["gflop_per_frame"] = forward_gflops(lambda: net(images[:1]))
            for mode in modes:
                precision = net_precision(mode, device)
                net = build_model(DepthNetConfig(encoder=encoder))
                net.load_state_dict(init)
                predictor = DisparityPredictor(net, (width, height), device, post_process=False, precision=precision)
                row[f"infer_fps_{mode}"] = 8 / timed_calls(lambda: predictor.predict(images), seconds)

                conf = DepthTrainConfig(model=DepthNetConfig(encoder=encoder), width=width, height=height, device=str(device),
                                        precision=precision.name, channels_last=precision.channels_last)
                model = build_model(conf.model).to(device)
                model.load_state_dict(init)
                model = precision.to_memory_format(model.train())
                opt = torch.optim.Adam(model.parameters(), lr=1e-4)
                scaler = precision.grad_scaler()
                gen = torch.Generator().manual_seed(0)
                step = lambda: train_step(model, left.to(device), right.to(device), opt, scaler, conf, precision, gen)  # noqa: E731
                row[f"train_steps_per_s_{mode}"] = 1 / timed_calls(step, seconds, min_calls=2)
            speedups(row, "infer_fps", modes)
            speedups(row, "train_steps_per_s", modes)
            print(f"  depth {encoder:8s} {width}x{height}: inference {slash(row, 'infer_fps', modes, '6.1f')} fps "
                  f"({ratio(row['infer_speedup'], 'x')}); training {slash(row, 'train_steps_per_s', modes, '5.2f')} steps/s "
                  f"({ratio(row['train_speedup'], 'x')}) [fp32 NCHW / fp32 / bf16]", flush=True)
            rows.append(row)
    return rows


def bench_vo(device, seconds: float, modes=NET_MODES) -> dict:
    import numpy as np
    import torch

    from advo.depth.engine.checkpoint import load_checkpoint
    from advo.pipeline.weights import shipped
    from advo.vo.inference import PosePredictor
    from advo.vo.network import VONet, build_net
    from advo.vo.sources import ArraySequence
    from advo.vo.train import VOTrainConfig, model_pairs, train_step

    # the shipped net's architecture (BatchNorm, time-symmetric) with fresh weights, its recipe's pairs
    shipped_state = load_checkpoint(shipped("vo.pt"), kind="vo")
    conf_net = build_net(shipped_state["net"]).config
    recipe = shipped_state.get("config", {})
    torch.manual_seed(0)
    init = VONet(conf_net).state_dict()
    frames = 200
    w, h = conf_net.input_size
    seq = ArraySequence(np.random.default_rng(0).uniform(0, 0.2, (frames, h, w)).astype(np.float32))
    batch = {"x": torch.rand(8, 3, 1, h, w) * 0.2, "euler": torch.zeros(8, 3, 3), "trans": torch.zeros(8, 3, 3)}
    pairs = model_pairs(conf_net, recipe.get("skip_ordering", True), recipe.get("time_reversal", False))
    net = VONet(conf_net)
    out = {"net": f"shipped ad-vo architecture {w}x{h} (norm {conf_net.norm}, {len(pairs)} pairs per triple)",
           "gflop_per_frame_encode": forward_gflops(lambda: net.encode(torch.rand(1, 1, h, w)))}
    out["gflop_per_train_step_forward"] = forward_gflops(lambda: net(batch["x"], pairs))
    for mode in modes:
        precision = net_precision(mode, device)
        net = VONet(conf_net)
        net.load_state_dict(init)
        predictor = PosePredictor(net, device, precision=precision)
        out[f"infer_fps_{mode}"] = frames / timed_calls(lambda: predictor.run_sequence(seq, batch_size=32), seconds)
        model = VONet(conf_net)
        model.load_state_dict(init)
        model = precision.to_memory_format(model.to(device).train())
        opt = torch.optim.Adam(model.parameters(), lr=1e-5)
        conf = VOTrainConfig(net=conf_net, device=str(device), precision=precision.name, channels_last=precision.channels_last,
                             time_reversal=recipe.get("time_reversal", False))
        scaler = precision.grad_scaler()
        step = lambda: train_step(model, batch, pairs, opt, scaler, conf, device, precision)  # noqa: E731
        out[f"train_steps_per_s_{mode}"] = 1 / timed_calls(step, seconds)
    speedups(out, "infer_fps", modes)
    speedups(out, "train_steps_per_s", modes)
    print(f"  AD-VO {w}x{h}: inference {slash(out, 'infer_fps', modes, '.0f')} fps ({ratio(out['infer_speedup'], 'x')}); "
          f"training {slash(out, 'train_steps_per_s', modes, '.2f')} steps/s ({ratio(out['train_speedup'], 'x')}) "
          "[fp32 NCHW / fp32 / bf16]", flush=True)
    return out


def render_drive(root: Path, frames: int, size: tuple[int, int]) -> Path:
    """Synthetic drive along real KITTI 09 (frames 0..frames-1) at ``size``, unless already rendered."""
    seq_dir = root / "sequences" / "09"
    if len(list((seq_dir / "image_2").glob("*.png"))) < frames or not (root / "poses" / "09.txt").is_file():
        subprocess.run([str(Path(sys.executable).parent / "advo"), "-q", "synth", "--out", str(root), "--seq", "09",
                        "--trajectory", str(SHARED / "kitti" / "poses" / "09.txt"), "--frames", str(frames),
                        "--size", f"{size[0]}x{size[1]}", "--overwrite"], check=True, stdout=subprocess.DEVNULL)
    return root


def bench_stages(device, root: Path, work: Path, frames: int, modes=MODES) -> dict:
    """The cache and `advo run` (shipped weights, cloud on) in fp32 and bf16, alternating."""
    from advo.pipeline.cache import CacheConfig
    from advo.pipeline.cache import main as cache_main
    from advo.pipeline.stages.run import RunConfig
    from advo.pipeline.stages.run import main as run_main
    from advo.pipeline.weights import shipped

    out: dict = {"frames": frames, "input": str(root / "sequences" / "09")}
    for mode in modes:
        cache_out = work / f"cache_{mode}"
        shutil.rmtree(cache_out, ignore_errors=True)
        t = time.perf_counter()
        cache_main(CacheConfig(ckpt=str(shipped("depth.pt")), data=str(root), seqs=("09",), out=str(cache_out),
                               device=str(device), precision=mode, workers=1, batch_size=16))
        out[f"cache_fps_{mode}"] = frames / (time.perf_counter() - t)
    for mode in modes:
        run_out = work / f"run_{mode}"
        shutil.rmtree(run_out, ignore_errors=True)
        t = time.perf_counter()
        run_main(RunConfig(input=str(root), seq="09", out=str(run_out), device=str(device), precision=mode))
        out[f"run_fps_{mode}"] = frames / (time.perf_counter() - t)
        summary = json.loads((run_out / "summary.json").read_text())
        metrics = json.loads((run_out / "metrics.json").read_text())
        out[f"run_timings_{mode}"] = summary["timings"]
        seq_metrics = metrics["sequences"]["09"] if "sequences" in metrics else metrics
        out[f"run_metrics_{mode}"] = seq_metrics
    if "bf16" not in modes:
        out["cache_speedup"] = out["run_speedup"] = None
        print(f"  cache 640x192: {out['cache_fps_fp32']:.1f} frames/s; advo run end to end: {out['run_fps_fp32']:.1f} frames/s "
              "(fp32 only)", flush=True)
        return out
    out["cache_speedup"] = out["cache_fps_bf16"] / out["cache_fps_fp32"]
    out["run_speedup"] = out["run_fps_bf16"] / out["run_fps_fp32"]
    print(f"  cache 640x192: {out['cache_fps_fp32']:.1f} -> {out['cache_fps_bf16']:.1f} frames/s (x{out['cache_speedup']:.2f}); "
          f"advo run end to end: {out['run_fps_fp32']:.1f} -> {out['run_fps_bf16']:.1f} frames/s (x{out['run_speedup']:.2f})", flush=True)
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="bench-out/precision", help="work folder and bench_precision.json")
    parser.add_argument("--device", default="auto", help="auto | cpu | cuda")
    parser.add_argument("--seconds", type=float, default=3.0, help="minimum timing window per measurement")
    parser.add_argument("--frames", type=int, default=300, help="frames of the drive for the cache and advo run")
    parser.add_argument("--encoders", nargs="+", default=list(ENCODERS), choices=ENCODERS)
    parser.add_argument("--skip-stages", action="store_true", help="nets only (no cache / advo run)")
    parser.add_argument("--stages-only", action="store_true", help="the cache and advo run only (no per-net rows)")
    parser.add_argument("--bf16", choices=("auto", "on", "off"), default="auto",
                        help="time bf16 too: auto = only where it is fast (AMX/AVX512-BF16 CPU, or CUDA); on = always")
    args = parser.parse_args(argv)
    from advo.pipeline.cli import disable_numpy_hugepage_advice

    disable_numpy_hugepage_advice()  # as the advo command does: timings of what users run

    import torch

    from advo.depth.engine.device import resolve_device
    from advo.depth.engine.precision import cpu_has_fast_bf16, has_fast_bf16

    device = resolve_device(args.device)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    load0 = os.getloadavg()
    result = {"machine": {"device": str(device), "cpu_count": os.cpu_count(), "torch_threads": torch.get_num_threads(),
                          "torch": torch.__version__, "platform": platform.platform(), "cpu_fast_bf16": cpu_has_fast_bf16(),
                          "loadavg_before": [round(v, 2) for v in load0]},
              "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]])}
    started = time.perf_counter()
    with_bf16 = args.bf16 == "on" or (args.bf16 == "auto" and has_fast_bf16(device))
    net_modes = NET_MODES if with_bf16 else tuple(m for m in NET_MODES if m != "bf16")
    stage_modes = MODES if with_bf16 else ("fp32",)
    result["modes"] = list(net_modes)
    peaks = {"fp32": matmul_peak(torch.float32, device),
             # emulated bf16: a small product, enough for its rate (2048^2 would take minutes)
             "bf16": matmul_peak(torch.bfloat16, device) if with_bf16 else matmul_peak(torch.bfloat16, device, n=512, repeats=2)}
    result["matmul_peak_gflops"] = peaks
    print(f"matmul peak: fp32 {peaks['fp32']:.0f}, bf16 {peaks['bf16']:.0f} GFLOP/s (x{peaks['bf16'] / peaks['fp32']:.2f})", flush=True)
    if not with_bf16:
        print(f"bf16 has no fast path on this {device.type} (its matmul runs at x{peaks['bf16'] / peaks['fp32']:.2f} of fp32): "
              "fp32 rows only (--bf16 on times it anyway)", flush=True)

    result["depth"] = [] if args.stages_only else bench_depth(device, args.seconds, args.encoders, SIZES, net_modes)
    peaks["fp32-nchw"] = peaks["fp32"]
    for row in result["depth"]:
        for mode in net_modes:
            row[f"infer_peak_fraction_{mode}"] = row[f"infer_fps_{mode}"] * row["gflop_per_frame"] / peaks[mode]
            # a training step is about 3 forward passes of work (forward, backward of activations and weights)
            row[f"train_peak_fraction_{mode}"] = row[f"train_steps_per_s_{mode}"] * 8 * 3 * row["gflop_per_frame"] / peaks[mode]
    if not args.stages_only:
        vo = bench_vo(device, args.seconds, net_modes)
        for mode in net_modes:
            vo[f"infer_peak_fraction_{mode}"] = vo[f"infer_fps_{mode}"] * vo["gflop_per_frame_encode"] / peaks[mode]
            vo[f"train_peak_fraction_{mode}"] = vo[f"train_steps_per_s_{mode}"] * 3 * vo["gflop_per_train_step_forward"] / peaks[mode]
        result["vo"] = vo
    if not args.skip_stages:
        root = render_drive(out / "world", args.frames, (640, 192))
        result["stages"] = bench_stages(device, root, out, args.frames, stage_modes)
    result["seconds"] = round(time.perf_counter() - started, 1)
    result["machine"]["loadavg_after"] = [round(v, 2) for v in os.getloadavg()]
    (out / "bench_precision.json").write_text(json.dumps(result, indent=2) + "\n")
    print(markdown(result))
    print(f"wrote {out / 'bench_precision.json'} ({result['seconds']:.0f} s)")
    return 0


def markdown(r: dict) -> str:
    """The markdown tables from a result dict ("-" where a mode was not timed: bf16 without a fast path)."""
    modes = r.get("modes", NET_MODES)  # results written before --bf16 timed every mode
    top = "bf16" if "bf16" in modes else "fp32"  # the fastest mode timed: its share of the peak
    lines = [f"| net | size | inference fps: fp32 NCHW / fp32 / bf16 | x bf16 | x channels_last | % of peak ({top}) | "
             f"training steps/s: fp32 NCHW / fp32 / bf16 | x bf16 | x channels_last | % of peak ({top}) |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    rows = [(f"depth {row['encoder']}", row['size'], row) for row in r["depth"]]
    if r.get("vo"):
        rows.append(("AD-VO", "320x96", r["vo"]))
    for name, size, row in rows:
        lines.append(f"| {name} | {size} | {slash(row, 'infer_fps', modes, '.1f')} | {ratio(row.get('infer_speedup'))} | "
                     f"{ratio(row.get('infer_channels_last_speedup'))} | {100 * row[f'infer_peak_fraction_{top}']:.0f} | "
                     f"{slash(row, 'train_steps_per_s', modes, '.2f')} | {ratio(row.get('train_speedup'))} | "
                     f"{ratio(row.get('train_channels_last_speedup'))} | {100 * row[f'train_peak_fraction_{top}']:.0f} |")
    if "stages" in r:
        s = r["stages"]
        value = lambda key, fmt: format(s[key], fmt) if key in s else "-"  # noqa: E731
        lines += ["", "| stage (640x192, shipped weights) | fp32 | bf16 | x |", "| --- | --- | --- | --- |",
                  f"| cache, frames/s | {value('cache_fps_fp32', '.1f')} | {value('cache_fps_bf16', '.1f')} | {ratio(s.get('cache_speedup'))} |",
                  f"| advo run end to end (cloud on), frames/s | {value('run_fps_fp32', '.1f')} | {value('run_fps_bf16', '.1f')} | "
                  f"{ratio(s.get('run_speedup'))} |"]
        m32, m16 = s["run_metrics_fp32"], s.get("run_metrics_bf16", {})
        for key in ("t_err_pct", "r_err_deg_per_m", "ate_m"):
            fmt = lambda v: "-" if v is None else f"{v:.4g}"  # noqa: E731  (None: not timed, or too short for the devkit's segments)
            lines.append(f"| advo run {key} | {fmt(m32.get(key))} | {fmt(m16.get(key))} | |")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
