"""Disparity inference from a trained checkpoint (the API the other stages call).

    predictor = DisparityPredictor.from_checkpoint("run/model.pt", device="auto", post_process=True)
    disp = predictor.predict(images)      # images (B, 3, H, W) RGB in [0, 1], any H, W
    # disp: (B, 1, h, w) left-view disparity as a FRACTION OF WIDTH at predictor.input_size = (w, h)
    # pixels at width W' after resizing: disp * W';  depth_m = (fx / W) * baseline_m / disp

Images are resized (bilinear, antialiased) to the network's input size. With ``post_process`` the
batch is run together with its mirror image and blended with Godard's edge ramps (twice the compute).
``precision`` (`advo.depth.engine.precision`; ``auto``: int8 on CPUs with VNNI, AMX or AVX2, else bf16 on CPUs with
AVX512-BF16, fp16 on CUDA) is the autocast of the network; the returned disparity is float32 either way. The
predictor runs a copy of the net with its BatchNorms folded into the convolutions (`advo.depth.networks.fold`: the
same function, fewer memory passes), in bf16 cast to bfloat16 as a whole instead of autocast
(`Precision.inference_copy`: faster on the CPU).

``precision="int8"`` (a CPU with VNNI, AMX-INT8 or AVX2, and openvino; `advo.depth.quantize`) runs the folded net
quantized to int8. It is calibrated on ``calibration`` (N, 3, h, w) frames at the input size when given,
else on the ranges the checkpoint carries (``int8_ranges``, measured on its training frames when it was
exported: `advo.depth.quantize.measured_ranges`), else on the first batch ``predict`` receives (with its
mirror images under ``post_process``), once: the same drive read in the same batches gives the same values.
"""
from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F

from advo.depth.engine.checkpoint import check_finite, load_checkpoint
from advo.depth.engine.config import from_dict
from advo.depth.engine.device import resolve_device
from advo.depth.engine.precision import Precision, resolve_precision
from advo.depth.errors import InputError
from advo.depth.networks.fold import fold_batchnorm
from advo.depth.networks.model import DepthNet, DepthNetConfig, build_model
from advo.depth.postprocess import post_process as blend_with_mirror


class DisparityPredictor:
    """A trained `DepthNet` in eval mode on a device, with its input size."""

    def __init__(self, model: DepthNet, input_size: tuple[int, int], device: str | torch.device = "auto",
                 post_process: bool = True, meta: dict | None = None, precision: str | Precision = "auto",
                 calibration: torch.Tensor | None = None) -> None:
        self.device = resolve_device(device) if isinstance(device, str) else device
        if isinstance(precision, Precision):
            self.precision = precision
        else:
            self.precision = resolve_precision(precision, self.device, inference=True)
        # a folded copy: the caller's model (e.g. one still training) keeps its BatchNorms
        # bf16: the copy runs cast to bf16 as a whole, without autocast (`Precision.inference_copy`)
        self.model = self.precision.inference_copy(fold_batchnorm(model.eval()).to(self.device))
        self.input_size = (int(input_size[0]), int(input_size[1]))
        self.post_process = post_process
        self.meta = dict(meta or {})  # e.g. {"baseline_m": ..., "fx_over_width": ...} of the training rig
        self.config: dict | None = None  # {"model", "train"} configs of the checkpoint (from_checkpoint)
        self.int8 = None  # the quantized net (`advo.depth.quantize.CompiledNet`) of precision int8, once calibrated
        self.int8_ranges: dict | None = None  # the checkpoint's (`from_checkpoint`): what int8 calibrates on first
        if calibration is not None:
            if self.precision.name != "int8":
                raise InputError(f"calibration frames are for precision int8, not {self.precision.name}")
            self.calibrate(calibration)

    def calibrate(self, images: torch.Tensor | dict) -> None:
        """precision int8: quantize the net on ``images`` (N, 3, h, w) in [0, 1] at `input_size`, or on ranges measured
        already (`advo.depth.quantize.measured_ranges` at that size) (inside `advo.depth.quantize.stored_in`: its
        ranges and converted net kept in that store)."""
        from advo.depth.quantize import quantize_depth_net, read_ranges

        width, height = self.input_size
        if isinstance(images, dict):
            try:
                if read_ranges(images)[0] != (height, width):
                    raise ValueError(f"int8 ranges measured at {read_ranges(images)[0]}, the net runs at {(height, width)}")
                self.int8 = quantize_depth_net(self.model, images)
            except ValueError as exc:  # ranges of another net, or not ranges at all
                raise InputError(str(exc).strip().splitlines()[0][:200]) from None
            return
        if images.ndim != 4 or tuple(images.shape[1:]) != (3, height, width):
            raise InputError(f"calibration: expected images (N,3,{height},{width}), got {tuple(images.shape)}")
        self.int8 = quantize_depth_net(self.model, images.float().cpu())

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str | torch.device = "auto", post_process: bool = True,
                        precision: str | Precision = "auto", calibration: torch.Tensor | None = None) -> "DisparityPredictor":
        """Rebuild the network from a "depth" checkpoint alone (full training state or exported model)."""
        return cls.from_state(load_checkpoint(path, kind="depth"), path, device, post_process, precision, calibration)

    @classmethod
    def from_state(cls, state: dict, path: str | Path, device: str | torch.device = "auto", post_process: bool = True,
                   precision: str | Precision = "auto", calibration: torch.Tensor | None = None) -> "DisparityPredictor":
        """`from_checkpoint` of a "depth" checkpoint already loaded (`load_checkpoint`) from ``path`` (named in errors)."""
        try:
            conf = from_dict(DepthNetConfig, state["model_config"], f"{path}: model_config")
            model = build_model(conf, load_encoder_weights=False)
            model.load_state_dict(state["model"])
            check_finite(state["model"], path)
            width, height = state["input_size"]
        except (KeyError, RuntimeError, TypeError, ValueError) as exc:
            if isinstance(exc, InputError):
                raise
            raise InputError(f"{path}: depth checkpoint does not match the network ({str(exc).strip().splitlines()[0][:160]})") from None
        predictor = cls(model, (width, height), device, post_process, state.get("meta"), precision, calibration)
        predictor.config = {"model": state.get("model_config"), "train": state.get("config")}
        ranges = state.get("int8_ranges")  # measured on the training frames when the weights were exported
        if ranges is not None and predictor.precision.name == "int8":
            from advo.depth.quantize import read_ranges

            try:
                size = read_ranges(ranges)[0]
            except ValueError as exc:
                raise InputError(f"{path}: {exc}") from None
            predictor.int8_ranges = ranges if size == (height, width) else None  # another size: calibrated on frames
        return predictor

    def predict(self, images: torch.Tensor) -> torch.Tensor:
        """images: (B, 3, H, W) float RGB in [0, 1] -> (B, 1, h, w) disparity, fraction of width, at input_size."""
        if images.ndim != 4 or images.shape[1] != 3:
            raise ValueError(f"expected images (B,3,H,W), got {tuple(images.shape)}")
        width, height = self.input_size
        with torch.inference_mode():
            x = images.to(self.device, torch.float32, non_blocking=True)
            if tuple(x.shape[-2:]) != (height, width):
                x = F.interpolate(x, size=(height, width), mode="bilinear", align_corners=False, antialias=True)
            if self.post_process:
                x = torch.cat([x, x.flip(-1)], 0)
            if self.precision.name == "int8":
                if self.int8 is None:
                    self.calibrate(self.int8_ranges if self.int8_ranges is not None else x)
                disp = self.int8(x).to(self.device)
            else:
                with self.precision.inference_autocast():
                    disp = self.model(self.precision.inference_input(x))[0][:, 0:1]
            disp = disp.float().contiguous()
            if self.post_process:
                plain, mirrored = disp.chunk(2, 0)
                disp = blend_with_mirror(plain, mirrored)
            return disp
