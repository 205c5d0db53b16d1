"""Int8 inference of a depth net: post-training static quantization, run by OpenVINO.

    net = quantize_depth_net(model, calibration)      # model: an eval DepthNet (BatchNorms folded or not)
    disp = net(images)                                 # (B, 3, H, W) float in [0, 1] -> (B, 1, H, W) float32

``calibration``: float (N, 3, H, W) RGB in [0, 1] at the size the net will run at (the size is fixed by
it), or the ranges `measured_ranges` took on such frames earlier (a checkpoint's ``int8_ranges``, measured on
its training frames: no calibration pass at run time). The steps, each a function:

1. `conv_input_ranges`: the (min, max) of every convolution's input over ``calibration`` (min-max);
2. `fake_quantized`: a copy of the net whose convolutions read their input rounded to 256 levels of that
   range (uint8, per tensor, asymmetric: ELU outputs dip below 0) and their weights to 255 levels per
   output channel (int8, symmetric): the int8 net as a torch reference (float arithmetic, same values);
3. `convert_template`: that net converted by OpenVINO (traced: the costly step) with a placeholder range per
   convolution, which `set_ranges` then replaces by the calibrated ones (the constants of its FakeQuantize
   nodes), so one conversion serves every calibration; the same values as converting the calibrated net;
4. `CompiledNet`: the converted net compiled for the CPU, whose plugin runs the quantize-conv pairs as int8
   convolutions (VNNI's or AMX's int8 dot products) with the ops between them fused (its int32 sums and
   requantization are not the reference's float ones: the values agree closely, not bitwise).

``store`` (optional, `Store`; inside ``with stored_in(store):`` for every quantization, also those a predictor
makes on its first batch): where the ranges and the converted template are kept between runs, each under the
identity of what made it (`quantize_depth_net`); the file handling is the caller's.

The net computes only what inference reads, the left-view disparity at scale 0 (`LeftDisparity`).
"""
from __future__ import annotations

import contextlib
import contextvars
import copy
import hashlib
import json
import logging
import tempfile
import warnings
from pathlib import Path
from typing import Protocol

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

log = logging.getLogger(__name__)

LEVELS = 255  # uint8 activations: 0..255; int8 weights: -127..127 (symmetric, zero point 0)
# Part of every stored entry's identity: bump it when what a range or a template means changes.
QUANTIZER_VERSION = 2
_FQ_PREFIX = "__module.net."  # OpenVINO names a traced FakeQuantize after the module path under LeftDisparity


class Store(Protocol):
    """Bytes kept between runs (`advo.pipeline.cache.int8_store.Int8Store`): ``load`` gives None for an entry that
    is missing or not of ``identity`` (a JSON-able dict); ``save`` replaces the entry ``name``."""

    def load(self, name: str, identity: dict) -> bytes | None: ...

    def save(self, name: str, identity: dict, data: bytes) -> None: ...


_STORE: contextvars.ContextVar = contextvars.ContextVar("advo_int8_store", default=None)


@contextlib.contextmanager
def stored_in(store: Store | None):
    """Quantizations inside the block without a ``store`` of their own use ``store`` (None: none)."""
    token = _STORE.set(store)
    try:
        yield store
    finally:
        _STORE.reset(token)


class LeftDisparity(nn.Module):
    """A `DepthNet` reduced to what inference reads: (B, 3, H, W) -> (B, 1, H, W) left disparity at scale 0."""

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return self.net(image)[0][:, 0:1]


def conv_input_ranges(model: nn.Module, calibration: torch.Tensor, batch: int = 32) -> dict[str, tuple[float, float]]:
    """Module name -> (min, max) of the input of each ``nn.Conv2d`` of ``model`` over ``calibration`` (N, 3, H, W).
    ``batch``: frames per forward pass (small batches cost the CPU several times more per frame)."""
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


def fake_quant_bounds(lo: float, hi: float) -> tuple[np.float32, np.float32]:
    """The (low, high) float32 bounds of OpenVINO's FakeQuantize for the levels of [lo, hi], computed as its
    PyTorch frontend computes them from (scale, zero point): in float32, so a patched range is bit-equal."""
    scale, zero = activation_qparams(lo, hi)
    s, z = np.float32(scale), np.float32(zero)
    return (np.float32(0) - z) * s, (np.float32(LEVELS) - z) * s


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


def convert(model: nn.Module, size: tuple[int, int]):
    """``model`` (a `DepthNet`, fake-quantized or float) as an OpenVINO model of `LeftDisparity` at ``size``
    (H, W), any batch (traced)."""
    import openvino as ov

    net = LeftDisparity(model).eval().float().to(memory_format=torch.contiguous_format)
    with torch.inference_mode(False), torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the tracer's notes on the net's shape checks
        converted = ov.convert_model(net, example_input=torch.zeros(1, 3, *size))
    converted.reshape([-1, 3, *size])
    return converted


def convert_template(model: nn.Module, size: tuple[int, int]):
    """`convert` of ``model`` fake-quantized on placeholder ranges: every convolution a range of its own (so that
    OpenVINO merges none of their FakeQuantize nodes), for `set_ranges` to fill."""
    names = [name for name, m in model.named_modules() if isinstance(m, nn.Conv2d)]
    return convert(fake_quantized(model, {name: (0.0, float(k + 1)) for k, name in enumerate(names)}), size)


def set_ranges(converted, ranges: dict[str, tuple[float, float]]) -> None:
    """Write ``ranges`` into the FakeQuantize nodes of ``converted`` (a `convert_template`), in place; ValueError
    when its nodes and the ranges do not name the same convolutions (a template of another net)."""
    import openvino as ov

    nodes = {op.get_friendly_name().split("/")[0].removeprefix(_FQ_PREFIX): op
             for op in converted.get_ordered_ops() if op.get_type_name() == "FakeQuantize"}
    if set(nodes) != set(ranges):
        other = sorted(set(nodes) ^ set(ranges))
        raise ValueError(f"int8 template: its FakeQuantize nodes and the ranges differ ({', '.join(other[:4])})")
    for name, op in nodes.items():
        low, high = fake_quant_bounds(*ranges[name])
        for port, value in ((1, low), (2, high), (3, low), (4, high)):  # input then output bounds
            shape = list(op.input(port).get_source_output().get_node().get_output_shape(0))
            op.input(port).replace_source_output(ov.op.Constant(np.full(shape, value, np.float32)).output(0))


def model_bytes(converted) -> bytes:
    """An OpenVINO model as bytes for `model_from_bytes`: its IR (XML, then weights; float32 kept)."""
    import openvino as ov

    with tempfile.TemporaryDirectory() as tmp:
        xml = Path(tmp) / "net.xml"
        ov.save_model(converted, xml, compress_to_fp16=False)
        graph, weights = xml.read_bytes(), xml.with_suffix(".bin").read_bytes()
    return len(graph).to_bytes(8, "little") + graph + weights


def model_from_bytes(data: bytes):
    """The OpenVINO model of `model_bytes`; ValueError or RuntimeError for other bytes."""
    import openvino as ov

    n = int.from_bytes(data[:8], "little")
    if len(data) < 8 + n:
        raise ValueError(f"an int8 model of {len(data)} bytes, its graph alone says {n}")
    # Read from files into memory the model owns: OpenVINO documents that a model read from a weights Tensor keeps
    # pointing into that tensor's buffer, which Python would free on return.
    core = ov.Core()
    core.set_property({"ENABLE_MMAP": False})
    with tempfile.TemporaryDirectory() as tmp:
        xml = Path(tmp) / "net.xml"
        xml.write_bytes(data[8:8 + n])
        xml.with_suffix(".bin").write_bytes(data[8 + n:])
        return core.read_model(str(xml))


def tensor_sha256(*tensors: torch.Tensor) -> str:
    """sha256 of tensors' shapes, dtypes and bytes (CPU, contiguous): a name for what they hold."""
    digest = hashlib.sha256()
    for t in tensors:
        t = t.detach().cpu().contiguous()
        digest.update(f"{t.dtype}{tuple(t.shape)};".encode())
        digest.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return digest.hexdigest()


def weights_sha256(model: nn.Module) -> str:
    """sha256 of a net's parameters and buffers, by name: the weights the quantizer reads (after any folding)."""
    digest = hashlib.sha256()
    for name, t in sorted(model.state_dict().items()):
        digest.update(name.encode() + b";" + tensor_sha256(t).encode())
    return digest.hexdigest()


class CompiledNet:
    """An OpenVINO model (of `convert`) compiled for the CPU: ``net(x (B, 3, H, W) float) -> (B, 1, H, W)
    float32``, at ``size`` (H, W) only, any batch. ``threads``: its intra-op threads; None: torch's count at each
    call, compiled once per count met (a net that shares the cores with a worker gets them all back when the worker
    ends; the outputs do not depend on the count). ``provenance``: what made it (`quantize_depth_net`), or {}."""

    def __init__(self, converted, size: tuple[int, int], threads: int | None = None) -> None:
        self.size = tuple(int(v) for v in size)
        self.provenance: dict = {}
        self.threads = None if threads is None else int(threads)
        # a private copy: the caller may patch its template's ranges (`set_ranges`) for another net later
        self._converted = converted.clone() if self.threads is None else converted
        self._compiled: dict[int, object] = {}
        self._compile(self.threads or torch.get_num_threads())

    def _compile(self, threads: int):
        if threads not in self._compiled:
            import openvino as ov

            # f32: the ops between the int8 convolutions in float32 (the CPU plugin's default on bf16 CPUs is bf16)
            config = {"INFERENCE_NUM_THREADS": int(threads), "INFERENCE_PRECISION_HINT": "f32"}
            self._compiled[threads] = ov.Core().compile_model(self._converted, "CPU", config)
        return self._compiled[threads]

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        if x.ndim != 4 or x.shape[1] != 3 or tuple(x.shape[-2:]) != self.size:
            raise ValueError(f"CompiledNet: expected images (B,3,{self.size[0]},{self.size[1]}), got {tuple(x.shape)}")
        array = np.ascontiguousarray(x.detach().float().cpu().numpy())
        compiled = self._compile(self.threads or torch.get_num_threads())
        return torch.from_numpy(np.array(compiled(array)[0], dtype=np.float32))


def _stored_ranges(store: Store | None, name: str, identity: dict, compute) -> dict[str, tuple[float, float]]:
    data = store.load(name, identity) if store is not None else None
    if data is not None:
        try:
            return {k: (float(lo), float(hi)) for k, (lo, hi) in json.loads(data)["ranges"].items()}
        except (ValueError, TypeError, KeyError, AttributeError) as exc:
            log.warning("int8: stored ranges %s unreadable (%s); calibrating again", name, exc)
    ranges = compute()
    if store is not None:
        store.save(name, identity, json.dumps({"ranges": ranges}).encode())
    return ranges


def _stored_template(store: Store | None, name: str, identity: dict, ranges: dict, build):
    data = store.load(name, identity) if store is not None else None
    if data is not None:
        try:
            template = model_from_bytes(data)
            set_ranges(template, ranges)
            return template
        except (ValueError, RuntimeError) as exc:
            why = str(exc).strip().splitlines()[0][:120] if str(exc).strip() else type(exc).__name__
            log.warning("int8: stored net %s unusable (%s); converting again", name, why)
    template = build()
    if store is not None:
        store.save(name, identity, model_bytes(template))
    set_ranges(template, ranges)
    return template


def _calibration_frames(calibration: torch.Tensor) -> torch.Tensor:
    """``calibration`` (N, 3, H, W), N >= 1, as contiguous float32 on the CPU; ValueError for another shape."""
    if calibration.ndim != 4 or calibration.shape[1] != 3 or len(calibration) < 1:
        raise ValueError(f"calibration: expected images (N,3,H,W) with N >= 1, got {tuple(calibration.shape)}")
    return calibration.detach().float().cpu().contiguous()


def _float_copy(model: nn.Module) -> nn.Module:
    """A float32, NCHW copy of ``model`` (call outside inference mode): the net the quantizer reads."""
    return copy.deepcopy(model).eval().float().to(memory_format=torch.contiguous_format)


def measured_ranges(model: nn.Module, calibration: torch.Tensor) -> dict:
    """The ranges `quantize_depth_net` calibrates ``model`` (a `DepthNet`, eval) to on ``calibration`` (N, 3, H, W)
    RGB in [0, 1], in the form a checkpoint keeps them (its ``int8_ranges``, which `quantize_depth_net` takes in place
    of frames): {"input_size": [H, W], "frames": N, "calibration_sha256", "ranges": {convolution: [min, max]}}."""
    calibration = _calibration_frames(calibration)
    with torch.inference_mode(False):
        ranges = conv_input_ranges(_float_copy(model), calibration)
    return {"input_size": [int(v) for v in calibration.shape[-2:]], "frames": len(calibration),
            "calibration_sha256": tensor_sha256(calibration), "ranges": {k: [lo, hi] for k, (lo, hi) in ranges.items()}}


def read_ranges(measured: dict) -> tuple[tuple[int, int], dict[str, tuple[float, float]]]:
    """`measured_ranges`' dict -> ((H, W), {convolution: (min, max)}); ValueError when it is not one."""
    try:
        size = tuple(int(v) for v in measured["input_size"])
        ranges = {str(k): (float(lo), float(hi)) for k, (lo, hi) in measured["ranges"].items()}
        int(measured["frames"]), str(measured["calibration_sha256"])
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise ValueError(f"int8 ranges: not a measured_ranges dict ({exc})") from None
    if len(size) != 2 or min(size) < 1 or not ranges or not all(np.isfinite([lo, hi]).all() and lo <= hi
                                                                for lo, hi in ranges.values()):
        raise ValueError("int8 ranges: an input size of two positive sides and finite (min <= max) ranges expected")
    return size, ranges


def quantize_depth_net(model: nn.Module, calibration: torch.Tensor | dict, threads: int | None = None,
                       store: Store | None = None) -> CompiledNet:
    """``model`` (a `DepthNet`, eval) quantized to int8 on ``calibration`` (N, 3, H, W) RGB in [0, 1], or on ranges
    measured already (`measured_ranges`: a checkpoint's, from its training frames); see the module docstring. The net
    runs at the calibration's (H, W). With ``store``: the ranges are kept under the weights' and the calibration
    frames' sha256 (and torch's version), the converted template under the weights' sha256, the input size and
    OpenVINO's version; both under `QUANTIZER_VERSION`. None: `stored_in`'s, if any."""
    measured = calibration if isinstance(calibration, dict) else None
    if measured is None:
        calibration = _calibration_frames(calibration)
    if model.training:
        raise ValueError("quantize_depth_net: the model must be in eval mode")
    import openvino as ov

    store = store if store is not None else _STORE.get()
    with torch.inference_mode(False):  # a predictor calibrates inside its predict's inference mode
        model = _float_copy(model)
        weights = weights_sha256(model)
        base = {"quantizer": QUANTIZER_VERSION, "weights_sha256": weights}
        if measured is not None:
            size, ranges = read_ranges(measured)
            frames, count = measured["calibration_sha256"], int(measured["frames"])
        else:
            size, count = tuple(int(v) for v in calibration.shape[-2:]), len(calibration)
            frames = tensor_sha256(calibration)

            def calibrate():
                log.info("int8: calibrating the depth net at %dx%d on %d frames", size[1], size[0], len(calibration))
                return conv_input_ranges(model, calibration)

            ranges = _stored_ranges(store, f"ranges-{weights[:12]}-cal{frames[:12]}-q{QUANTIZER_VERSION}",
                                    {**base, "calibration_sha256": frames, "calibration_shape": list(calibration.shape),
                                     "torch": torch.__version__}, calibrate)

        def build():
            log.info("int8: converting the depth net at %dx%d (OpenVINO %s)", size[1], size[0], ov.__version__)
            return convert_template(model, size)

        release = ov.__version__.split("-")[0]  # in the name; the full string, with its build, in the identity
        name = f"net-{weights[:12]}-{size[1]}x{size[0]}-q{QUANTIZER_VERSION}-ov{release}"
        identity = {**base, "input_size": [size[1], size[0]], "openvino": ov.__version__}
        template = _stored_template(store, name, identity, ranges, build)
    net = CompiledNet(template, size, threads)
    net.provenance = {**base, "calibration_sha256": frames, "calibration_frames": count,
                      "calibrated_on": "the checkpoint's ranges" if measured is not None else "the input's frames",
                      "openvino": ov.__version__}
    return net
