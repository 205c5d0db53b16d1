#!/usr/bin/env python
"""The depth net in int8 against fp32 and bf16 on this CPU: speed ratios in one run, and accuracy.

Arms (each the shipped depth net unless --ckpt, at its input size, no post-processing while timed):

- ``fp32``, ``bf16``: `DisparityPredictor` in that precision (folded BatchNorms, channels_last; bf16 cast whole);
- ``int8``: `DisparityPredictor(precision="int8")`: `advo.depth.quantize` (OpenVINO), calibrated on --calib;
- ``openvino-fp32``: the same net unquantized in OpenVINO (what the runtime alone gives);
- ``ort-int8``, ``ort-fp32``: ONNX Runtime's own static quantization of the net exported to ONNX (QDQ, per-channel
  int8 weights, uint8 activations, min-max on --calib), and the export unquantized; when onnxruntime and onnx
  are installed (not advo dependencies: the comparison that chose the runtime).

Speed: rounds of one batch per arm, the arms in turn within a round, so drifting load hits all alike; per
round each arm's frames/s over fp32's; the median ratio and its spread (25th-75th percentile) over rounds.
Accuracy on the frames of --data (a synthetic drive with exact depth): the median over pixels of
|disp - disp_fp32| / disp_fp32, and depth abs rel (80 m cap, the training rig's baseline, disparity resized
to the frame) per arm, with and without Godard's post-processing (--pp-arms).

Prints the CPU's model name and its bf16/int8 flags first. Example (frames from `advo synth`):
    .venv/bin/python tools/bench_int8.py --calib /tmp/h8/calib/sequences/04 --data /tmp/h8/val/sequences/40 \\
        --rounds 20 --out bench-out/int8.json
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
FLAGS = ("avx512_bf16", "amx_bf16", "avx512_vnni", "avx_vnni", "amx_int8", "avx512f", "avx2")


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ckpt", default=str(REPO / "pipeline" / "weights" / "depth.pt"), help="depth checkpoint")
    p.add_argument("--calib", required=True, help="sequence folder of calibration frames (training-like)")
    p.add_argument("--data", required=True, help="sequence folder with exact depth (depth_2/) to measure accuracy on")
    p.add_argument("--calib-frames", type=int, default=32, help="calibration frames (default 32)")
    p.add_argument("--frames", type=int, default=40, help="accuracy frames of --data (default 40)")
    p.add_argument("--batch", type=int, default=8, help="frames per timed batch (default 8)")
    p.add_argument("--rounds", type=int, default=15, help="timing rounds (default 15)")
    p.add_argument("--threads", type=int, default=2, help="torch and ONNX Runtime threads (default 2)")
    p.add_argument("--arms", nargs="+", default=["fp32", "bf16", "int8", "openvino-fp32", "ort-int8", "ort-fp32"])
    p.add_argument("--pp-arms", nargs="*", default=["fp32", "int8"], help="arms whose accuracy is also measured with post-processing")
    p.add_argument("--out", help="JSON report file")
    return p.parse_args(argv)


def cpu_line() -> dict:
    """The CPU's model name and which of `FLAGS` it reports."""
    from advo.depth.engine.precision import cpu_flags

    name = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                 if line.startswith("model name")), "unknown") if Path("/proc/cpuinfo").is_file() else "unknown"
    flags = cpu_flags()
    return {"cpu": name, "flags": {f: f in flags for f in FLAGS}}


def load_frames(folder: str, count: int, size: tuple[int, int]):
    """Up to ``count`` frames of camera 2 spread along the sequence: (N, 3, h, w) inputs, their indices."""
    import torch

    from advo.pipeline.cache.frames import prepare_image
    from advo.pipeline.data.kitti import open_sequence

    seq = open_sequence(folder)
    step = max(1, len(seq) // count)
    index = list(range(0, len(seq), step))[:count]
    return seq, index, torch.stack([prepare_image(seq.image(i, 2), size) for i in index])


def onnx_arms(model, calibration, threads: int) -> dict:
    """ONNX Runtime's arms: "ort-int8" (its quantize_static on ``calibration``) and "ort-fp32"; {} without it."""
    import importlib

    try:  # optional packages, not advo's dependencies: imported by name so that their absence only drops the arms
        ort = importlib.import_module("onnxruntime")
        q = importlib.import_module("onnxruntime.quantization")
        quant_pre_process = importlib.import_module("onnxruntime.quantization.shape_inference").quant_pre_process
        importlib.import_module("onnx")
    except ImportError:
        print("onnxruntime/onnx not installed: arms ort-int8 and ort-fp32 left out")
        return {}
    import tempfile

    import numpy as np
    import torch

    from advo.depth.quantize import LeftDisparity

    class Frames:  # onnxruntime's CalibrationDataReader
        def __init__(self):
            self.batches = iter([{"image": calibration[i:i + 4].numpy()} for i in range(0, len(calibration), 4)])

        def get_next(self):
            return next(self.batches, None)

    options = ort.SessionOptions()
    options.intra_op_num_threads, options.inter_op_num_threads, options.log_severity_level = threads, 1, 3
    with tempfile.TemporaryDirectory() as tmp:
        fp32, pre, int8 = (str(Path(tmp) / f) for f in ("fp32.onnx", "pre.onnx", "int8.onnx"))
        net = LeftDisparity(model).eval()
        torch.onnx.export(net, (calibration[:1],), fp32, input_names=["image"], output_names=["disparity"],
                          dynamic_axes={"image": {0: "b"}, "disparity": {0: "b"}}, opset_version=17, dynamo=False)
        quant_pre_process(fp32, pre, skip_symbolic_shape=True)
        q.quantize_static(pre, int8, Frames(), quant_format=q.QuantFormat.QDQ, per_channel=True, activation_type=q.QuantType.QUInt8,
                          weight_type=q.QuantType.QInt8, calibrate_method=q.CalibrationMethod.MinMax)
        sessions = {name: ort.InferenceSession(path, options, providers=["CPUExecutionProvider"])
                    for name, path in (("ort-int8", int8), ("ort-fp32", fp32))}
    return {name: (lambda x, s=s: torch.from_numpy(s.run(None, {"image": np.ascontiguousarray(x.numpy())})[0]))
            for name, s in sessions.items()}


def build_arms(args, calibration):
    """name -> callable (B, 3, h, w) -> (B, 1, h, w) disparity, no post-processing; and the predictors."""
    import copy

    from advo.depth.inference import DisparityPredictor
    from advo.depth.quantize import CompiledNet, convert

    from advo.depth.engine.precision import int8_unavailable

    arms, predictors = {}, {}
    reason = int8_unavailable("cpu")
    if reason is not None:
        print(f"int8 left out: {reason}")
    for name in ("fp32", "bf16", "int8"):
        if (name in args.arms or name in args.pp_arms or name == "fp32") and not (name == "int8" and reason):
            predictors[name] = DisparityPredictor.from_checkpoint(args.ckpt, "cpu", post_process=False, precision=name,
                                                                  calibration=calibration if name == "int8" else None)
            arms[name] = predictors[name].predict
    folded = copy.deepcopy(predictors["fp32"].model)
    if "openvino-fp32" in args.arms:
        size = tuple(calibration.shape[-2:])
        arms["openvino-fp32"] = CompiledNet(convert(folded, size), size, args.threads)
    if {"ort-int8", "ort-fp32"} & set(args.arms):
        arms.update(onnx_arms(folded, calibration, args.threads))
    return {k: v for k, v in arms.items() if k in args.arms or k == "fp32"}, predictors


def time_arms(arms: dict, batch, rounds: int) -> dict:
    """Median and 25-75 % spread over rounds of each arm's frames/s ratio to fp32's (arms in turn per round)."""
    import torch

    seconds = {name: [] for name in arms}
    with torch.inference_mode():
        for fn in arms.values():
            fn(batch)  # warm-up: oneDNN primitive caches, the runtimes' first-run planning
        for _ in range(rounds):
            for name, fn in arms.items():
                start = time.perf_counter()
                fn(batch)
                seconds[name].append(time.perf_counter() - start)
    base = seconds["fp32"]
    report = {}
    for name, times in seconds.items():
        ratios = sorted(b / t for b, t in zip(base, times))
        q = statistics.quantiles(ratios, n=4) if len(ratios) >= 2 else [ratios[0]] * 3
        report[name] = {"speed_vs_fp32_median": round(statistics.median(ratios), 3),
                        "speed_vs_fp32_p25_p75": [round(q[0], 3), round(q[2], 3)],
                        "frames_per_s_median": round(len(batch) / statistics.median(times), 2)}
    return report


def accuracy(seq, index, frames, predict, rig, reference=None) -> tuple[dict, object]:
    """Depth abs rel (80 m) of ``predict`` on ``frames`` and, given fp32's disparities, the median relative
    difference to them; returns (metrics, disparities (N, 1, h, w))."""
    import numpy as np
    import torch
    import torch.nn.functional as F

    from advo.depth.metrics import evaluate_depth
    from advo.depth.rig import disparity_to_depth

    with torch.inference_mode():
        disp = torch.cat([predict(frames[i:i + 8]) for i in range(0, len(frames), 8)])
    abs_rel = []
    for k, i in enumerate(index):
        gt = seq.depth(i, 2)
        frac = F.interpolate(disp[k:k + 1], size=gt.shape, mode="bilinear", align_corners=False)[0, 0].numpy()
        m = evaluate_depth(gt, disparity_to_depth(frac, seq.calib.fx_over_width(2), rig, invalid=np.inf), 80.0)
        if m is not None:
            abs_rel.append(m["abs_rel"])
    out = {"abs_rel_80m": round(float(np.mean(abs_rel)), 5)}
    if reference is not None:
        out["disp_median_rel_diff"] = round(float(((disp - reference).abs() / reference).median()), 5)
        out["disp_p95_rel_diff"] = round(float(torch.quantile(((disp - reference).abs() / reference).flatten()[::7], 0.95)), 5)
    return out, disp


def main(argv=None) -> int:
    args = parse_args(argv)
    import torch

    from advo.depth.engine.checkpoint import load_checkpoint

    torch.set_num_threads(args.threads)
    report = {"machine": cpu_line(), "torch": torch.__version__, "threads": args.threads}
    print(json.dumps(report["machine"]))
    state = load_checkpoint(args.ckpt, kind="depth")
    size, rig = tuple(state["input_size"]), float(state["meta"]["baseline_m"])
    _, _, calibration = load_frames(args.calib, args.calib_frames, size)
    start = time.perf_counter()
    arms, predictors = build_arms(args, calibration)
    report["build_s"] = round(time.perf_counter() - start, 1)
    seq, index, frames = load_frames(args.data, args.frames, size)
    acc, reference = {}, None
    for name in ["fp32"] + [a for a in arms if a != "fp32"]:
        acc[name], disp = accuracy(seq, index, frames, arms[name], rig, reference)
        reference = disp if name == "fp32" else reference
    for name in [a for a in args.pp_arms if a in predictors]:  # Godard's post-processing: the same predictor, flip-and-blend on
        predictors[name].post_process = True
        acc[f"{name}+pp"], _ = accuracy(seq, index, frames, predictors[name].predict, rig, reference)
        predictors[name].post_process = False
    report["accuracy"] = acc
    print(json.dumps({"accuracy": acc}, indent=1))
    report["speed"] = time_arms(arms, frames[:args.batch], args.rounds)
    print(json.dumps({"speed": report["speed"]}, indent=1))
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(REPO))
    sys.exit(main())
