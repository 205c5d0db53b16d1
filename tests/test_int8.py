"""Int8 inference of the depth net (`advo.depth.quantize`, ``precision="int8"``): agreement with fp32,
the precision in the cache's identity, and one-line refusals where int8 cannot run."""
import json

import numpy as np
import pytest
import torch

from _synth_short import SEQ, synth_short
from advo.depth.engine.precision import INFERENCE_PRECISIONS, Precision, int8_unavailable, resolve_precision
from advo.depth.errors import InputError
from advo.depth.inference import DisparityPredictor
from advo.depth.networks import DepthNet, DepthNetConfig
from advo.depth.quantize import FakeQuantConv, activation_qparams, conv_input_ranges, fake_quantized

CPU = torch.device("cpu")
VNNI = {"fpu", "avx2", "avx512f", "avx512_vnni"}
PLAIN = {"fpu", "sse2", "sse4_2"}  # no AVX2: no int8 path
AVX2 = {"fpu", "sse2", "avx", "avx2", "fma"}  # int8 through AVX2's multiply-add pairs
INT8 = Precision("int8", "cpu")  # built directly: the agreement tests run on any CPU OpenVINO runs on


@pytest.fixture(scope="module")
def synth_root(tmp_path_factory):
    return synth_short(tmp_path_factory)


def _frames(root) -> torch.Tensor:
    from advo.pipeline.data.kitti import open_sequence

    seq = open_sequence(root, SEQ)
    return torch.from_numpy(np.stack([seq.image(i) for i in range(len(seq))])).permute(0, 3, 1, 2).float() / 255


@pytest.fixture(scope="module")
def shipped_pair(synth_root):
    """fp32 and int8 predictors of the shipped net; int8 calibrated on the first half of the frames."""
    pytest.importorskip("openvino")
    from advo.pipeline.weights import shipped

    frames = _frames(synth_root)
    fp32 = DisparityPredictor.from_checkpoint(shipped("depth.pt"), "cpu", post_process=False, precision="fp32")
    int8 = DisparityPredictor.from_checkpoint(shipped("depth.pt"), "cpu", post_process=False, precision=INT8,
                                              calibration=frames[:6])
    return fp32, int8, frames


def test_int8_disparity_agrees_with_fp32_on_frames_it_was_not_calibrated_on(shipped_pair):
    """Median relative difference under 2 %, 95th percentile under 6 % (per-tensor uint8 activations: 1/255 of
    each tensor's range per rounding). Measured here 0.74 % / 2.4 % (calibrated on 6 frames of this drive),
    and 0.8 % / 3 % on a validation drive calibrated on 32 training-like frames (tools/bench_int8.py)."""
    fp32, int8, frames = shipped_pair
    a, b = fp32.predict(frames[6:]), int8.predict(frames[6:])
    assert b.dtype == torch.float32 and b.shape == a.shape == (6, 1, 96, 320) and torch.isfinite(b).all()
    assert not torch.equal(a, b)  # int8 really ran
    rel = ((b - a).abs() / a).flatten()
    assert float(rel.median()) < 0.02 and float(rel.quantile(0.95)) < 0.06, (float(rel.median()), float(rel.quantile(0.95)))


def test_int8_resizes_like_fp32_and_calibrates_once(shipped_pair):
    fp32, int8, frames = shipped_pair
    net = int8.int8
    big = torch.nn.functional.interpolate(frames[6:8], size=(192, 640), mode="bilinear", align_corners=False)
    out = int8.predict(big)
    assert out.shape == (2, 1, 96, 320) and int8.int8 is net  # resized to the input size, no recalibration
    with pytest.raises(ValueError, match=r"expected images \(B,3,96,320\)"):
        net(frames[:1, :, :48])


def test_int8_without_calibration_frames_calibrates_on_its_first_batch_once():
    """Post-processing on: the first batch and its mirrors are the calibration; later batches reuse it, so the
    same batch again gives the same values."""
    pytest.importorskip("openvino")
    torch.manual_seed(0)
    net = DepthNet(DepthNetConfig(encoder="lite")).eval()
    frames = torch.rand(2, 3, 32, 64)
    p = DisparityPredictor(net, (64, 32), "cpu", post_process=True, precision=INT8)
    assert p.int8 is None
    first = p.predict(frames)
    compiled = p.int8
    assert compiled is not None and first.shape == (2, 1, 32, 64) and torch.isfinite(first).all()
    assert torch.equal(p.predict(frames), first) and p.int8 is compiled


def _tiny(seed: int = 0):
    torch.manual_seed(seed)
    return DepthNet(DepthNetConfig(encoder="lite")).eval()


def test_ranges_measured_earlier_quantize_as_the_frames_they_were_measured_on():
    """`measured_ranges` of frames, kept (as JSON-able data, a checkpoint's ``int8_ranges``) and handed to the
    quantizer in place of the frames, give the same int8 net: bit-equal outputs, no calibration pass. Ranges that
    are not ranges are refused."""
    pytest.importorskip("openvino")
    from advo.depth.quantize import measured_ranges, quantize_depth_net, read_ranges

    p = DisparityPredictor(_tiny(), (64, 32), "cpu", post_process=False, precision=INT8)
    frames, x = torch.rand(4, 3, 32, 64), torch.rand(2, 3, 32, 64)
    measured = json.loads(json.dumps(measured_ranges(p.model, frames)))  # as a checkpoint keeps it
    assert measured["input_size"] == [32, 64] and measured["frames"] == 4 and len(measured["ranges"]) > 5
    on_frames, on_ranges = quantize_depth_net(p.model, frames), quantize_depth_net(p.model, measured)
    assert torch.equal(on_frames(x), on_ranges(x))
    assert on_ranges.provenance["calibrated_on"] == "the checkpoint's ranges"
    assert on_frames.provenance["calibration_sha256"] == on_ranges.provenance["calibration_sha256"]
    other = quantize_depth_net(p.model, torch.rand(4, 3, 32, 64) * 0.5)
    assert not torch.equal(other(x), on_ranges(x))  # other frames, other ranges: the ranges really were used
    name = next(iter(measured["ranges"]))
    for broken in ({**measured, "ranges": {**measured["ranges"], name: [1.0, 0.0]}},
                   {**measured, "ranges": {**measured["ranges"], name: [0.0, float("nan")]}},
                   {k: v for k, v in measured.items() if k != "input_size"}, {**measured, "ranges": {}}):
        with pytest.raises(ValueError, match="int8 ranges"):
            read_ranges(broken)


def test_a_checkpoint_with_int8_ranges_is_quantized_on_them_not_on_the_input(tmp_path, monkeypatch):
    """A depth checkpoint carrying ``int8_ranges`` (measured on its training frames at export) is quantized on them:
    the values of those ranges whatever the input, and the cache's calibration pass is skipped (the manifest says what
    calibrated the net). Ranges of another size are left for the input's frames; ranges of another net are one line."""
    pytest.importorskip("openvino")
    from advo.depth.engine.checkpoint import save_checkpoint
    from advo.depth.engine.config import to_dict
    from advo.depth.quantize import measured_ranges, quantize_depth_net

    monkeypatch.setenv("ADVO_CACHE_DIR", str(tmp_path / "user-cache"))
    net, training = _tiny(), torch.rand(4, 3, 32, 64)
    folded = DisparityPredictor(net, (64, 32), "cpu", post_process=False, precision="fp32").model
    measured = measured_ranges(folded, training)

    def ckpt(name, ranges):
        state = {"kind": "depth", "model_config": to_dict(DepthNetConfig(encoder="lite")), "input_size": [64, 32],
                 "model": net.state_dict(), **({"int8_ranges": ranges} if ranges else {})}
        return save_checkpoint(tmp_path / name, state)

    p = DisparityPredictor.from_checkpoint(ckpt("ranged.pt", measured), "cpu", post_process=False, precision=INT8)
    assert p.int8_ranges == measured
    drive = torch.rand(3, 3, 32, 64) * 0.3  # unlike the training frames: its own calibration would differ
    want = quantize_depth_net(folded, training)(drive)
    assert torch.equal(p.predict(drive), want)
    assert DisparityPredictor.from_checkpoint(ckpt("ranged.pt", measured), "cpu", post_process=False,
                                              precision="fp32").int8_ranges is None
    resized = {**measured, "input_size": [64, 128]}
    assert DisparityPredictor.from_checkpoint(ckpt("other-size.pt", resized), "cpu", post_process=False,
                                              precision=INT8).int8_ranges is None
    foreign = {**measured, "ranges": {"net.elsewhere": [0.0, 1.0]}}
    q = DisparityPredictor.from_checkpoint(ckpt("foreign.pt", foreign), "cpu", post_process=False, precision=INT8)
    with pytest.raises(InputError) as err:
        q.predict(drive)
    assert "\n" not in str(err.value) and "ranges differ" in str(err.value)

    from advo.pipeline.cache.calibration import calibrate_int8

    r = DisparityPredictor.from_checkpoint(ckpt("ranged.pt", measured), "cpu", post_process=False, precision=INT8)
    calibrate_int8(r, sequences=[], cams=(2,), input_size=(64, 32))  # no frame read: there are none to read
    assert r.int8.provenance["calibrated_on"] == "the checkpoint's ranges" and torch.equal(r.predict(drive), want)
    from advo.pipeline.cache.calibration import quantize_on_checkpoint_ranges

    ranged = DisparityPredictor.from_checkpoint(ckpt("ranged.pt", measured), "cpu", post_process=False, precision=INT8)
    plain = DisparityPredictor.from_checkpoint(ckpt("plain.pt", None), "cpu", post_process=False, precision=INT8)
    quantize_on_checkpoint_ranges(ranged)
    quantize_on_checkpoint_ranges(plain)  # no ranges: left to calibrate on its first batch
    assert ranged.int8 is not None and plain.int8 is None and torch.equal(ranged.predict(drive), want)
    assert sorted(p.name.split("-")[0] for p in (tmp_path / "user-cache" / "int8").iterdir()) == ["net"]


def test_activation_levels_are_hand_worked():
    assert activation_qparams(0.0, 2.55) == pytest.approx((0.01, 0))  # ReLU output: zero point 0
    scale, zero = activation_qparams(-1.0, 1.55)  # ELU output dips to -1
    assert scale == pytest.approx(0.01) and zero == 100
    assert activation_qparams(0.5, 2.55)[1] == 0  # a range is widened to hold 0, so 0 stays exact


def test_fake_quantized_conv_rounds_inputs_to_the_levels_and_keeps_weights_on_their_grid():
    conv = torch.nn.Conv2d(1, 2, 1, bias=False)
    with torch.no_grad():
        conv.weight[:] = torch.tensor([1.0, -0.5]).view(2, 1, 1, 1)  # exactly on each channel's int8 grid
    model = torch.nn.Sequential(conv)
    x = torch.tensor([0.0, 0.004, 0.006, 1.0, 2.0, 2.6]).view(1, 1, 1, 6)
    ranges = conv_input_ranges(model, x)
    assert ranges.keys() == {"0"} and ranges["0"] == pytest.approx((0.0, 2.6))
    q = fake_quantized(model, {"0": (0.0, 2.55)})
    assert isinstance(q[0], FakeQuantConv) and model[0] is conv  # a copy
    out = q(x)
    # levels of 0.01: 0.004 -> 0, 0.006 -> 0.01, 2.6 clipped to 2.55; channel 1 is -0.5 times channel 0
    np.testing.assert_allclose(out[0, 0, 0].detach().numpy(), [0.0, 0.0, 0.01, 1.0, 2.0, 2.55], atol=1e-6)
    np.testing.assert_allclose(out[0, 1, 0].detach().numpy(), -0.5 * out[0, 0, 0].detach().numpy(), atol=1e-6)


def test_int8_is_refused_in_one_line_where_it_cannot_run(monkeypatch):
    def refused(match, *args, **kwargs):
        with pytest.raises(InputError, match=match) as err:
            resolve_precision(*args, **kwargs)
        assert "\n" not in str(err.value) and "int8" in str(err.value)

    import importlib.util

    real = importlib.util.find_spec
    with monkeypatch.context() as m:  # as where openvino is installed, whether or not it is here
        m.setattr(importlib.util, "find_spec", lambda name, *a: object() if name == "openvino" else real(name, *a))
        assert resolve_precision("int8", CPU, flags=VNNI, inference=True).name == "int8"
        refused("no int8 arithmetic", "int8", CPU, flags=PLAIN, inference=True)
        assert resolve_precision("int8", CPU, flags=AVX2, inference=True).name == "int8"
        refused("CPU only", "int8", torch.device("cuda"), inference=True)
        refused("inference only", "int8", CPU, flags=VNNI)  # training configs resolve without inference=True
        assert int8_unavailable(CPU, VNNI) is None and int8_unavailable(CPU, PLAIN) is not None
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "openvino" else real(name, *a))
    refused("openvino", "int8", CPU, flags=VNNI, inference=True)


def test_training_configs_refuse_int8_and_auto_picks_it_for_inference_only(monkeypatch):
    """auto: int8 for the depth net's inference on a CPU with int8 arithmetic and openvino; never for training,
    nor without the package; bf16 / fp32 as before elsewhere."""
    import importlib.util

    from advo.depth.train import DepthTrainConfig
    from advo.vo.train import VOTrainConfig

    assert "int8" in INFERENCE_PRECISIONS
    for conf in (DepthTrainConfig, VOTrainConfig):
        with pytest.raises(InputError, match="precision"):
            conf(precision="int8")
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: object() if name == "openvino" else real(name, *a))
    bf16 = VNNI | {"avx512_bf16"}
    assert resolve_precision("auto", CPU, flags=bf16, inference=True).name == "int8"
    assert resolve_precision("auto", CPU, flags={"avx2", "amx_bf16", "amx_int8"}, inference=True).name == "int8"
    assert resolve_precision("auto", CPU, flags=bf16).name == "bf16"  # training, and AD-VO beside an int8 depth net
    assert resolve_precision("auto", CPU, flags=PLAIN, inference=True).name == "fp32"
    assert resolve_precision("auto", CPU, flags=AVX2, inference=True).name == "int8"  # over twice fp32's speed there
    assert resolve_precision("auto", CPU, flags=AVX2).name == "fp32"  # and AD-VO beside it stays fp32
    assert resolve_precision("auto", CPU, flags={"avx2", "avx512_bf16"}, inference=True).name == "int8"  # int8 first
    assert resolve_precision("auto", CPU, flags={"sse2", "avx512_bf16"}, inference=True).name == "bf16"  # then bf16
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "openvino" else real(name, *a))
    assert resolve_precision("auto", CPU, flags=bf16, inference=True).name == "bf16"


def test_the_cache_identity_carries_int8(shipped_pair, synth_root, tmp_path, monkeypatch):
    """``precision: int8`` in the cache's config reaches the predictor resolved (the writer resolves for inference),
    and the cache's name, identity and manifest carry it; its values are the int8 net's."""
    from advo.pipeline.cache import CacheConfig, DisparityCache
    from advo.pipeline.cache import layout as L
    from advo.pipeline.cache import main as cache_main
    from advo.pipeline.cache import writer
    from advo.pipeline.weights import shipped

    _, _, frames = shipped_pair
    monkeypatch.setenv("ADVO_CACHE_DIR", str(tmp_path / "user-cache"))  # the int8 store: never the user's own
    int8 = DisparityPredictor.from_checkpoint(shipped("depth.pt"), "cpu", post_process=False, precision=INT8)
    int8.int8_ranges = None  # as a checkpoint without ranges of its own: calibrated on the drive (the ranges' test above)
    asked = []
    monkeypatch.setattr(writer, "load_predictor", lambda ckpt, device, pp, precision: asked.append(precision) or int8)
    import advo.depth.engine.precision as policy

    real = policy.resolve_precision
    monkeypatch.setattr(policy, "resolve_precision", lambda name, device, cl=True, flags=None, inference=False:
                        real(name, device, cl, VNNI, inference))  # as on a VNNI CPU, whatever this one is
    assert L.cache_name("ab" * 32, (320, 96), True, "int8") == "disp-abababababab-320x96-pp-int8"
    folder = cache_main(CacheConfig(ckpt=str(shipped("depth.pt")), data=str(synth_root), seqs=(SEQ,), out=str(tmp_path),
                                    workers=0, batch_size=6, post_process=False, precision="int8"))
    assert [p.name for p in asked] == ["int8"]
    assert folder.name.endswith("-320x96-int8")
    manifest = json.loads((folder / SEQ / "manifest.json").read_text())
    assert manifest["precision"] == "int8"
    # calibrated on this drive's sample (int8 was uncalibrated): what made it is in the manifest and the store
    made = manifest["int8"]
    from advo.pipeline.cache.calibration import CALIBRATION_FRAMES

    assert made["calibration_frames"] == min(len(frames), CALIBRATION_FRAMES) and len(made["calibration_sha256"]) == 64
    stored = sorted(p.name.split("-")[0] for p in (tmp_path / "user-cache" / "int8").iterdir())
    assert stored == ["net", "ranges"]
    assert json.loads((folder / "cache.json").read_text())["precision"] == "int8"
    disp = DisparityCache(folder).sequence(SEQ)[:]
    want = int8.predict(frames)[:, 0].numpy()
    np.testing.assert_allclose(disp, want, rtol=2e-3, atol=1e-5)  # the cache stores float16


def test_the_shipped_depth_net_carries_int8_ranges_of_its_training_frames():
    """The shipped depth.pt holds ranges for every convolution of its net at its input size (no drive is calibrated
    at run time), and weights.json records what they were measured on."""
    from advo.depth.engine.checkpoint import load_checkpoint
    from advo.depth.quantize import read_ranges
    from advo.pipeline.weights import shipped

    state = load_checkpoint(shipped("depth.pt"), kind="depth")
    size, ranges = read_ranges(state["int8_ranges"])
    width, height = state["input_size"]
    p = DisparityPredictor.from_checkpoint(shipped("depth.pt"), "cpu", post_process=True, precision="fp32")
    convs = {name for name, m in p.model.named_modules() if isinstance(m, torch.nn.Conv2d)}
    assert size == (height, width) and set(ranges) <= convs and len(ranges) > 20
    record = json.loads(shipped("weights.json").read_text())["int8_ranges"]
    assert record["calibration_sha256"] == state["int8_ranges"]["calibration_sha256"] and record["frames"] == 128
