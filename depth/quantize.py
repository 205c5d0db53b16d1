"""Int8 inference of a depth net: post-training static quantization through ONNX Runtime.

    net = quantize_depth_net(model, calibration)      # model: an eval DepthNet (BatchNorms folded or not)
    disp = net(images)                                 # (B, 3, H, W) float in [0, 1] -> (B, 1, H, W) float32

``calibration``: float (N, 3, H, W) RGB in [0, 1] at the size the net will run at (the size is fixed
by it). The net's left-view disparity at scale 0 (the only output inference uses) is exported to ONNX,
its activation ranges are read on ``calibration`` (min-max), and every convolution is quantized: weights
int8 per output channel, activations uint8 per tensor (QDQ format), which ONNX Runtime's CPU kernels
run with VNNI's int8 dot products. Ops without an int8 kernel (ELU, sigmoid, resize) stay float32
between dequantize and quantize nodes.

`advo.depth.engine.precision.int8_unavailable` says why int8 cannot run on a machine (None when it can).
"""
from __future__ import annotations

import copy
import io
import logging
import tempfile
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

log = logging.getLogger(__name__)

INPUT, OUTPUT = "image", "disparity"


class LeftDisparity(nn.Module):
    """A `DepthNet` reduced to what inference reads: (B, 3, H, W) -> (B, 1, H, W) left disparity at scale 0."""

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return self.net(image)[0][:, 0:1]


def export_onnx(model: nn.Module, size: tuple[int, int]) -> bytes:
    """``model`` (a `DepthNet`, eval) at ``size`` (H, W) as ONNX bytes of `LeftDisparity`, batch dynamic."""
    wrapper = LeftDisparity(copy.deepcopy(model)).eval().float().to(memory_format=torch.contiguous_format)
    buffer = io.BytesIO()
    with torch.inference_mode(False), torch.no_grad(), warnings.catch_warnings():  # tracing: inference mode off
        warnings.simplefilter("ignore")  # the tracer's notes on the net's shape checks, the exporter's deprecations
        torch.onnx.export(wrapper, (torch.zeros(1, 3, *size),), buffer, input_names=[INPUT], output_names=[OUTPUT],
                          dynamic_axes={INPUT: {0: "batch"}, OUTPUT: {0: "batch"}}, opset_version=17, dynamo=False)
    return buffer.getvalue()


class _Frames:
    """onnxruntime's CalibrationDataReader over (N, 3, H, W) frames, ``batch`` at a time."""

    def __init__(self, frames: np.ndarray, batch: int = 4) -> None:
        self._batches = iter([frames[i:i + batch] for i in range(0, len(frames), batch)])

    def get_next(self):
        batch = next(self._batches, None)
        return None if batch is None else {INPUT: batch}


def quantize_onnx(fp32: bytes, calibration: torch.Tensor) -> bytes:
    """Static int8 quantization (QDQ, per-channel int8 weights, uint8 activations, min-max ranges read on
    ``calibration`` (N, 3, H, W)) of the ONNX model ``fp32``; returns the quantized model's bytes."""
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    frames = np.ascontiguousarray(calibration.detach().float().cpu().numpy())
    with tempfile.TemporaryDirectory(prefix="advo-int8-") as tmp:
        src, pre, out = (Path(tmp) / name for name in ("fp32.onnx", "pre.onnx", "int8.onnx"))
        src.write_bytes(fp32)
        quant_pre_process(str(src), str(pre), skip_symbolic_shape=True)
        quantize_static(str(pre), str(out), _Frames(frames), quant_format=QuantFormat.QDQ, per_channel=True,
                        activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
                        calibrate_method=CalibrationMethod.MinMax, op_types_to_quantize=["Conv"])
        return out.read_bytes()


class Int8Net:
    """A quantized net in an ONNX Runtime session: ``net(x (B, 3, H, W) float) -> (B, 1, H, W) float32``,
    at the calibration's (H, W) only."""

    def __init__(self, model: bytes, size: tuple[int, int], threads: int | None = None) -> None:
        import onnxruntime as ort

        options = ort.SessionOptions()
        options.intra_op_num_threads = int(threads or torch.get_num_threads())
        options.inter_op_num_threads = 1
        options.log_severity_level = 3  # its warnings about unfused QDQ pairs are not the user's business
        self.session = ort.InferenceSession(model, options, providers=["CPUExecutionProvider"])
        self.size = tuple(size)
        self.model_bytes = model

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        if x.ndim != 4 or x.shape[1] != 3 or tuple(x.shape[-2:]) != self.size:
            raise ValueError(f"Int8Net: expected images (B,3,{self.size[0]},{self.size[1]}), got {tuple(x.shape)}")
        array = np.ascontiguousarray(x.detach().float().cpu().numpy())
        return torch.from_numpy(self.session.run([OUTPUT], {INPUT: array})[0])


def quantize_depth_net(model: nn.Module, calibration: torch.Tensor, threads: int | None = None) -> Int8Net:
    """``model`` (a `DepthNet`) quantized to int8 on ``calibration`` (N, 3, H, W) RGB in [0, 1]; see the module
    docstring. The net runs at the calibration's (H, W)."""
    if calibration.ndim != 4 or calibration.shape[1] != 3 or len(calibration) < 1:
        raise ValueError(f"calibration: expected images (N,3,H,W) with N >= 1, got {tuple(calibration.shape)}")
    if model.training:
        raise ValueError("quantize_depth_net: the model must be in eval mode")
    size = tuple(int(v) for v in calibration.shape[-2:])
    log.info("int8: quantizing the depth net at %dx%d on %d calibration frames", size[1], size[0], len(calibration))
    return Int8Net(quantize_onnx(export_onnx(model, size), calibration), size, threads)
