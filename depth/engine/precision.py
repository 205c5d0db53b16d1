"""The precision policy: which autocast dtype and memory format every net runs with, one place for all.

    precision = resolve_precision("auto", device)          # Precision(name="bf16", device_type="cpu")
    model = precision.to_memory_format(model)
    with precision.autocast():
        out = model(precision.to_memory_format(x))
    loss = criterion(out.float(), target)                     # losses stay float32

Names (the ``--precision`` flag and the ``precision`` config key of every stage):

- ``fp32``: no autocast.
- ``bf16``: bfloat16 autocast. On CPUs with AMX-BF16 or AVX512-BF16 oneDNN runs convolutions and
  matmuls several times faster than fp32 (BENCHMARKS.md); elsewhere torch emulates it (slow).
- ``fp16``: float16 autocast with loss scaling; CUDA only (the CPU has no fast fp16 path).
- ``int8``: inference only (``resolve_precision(..., inference=True)``; the depth net's
  `advo.depth.inference.DisparityPredictor`): post-training static quantization run by OpenVINO
  (`advo.depth.quantize`). Needs a CPU with int8 dot products (AVX512-VNNI, AVX-VNNI or AMX-INT8) or
  AVX2's multiply-add of int8 pairs, and the openvino package; refused with a one-line InputError elsewhere.
- ``auto``: CUDA -> fp16 AMP (what advo always did on GPUs); for the depth net's inference, a CPU that
  runs int8 -> int8 (several times bf16's speed with VNNI, over twice fp32's on AVX2 alone, at the same
  depth error: BENCHMARKS.md); a CPU whose flags include ``amx_bf16`` or ``avx512_bf16`` -> bf16; any
  other CPU -> fp32.

Master weights, optimiser state and losses stay float32 whatever the precision: autocast only
changes the dtype of the ops inside it. channels_last (NHWC) is used for every precision unless the
caller turns it off: on CUDA as before, and on the CPU oneDNN's convolutions are mostly faster in it,
in bf16 and in fp32 alike (BENCHMARKS.md).
"""
from __future__ import annotations

import contextlib
import importlib.util
import logging
from dataclasses import dataclass
from pathlib import Path

import torch

from advo.depth.errors import InputError

log = logging.getLogger(__name__)

PRECISIONS = ("auto", "fp32", "bf16", "fp16")   # every net, training and inference
INFERENCE_PRECISIONS = PRECISIONS + ("int8",)     # the depth net's inference also takes int8
RESOLVED = ("fp32", "bf16", "fp16", "int8")
CPU_BF16_FLAGS = ("amx_bf16", "avx512_bf16")
# int8 runs natively with int8 dot products, or with AVX2's multiply-add of int8 pairs (half VNNI's rate)
CPU_INT8_FLAGS = ("avx512_vnni", "avx_vnni", "amx_int8", "avx2")
AUTO_INT8 = True  # auto's first choice for the depth net's inference where int8 runs (the tests pin it off)
_DTYPES = {"fp32": None, "bf16": torch.bfloat16, "fp16": torch.float16, "int8": None}


@dataclass(frozen=True)
class Precision:
    """A resolved precision on one device type: ``name`` in `RESOLVED`. int8 is inference only: the depth
    predictor runs its net through `advo.depth.quantize`; autocast and memory format behave as fp32."""

    name: str = "fp32"
    device_type: str = "cpu"
    channels_last: bool = True  # NHWC memory format for the nets and their 4-D inputs

    def __post_init__(self) -> None:
        if self.name not in RESOLVED:
            raise InputError(f"precision {self.name!r} is not resolved (one of {', '.join(RESOLVED)})")

    @property
    def autocast_dtype(self) -> torch.dtype | None:
        """The autocast dtype, None for fp32."""
        return _DTYPES[self.name]

    @property
    def grad_scaling(self) -> bool:
        """fp16 needs loss scaling (its 5-bit exponent underflows small gradients); bf16 does not."""
        return self.name == "fp16" and self.device_type == "cuda"

    @property
    def uses_channels_last(self) -> bool:
        return self.channels_last

    def autocast(self):
        """``torch.autocast`` for this precision; a no-op context for fp32."""
        if self.autocast_dtype is None:
            return contextlib.nullcontext()
        return torch.autocast(device_type=self.device_type, dtype=self.autocast_dtype)

    def to_memory_format(self, module_or_tensor):
        """channels_last when the policy uses it (see the module docstring); unchanged otherwise. 4-D tensors only."""
        if not self.uses_channels_last:
            return module_or_tensor
        if isinstance(module_or_tensor, torch.Tensor) and module_or_tensor.ndim != 4:
            return module_or_tensor
        return module_or_tensor.to(memory_format=torch.channels_last)

    @property
    def inference_dtype(self) -> torch.dtype | None:
        """The dtype an inference-only copy of a net may be cast to as a whole (weights and activations),
        or None where inference keeps autocast: bf16 only. bf16 has float32's exponent range, so the
        whole-net cast cannot overflow; and on the CPU it skips autocast's per-call cast of every weight
        and its float32 fallbacks. fp16 keeps autocast
        (its 5-bit exponent needs autocast's float32 ops)."""
        return torch.bfloat16 if self.name == "bf16" else None

    def inference_copy(self, model: torch.nn.Module) -> torch.nn.Module:
        """``model`` in this precision's inference form: channels_last where used, cast to
        `inference_dtype` where there is one. Casting copies nothing when the dtype already holds, so
        callers pass a copy they own (the folded net of a predictor)."""
        model = self.to_memory_format(model)
        return model.to(self.inference_dtype) if self.inference_dtype is not None else model

    def inference_input(self, x: torch.Tensor) -> torch.Tensor:
        """A float input for a net made by `inference_copy`: its dtype and memory format."""
        x = self.to_memory_format(x)
        return x.to(self.inference_dtype) if self.inference_dtype is not None else x

    def inference_autocast(self):
        """The autocast around a net made by `inference_copy`: none when it runs in `inference_dtype`."""
        return contextlib.nullcontext() if self.inference_dtype is not None else self.autocast()

    def grad_scaler(self) -> torch.amp.GradScaler:
        """Loss scaler: active for fp16 on CUDA, the identity otherwise."""
        return torch.amp.GradScaler("cuda", enabled=self.grad_scaling)


def cpu_flags(cpuinfo: str | Path = "/proc/cpuinfo") -> set[str]:
    """The CPU feature flags of the first ``flags`` line of ``cpuinfo`` (empty set when unreadable)."""
    try:
        text = Path(cpuinfo).read_text()
    except OSError:
        return set()
    for line in text.splitlines():
        key, sep, value = line.partition(":")
        if sep and key.strip() in ("flags", "Features"):
            return set(value.split())
    return set()


def cpu_has_fast_bf16(flags: set[str] | None = None) -> bool:
    """True when the CPU reports AMX-BF16 or AVX512-BF16 (``flags`` default: this machine's) and
    torch's oneDNN backend is there to use them."""
    flags = cpu_flags() if flags is None else set(flags)
    return bool(flags & set(CPU_BF16_FLAGS)) and torch.backends.mkldnn.is_available()


def has_fast_bf16(device: torch.device | str, flags: set[str] | None = None) -> bool:
    """Whether bf16 runs natively on ``device``: a CUDA GPU that supports it, or a CPU with AMX-BF16 or
    AVX512-BF16 (``flags`` as in `cpu_has_fast_bf16`); elsewhere torch emulates it."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    return device.type == "cpu" and cpu_has_fast_bf16(flags)


def int8_unavailable(device: torch.device | str, flags: set[str] | None = None) -> str | None:
    """None when int8 inference runs natively on ``device``; else why not (one line): not a CPU, a CPU
    without int8 arithmetic (`CPU_INT8_FLAGS`; ``flags`` default: this machine's), or no openvino package."""
    device = torch.device(device)
    if device.type != "cpu":
        return f"runs on the CPU only (this device is {device.type})"
    flags = cpu_flags() if flags is None else set(flags)
    if not flags & set(CPU_INT8_FLAGS):
        return "this CPU has no int8 arithmetic (AVX512-VNNI, AVX-VNNI, AMX-INT8 or AVX2)"
    if importlib.util.find_spec("openvino") is None:
        return "needs the openvino package (pip install openvino; advo installs it)"
    return None


def resolve_precision(name: str, device: torch.device | str, channels_last: bool = True,
                      flags: set[str] | None = None, inference: bool = False) -> Precision:
    """``name`` in `PRECISIONS` on ``device`` -> a `Precision`; InputError for a choice the device cannot run.

    ``flags``: the CPU flags to decide ``auto`` by (default: read from /proc/cpuinfo). ``inference``: the
    caller only infers with the depth net, so ``int8`` is a choice too (`INFERENCE_PRECISIONS`), and ``auto``'s
    first choice on a CPU that runs it (`int8_unavailable`).
    """
    device = torch.device(device)
    names = INFERENCE_PRECISIONS if inference else PRECISIONS
    if name == "int8" and not inference:
        raise InputError("precision int8 is for depth inference only; training takes auto, fp32, bf16 or fp16")
    if name not in names:
        raise InputError(f"precision {name!r}: choose one of {', '.join(names)}")
    if name == "int8":
        reason = int8_unavailable(device, flags)
        if reason is not None:
            raise InputError(f"precision int8: {reason}; use bf16 or fp32")
    if name == "auto":
        if device.type == "cuda":
            name = "fp16"
        elif inference and AUTO_INT8 and int8_unavailable(device, flags) is None:
            name = "int8"
        elif has_fast_bf16(device, flags):  # a CPU here: CUDA took fp16 above
            name = "bf16"
        else:
            name = "fp32"
    if name == "fp16" and device.type != "cuda":
        raise InputError(f"precision fp16 needs a CUDA device (this one is {device.type}); use bf16 or fp32")
    if name == "bf16" and device.type == "cuda" and not has_fast_bf16(device):
        raise InputError("precision bf16: this GPU does not support bfloat16; use fp16 or fp32")
    if name == "bf16" and device.type == "cpu" and not has_fast_bf16(device, flags):
        log.warning("precision bf16 on a CPU without AMX-BF16/AVX512-BF16: emulated, likely slower than fp32")
    return Precision(name, device.type, channels_last)
