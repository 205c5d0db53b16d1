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
PLAIN = {"fpu", "sse2", "avx2"}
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
        refused("no int8 dot products", "int8", CPU, flags=PLAIN, inference=True)
        refused("CPU only", "int8", torch.device("cuda"), inference=True)
        refused("inference only", "int8", CPU, flags=VNNI)  # training configs resolve without inference=True
        assert int8_unavailable(CPU, VNNI) is None and int8_unavailable(CPU, PLAIN) is not None
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "openvino" else real(name, *a))
    refused("openvino", "int8", CPU, flags=VNNI, inference=True)


def test_training_configs_refuse_int8_and_auto_never_picks_it():
    from advo.depth.train import DepthTrainConfig
    from advo.vo.train import VOTrainConfig

    assert "int8" in INFERENCE_PRECISIONS
    for conf in (DepthTrainConfig, VOTrainConfig):
        with pytest.raises(InputError, match="precision"):
            conf(precision="int8")
    assert resolve_precision("auto", CPU, flags=VNNI | {"avx512_bf16"}, inference=True).name != "int8"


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
