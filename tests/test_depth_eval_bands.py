"""`advo depth eval`'s abs rel by distance band, through the stage with a predictor of known depth.

The tiny exact world (tests/_depth_world.py) sees a ground plane from about 4 m up to a wall at 40 m, so every
band of 0-10, 10-20, 20-40, 40-80 m holds pixels; the stand-in predictor returns the disparity of a depth
that is a known function of the exact one, so each band's abs rel is known without a trained net.
"""
import json
from types import SimpleNamespace

import numpy as np
import pytest
import torch

import _depth_world as world
from advo.depth.errors import InputError
from advo.depth.inference import DisparityPredictor
from advo.pipeline.stages.depth_eval import DepthEvalConfig, evaluate, format_report


class KnownDepth:
    """predict(images (B,3,H,W)) -> (B,1,H,W) disparity fraction of ``scale(d) * d`` for the world's exact depth d."""

    def __init__(self, scale):
        self.scale, self.meta, self.precision = scale, {}, SimpleNamespace(name="fp32")

    def predict(self, images):
        b, _, h, w = images.shape
        depth = world.depth_map(w, h)
        disp = world.FX_OVER_W * world.BASELINE / (self.scale(depth) * depth)
        return torch.from_numpy(np.broadcast_to(disp, (b, 1, h, w)).copy()).float()


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    root = tmp_path_factory.mktemp("bands_world")
    world.write_sequence(root, "00", frames=2)
    world.write_sequence(root, "01", frames=1, seed=3)
    return root


def run(monkeypatch, root, scale, **kw):
    monkeypatch.setattr(DisparityPredictor, "from_checkpoint", classmethod(lambda cls, *a, **k: KnownDepth(scale)))
    return evaluate(DepthEvalConfig(ckpt="stand-in", data=str(root), baseline=world.BASELINE, device="cpu", **kw))


def test_every_band_reads_a_uniform_over_estimate(monkeypatch, root):
    report = run(monkeypatch, root, lambda d: np.full_like(d, 1.25))
    assert list(report["bands"]) == ["0-10", "10-20", "20-40", "40-80"]
    for band in report["bands"].values():
        assert band["abs_rel"] == pytest.approx(0.25, abs=1e-3) and band["pixels"] > 0
    assert sum(b["pixels"] for b in report["bands"].values()) == 3 * 128 * 64  # every pixel in one band
    assert report["caps"]["80"]["abs_rel"] == pytest.approx(0.25, abs=1e-3)
    assert "abs rel by band: 0-10 m 0.2499, 10-20 m 0.2500, 20-40 m 0.2500, 40-80 m 0.2500" in format_report(report)
    assert json.loads(json.dumps(report)) == report  # strict JSON


def test_far_error_stays_in_the_far_bands(monkeypatch, root):
    # exact below 30 m, twice too far beyond (the wall at 40 m reads 80 m)
    report = run(monkeypatch, root, lambda d: np.where(d < 30.0, 1.0, 2.0))
    bands = report["bands"]
    assert bands["0-10"]["abs_rel"] == pytest.approx(0.0, abs=1e-3)
    assert bands["10-20"]["abs_rel"] == pytest.approx(0.0, abs=1e-3)
    assert 0.05 < bands["20-40"]["abs_rel"] < 0.95  # part exact, part doubled
    assert bands["40-80"]["abs_rel"] == pytest.approx(1.0, abs=1e-3)
    # one set's bands pooled over its pixels; the report's over both sets
    per_set = report["sequence_bands"]
    assert per_set["00"]["40-80"]["pixels"] == 2 * per_set["01"]["40-80"]["pixels"]
    assert bands["40-80"]["pixels"] == per_set["00"]["40-80"]["pixels"] + per_set["01"]["40-80"]["pixels"]


def test_other_band_edges_and_bad_ones(monkeypatch, root):
    report = run(monkeypatch, root, lambda d: np.full_like(d, 1.1), bands=(0.0, 20.0, 50.0))
    assert list(report["bands"]) == ["0-20", "20-50"]
    assert report["bands"]["20-50"]["abs_rel"] == pytest.approx(0.1, abs=1e-3)
    for bad in ((10.0,), (0.0, 40.0, 20.0), (-5.0, 10.0)):
        with pytest.raises(InputError, match="bands"):
            DepthEvalConfig(bands=bad)
