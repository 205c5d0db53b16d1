"""Device choice, mixed precision and memory format, one place for both trainers."""
from __future__ import annotations

import contextlib
import os

import torch


def resolve_device(name: str = "auto") -> torch.device:
    """``auto`` -> the local CUDA device when there is one (``LOCAL_RANK`` under torchrun), else CPU."""
    if name == "auto":
        if torch.cuda.is_available():
            return torch.device("cuda", int(os.environ.get("LOCAL_RANK", 0)))
        return torch.device("cpu")
    device = torch.device(name)
    if device.type == "cuda" and not torch.cuda.is_available():
        from depth.errors import InputError

        raise InputError(f"device {name!r} requested but CUDA is not available in this torch build")
    return device


def autocast(device: torch.device, enabled: bool, dtype: torch.dtype | None = None):
    """AMP autocast on CUDA (fp16 by default, bf16 if asked); a no-op context on CPU or when disabled."""
    if not enabled or device.type != "cuda":
        return contextlib.nullcontext()
    return torch.autocast(device_type="cuda", dtype=dtype or torch.float16)


def grad_scaler(device: torch.device, enabled: bool) -> torch.amp.GradScaler:
    """Loss scaler for fp16 AMP; disabled (identity) on CPU."""
    return torch.amp.GradScaler("cuda", enabled=enabled and device.type == "cuda")


def to_memory_format(module_or_tensor, device: torch.device, channels_last: bool):
    """channels_last on CUDA when asked (faster convolutions with AMP); unchanged elsewhere."""
    if channels_last and device.type == "cuda":
        return module_or_tensor.to(memory_format=torch.channels_last)
    return module_or_tensor


def set_cpu_threads(threads: int | None) -> None:
    """Use ``threads`` intra-op threads (None/0: torch's default, one per core)."""
    if threads:
        torch.set_num_threads(int(threads))
