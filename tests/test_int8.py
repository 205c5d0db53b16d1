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

CPU = torch.device("cpu")
VNNI = {"fpu", "avx2", "avx512f", "avx512_vnni"}
PLAIN = {"fpu", "sse2", "avx2"}
INT8 = Precision("int8", "cpu")  # built directly: the agreement tests run on any CPU onnxruntime runs on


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
    from advo.pipeline.weights import shipped

    frames = _frames(synth_root)
    fp32 = DisparityPredictor.from_checkpoint(shipped("depth.pt"), "cpu", post_process=False, precision="fp32")
    int8 = DisparityPredictor.from_checkpoint(shipped("depth.pt"), "cpu", post_process=False, precision=INT8,
                                              calibration=frames[:6])
    return fp32, int8, frames


def test_int8_disparity_agrees_with_fp32_on_frames_it_was_not_calibrated_on(shipped_pair):
    """Median relative difference under 3 %, 95th percentile under 10 % (per-tensor uint8 activations: 1/255 of
    each tensor's range per rounding). Measured: about 1 % / 3 % with the shipped net on 32 training-like
    frames of calibration (tools/bench_int8.py); tolerances have room for this short drive's 6 frames."""
    fp32, int8, frames = shipped_pair
    a, b = fp32.predict(frames[6:]), int8.predict(frames[6:])
    assert b.dtype == torch.float32 and b.shape == a.shape == (6, 1, 96, 320) and torch.isfinite(b).all()
    assert not torch.equal(a, b)  # int8 really ran
    rel = ((b - a).abs() / a).flatten()
    assert float(rel.median()) < 0.03 and float(rel.quantile(0.95)) < 0.10, (float(rel.median()), float(rel.quantile(0.95)))


def test_int8_resizes_like_fp32_and_calibrates_once(shipped_pair):
    fp32, int8, frames = shipped_pair
    net = int8.int8
    big = torch.nn.functional.interpolate(frames[6:8], size=(192, 640), mode="bilinear", align_corners=False)
    out = int8.predict(big)
    assert out.shape == (2, 1, 96, 320) and int8.int8 is net  # resized to the input size, no recalibration
    with pytest.raises(ValueError, match=r"expected images \(B,3,96,320\)"):
        net(frames[:1, :, :48])


def test_int8_without_calibration_frames_calibrates_on_its_first_batch(synth_root):
    """Post-processing on: the first batch and its mirrors are the calibration; the same batches again give
    the same values (a fresh predictor, same drive: bit-identical)."""
    from advo.pipeline.weights import shipped

    frames = _frames(synth_root)[:4]
    runs = []
    for _ in range(2):
        p = DisparityPredictor.from_checkpoint(shipped("depth.pt"), "cpu", post_process=True, precision=INT8)
        assert p.int8 is None
        runs.append(p.predict(frames))
        assert p.int8 is not None
    assert torch.equal(runs[0], runs[1])


def test_int8_is_refused_in_one_line_where_it_cannot_run(monkeypatch):
    def refused(match, *args, **kwargs):
        with pytest.raises(InputError, match=match) as err:
            resolve_precision(*args, **kwargs)
        assert "\n" not in str(err.value) and "int8" in str(err.value)

    assert resolve_precision("int8", CPU, flags=VNNI, inference=True).name == "int8"
    refused("no int8 dot products", "int8", CPU, flags=PLAIN, inference=True)
    refused("CPU only", "int8", torch.device("cuda"), inference=True)
    refused("inference only", "int8", CPU, flags=VNNI)  # training configs resolve without inference=True
    assert int8_unavailable(CPU, VNNI) is None and int8_unavailable(CPU, PLAIN) is not None
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "onnxruntime" else real(name, *a))
    refused("onnxruntime", "int8", CPU, flags=VNNI, inference=True)


def test_training_configs_refuse_int8_and_auto_never_picks_it():
    from advo.depth.train import DepthTrainConfig
    from advo.vo.train import VOTrainConfig

    assert "int8" in INFERENCE_PRECISIONS
    for conf in (DepthTrainConfig, VOTrainConfig):
        with pytest.raises(InputError, match="precision"):
            conf(precision="int8")
    assert resolve_precision("auto", CPU, flags=VNNI | {"avx512_bf16"}, inference=True).name != "int8"


def test_the_cache_identity_carries_int8(synth_root, tmp_path):
    from advo.pipeline.cache import CacheConfig, DisparityCache
    from advo.pipeline.cache import layout as L
    from advo.pipeline.cache import main as cache_main
    from advo.pipeline.weights import shipped

    assert L.cache_name("ab" * 32, (320, 96), True, "int8") == "disp-abababababab-320x96-pp-int8"
    conf = CacheConfig(ckpt=str(shipped("depth.pt")), data=str(synth_root), seqs=(SEQ,), out=str(tmp_path / "c"),
                       workers=0, batch_size=6, post_process=False, precision="int8")
    if int8_unavailable(CPU) is not None:  # a CPU without VNNI/AMX-INT8: refused before any work
        with pytest.raises(InputError, match="precision int8"):
            cache_main(conf)
        assert not (tmp_path / "c").exists()
        return
    folder = cache_main(conf)
    assert folder.name.endswith("-320x96-int8")
    assert json.loads((folder / SEQ / "manifest.json").read_text())["precision"] == "int8"
    assert json.loads((folder / "cache.json").read_text())["precision"] == "int8"
    disp = DisparityCache(folder).sequence(SEQ)[:]
    assert disp.shape == (12, 96, 320) and np.isfinite(disp).all() and (disp > 0).all()
