"""Int8 inference of a depth net: post-training static quantization, run by OpenVINO.

    net = quantize_depth_net(model, calibration)      # model: an eval DepthNet (BatchNorms folded or not)
    disp = net(images)                                 # (B, 3, H, W) float in [0, 1] -> (B, 1, H, W) float32

``calibration``: float (N, 3, H, W) RGB in [0, 1] at the size the net will run at (the size is fixed by
it). Three steps, each a function:

1. `conv_input_ranges`: the (min, max) of every convolution's input over ``calibration`` (min-max);
2. `fake_quantized`: a copy of the net whose convolutions read their input rounded to 256 levels of that
   range (uint8, per tensor, asymmetric: ELU outputs dip below 0) and their weights to 255 levels per
   output channel (int8, symmetric): the int8 net as a torch reference (float arithmetic, same values);
3. `CompiledNet`: that net converted and compiled by OpenVINO, whose CPU plugin runs the quantize-conv
   pairs as int8 convolutions (VNNI's or AMX's int8 dot products) with the ops between them fused (its
   int32 sums and requantization are not the reference's float ones: the values agree closely, not bitwise).

The net computes only what inference reads, the left-view disparity at scale 0 (`LeftDisparity`).
"""
from __future__ import annotations

import copy
import logging
import warnings

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

log = logging.getLogger(__name__)

LEVELS = 255  # uint8 activations: 0..255; int8 weights: -127..127 (symmetric, zero point 0)


class LeftDisparity(nn.Module):
    """A `DepthNet` reduced to what inference reads: (B, 3, H, W) -> (B, 1, H, W) left disparity at scale 0."""

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return self.net(image)[0][:, 0:1]


def conv_input_ranges(model: nn.Module, calibration: torch.Tensor, batch: int = 4) -> dict[str, tuple[float, float]]:
    """Module name -> (min, max) of the input of each ``nn.Conv2d`` of ``model`` over ``calibration`` (N, 3, H, W)."""
    ranges: dict[str, tuple[float, float]] = {}

    def record(name):
        def hook(_module, inputs):
            lo, hi = float(inputs[0].min()), float(inputs[0].max())
            old = ranges.get(name, (lo, hi))
            ranges[name] = (min(old[0], lo), max(old[1], hi))
        return hook

    hooks = [m.register_forward_pre_hook(record(name)) for name, m in model.named_modules() if isinstance(m, nn.Conv2d)]
    try:
        with torch.no_grad():
            for start in range(0, len(calibration), batch):
                model(calibration[start:start + batch])
    finally:
        for h in hooks:
            h.remove()
    return ranges


def activation_qparams(lo: float, hi: float) -> tuple[float, int]:
    """(scale, zero point) of uint8 levels covering [lo, hi] widened to hold 0 (so 0 stays exact)."""
    lo, hi = min(lo, 0.0), max(hi, 0.0)
    scale = max((hi - lo) / LEVELS, 1e-8)
    return scale, int(round(-lo / scale))


class FakeQuantConv(nn.Module):
    """``conv`` reading its input on uint8 levels (``scale``, ``zero_point``) and its weights on int8 levels
    per output channel: (B, C_in, H, W) -> (B, C_out, H', W'), float values an int8 convolution gives."""

    def __init__(self, conv: nn.Conv2d, scale: float, zero_point: int) -> None:
        super().__init__()
        if conv.padding_mode != "zeros":
            raise ValueError(f"FakeQuantConv: padding mode {conv.padding_mode!r} is not supported")
        self.conv, self.scale, self.zero_point = conv, float(scale), int(zero_point)
        w_scale = (conv.weight.detach().abs().amax(dim=(1, 2, 3)) / 127.0).clamp_min(1e-12)
        self.register_buffer("w_scale", w_scale.float())
        self.register_buffer("w_zero", torch.zeros(len(w_scale), dtype=torch.int32))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = torch.fake_quantize_per_tensor_affine(x, self.scale, self.zero_point, 0, LEVELS)
        w = torch.fake_quantize_per_channel_affine(self.conv.weight, self.w_scale, self.w_zero, 0, -127, 127)
        c = self.conv
        return F.conv2d(x, w, c.bias, c.stride, c.padding, c.dilation, c.groups)


def fake_quantized(model: nn.Module, ranges: dict[str, tuple[float, float]]) -> nn.Module:
    """A copy of ``model`` with each ``nn.Conv2d`` named in ``ranges`` a `FakeQuantConv` of its range."""
    model = copy.deepcopy(model)
    for parent_name, parent in list(model.named_modules()):
        for name, child in list(parent.named_children()):
            full = f"{parent_name}.{name}" if parent_name else name
            if isinstance(child, nn.Conv2d) and full in ranges:
                setattr(parent, name, FakeQuantConv(child, *activation_qparams(*ranges[full])))
    return model


class CompiledNet:
    """A depth net (fake-quantized: int8; else float32) compiled by OpenVINO for the CPU: ``net(x (B, 3, H, W) float) -> (B, 1, H, W)
    float32``, at ``size`` (H, W) only, any batch."""

    def __init__(self, model: nn.Module, size: tuple[int, int], threads: int | None = None) -> None:
        import openvino as ov

        self.size = tuple(int(v) for v in size)
        model = LeftDisparity(model).eval().float().to(memory_format=torch.contiguous_format)
        with torch.inference_mode(False), torch.no_grad(), warnings.catch_warnings():  # it traces the net
            warnings.simplefilter("ignore")  # the tracer's notes on the net's shape checks
            converted = ov.convert_model(model, example_input=torch.zeros(1, 3, *self.size))
        converted.reshape([-1, 3, *self.size])
        # f32: the ops between the int8 convolutions in float32 (the CPU plugin's default on bf16 CPUs is bf16)
        config = {"INFERENCE_NUM_THREADS": int(threads or torch.get_num_threads()), "INFERENCE_PRECISION_HINT": "f32"}
        self.compiled = ov.Core().compile_model(converted, "CPU", config)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        if x.ndim != 4 or x.shape[1] != 3 or tuple(x.shape[-2:]) != self.size:
            raise ValueError(f"CompiledNet: expected images (B,3,{self.size[0]},{self.size[1]}), got {tuple(x.shape)}")
        array = np.ascontiguousarray(x.detach().float().cpu().numpy())
        return torch.from_numpy(np.array(self.compiled(array)[0], dtype=np.float32))


def quantize_depth_net(model: nn.Module, calibration: torch.Tensor, threads: int | None = None) -> CompiledNet:
    """``model`` (a `DepthNet`, eval) quantized to int8 on ``calibration`` (N, 3, H, W) RGB in [0, 1]; see the
    module docstring. The net runs at the calibration's (H, W)."""
    if calibration.ndim != 4 or calibration.shape[1] != 3 or len(calibration) < 1:
        raise ValueError(f"calibration: expected images (N,3,H,W) with N >= 1, got {tuple(calibration.shape)}")
    if model.training:
        raise ValueError("quantize_depth_net: the model must be in eval mode")
    size = tuple(int(v) for v in calibration.shape[-2:])
    log.info("int8: quantizing the depth net at %dx%d on %d calibration frames", size[1], size[0], len(calibration))
    with torch.inference_mode(False):  # a predictor calibrates inside its predict's inference mode
        model = copy.deepcopy(model).float().to(memory_format=torch.contiguous_format)
        calibration = calibration.detach().float().cpu().clone()
        ranges = conv_input_ranges(model, calibration)
        return CompiledNet(fake_quantized(model, ranges), size, threads)
