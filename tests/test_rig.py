"""`advo.depth.rig`: disparity <-> depth, the stereo partner rule and baselines, resized intrinsics, the rig rule.

References are independent of the module: hand-worked numbers, KITTI's calib.txt numbers, and what
OpenCV's and torch's resizes actually do to a known image (a linear ramp, which bilinear resampling
reproduces exactly, so each resized pixel's value IS the source coordinate of its centre).
"""
from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch
import torch.nn.functional as F

from advo.depth.errors import InputError
from advo.depth.rig import (STEREO_PARTNER, choose_baseline, depth_to_disparity, disparity_to_depth, fx_over_width,
                       map_pixels, pair_baseline, scale_intrinsics, scale_projection, stereo_partner, training_rig)

# KITTI odometry sequence 00, calib.txt
P2 = np.array([[718.856, 0, 607.1928, 45.38225], [0, 718.856, 185.2157, -0.1130887], [0, 0, 1, 0.003779761]])
P3 = np.array([[718.856, 0, 607.1928, -337.2877], [0, 718.856, 185.2157, 2.369057], [0, 0, 1, 0.004915215]])


def test_disparity_depth_hand_worked_and_round_trip():
    # fx/W = 0.58, B = 0.54 m: a disparity of 0.1 of the width is 0.58 * 0.54 / 0.1 = 3.132 m
    depth = disparity_to_depth(np.array([[0.1, 0.0], [-0.2, np.nan]], np.float32), 0.58, 0.54)
    assert depth.dtype == np.float32 and depth[0, 0] == pytest.approx(3.132, rel=1e-6)
    assert (depth.ravel()[1:] == 0).all()  # no disparity: no depth
    assert np.isinf(disparity_to_depth(np.array([0.0]), 0.58, 0.54, invalid=np.inf)).all()
    z = np.array([1.0, 2.5, 40.0, 0.0, np.inf], np.float32)
    d = depth_to_disparity(z, 0.58, 0.54)
    assert d[1] == pytest.approx(0.58 * 0.54 / 2.5, rel=1e-6) and d[3] == 0 and d[4] == 0
    np.testing.assert_allclose(disparity_to_depth(d, 0.58, 0.54)[:3], z[:3], rtol=1e-6)
    # the pixel form: a 30 px disparity at 1241 px wide, fx 718.856, B 0.5323 -> fx * B / 30
    assert disparity_to_depth(np.array([30 / 1241]), 718.856 / 1241, 0.5323)[0] == pytest.approx(718.856 * 0.5323 / 30, rel=1e-6)
    with pytest.raises(ValueError):
        disparity_to_depth(d, 0.58, 0.0)
    assert fx_over_width(P2, 1241) == pytest.approx(718.856 / 1241)


def test_stereo_partner_rule_and_pair_baseline():
    assert [stereo_partner(c) for c in range(4)] == [1, 0, 3, 2] and STEREO_PARTNER == {0: 1, 1: 0, 2: 3, 3: 2}
    with pytest.raises(ValueError, match="no stereo partner"):
        stereo_partner(4)
    assert pair_baseline(P2, P3) == pytest.approx((45.38225 + 337.2877) / 718.856, abs=1e-12)  # 0.5323 m
    assert pair_baseline(P3, P2) == pytest.approx(-pair_baseline(P2, P3))


def test_scaled_calib_keeps_the_stereo_baseline():
    from advo.pipeline.data.calib import Calib

    c = Calib(P={2: P2, 3: P3}, sizes={2: (1241, 376), 3: (1241, 376)})
    assert c.stereo_baseline(2) == c.stereo_baseline(3) == pytest.approx((45.38225 + 337.2877) / 718.856, abs=1e-12)
    assert c.has_stereo_partner(2) and not Calib(P={2: P2}, sizes={2: (1241, 376)}).has_stereo_partner(2)
    s = c.scaled(320, 96)
    assert s.stereo_baseline(2) == pytest.approx(c.stereo_baseline(2), rel=1e-12)
    assert s.fx_over_width(2) == pytest.approx(c.fx_over_width(2), rel=1e-12)
    np.testing.assert_allclose(s.P[2], scale_projection(P2, (1241, 376), (320, 96)))


def _ramps(W: int, H: int) -> np.ndarray:
    u, v = np.meshgrid(np.arange(W, dtype=np.float32), np.arange(H, dtype=np.float32))
    return np.dstack([u, v])  # each pixel holds its own centre's coordinates


@pytest.mark.parametrize("size, new", [((64, 32), (32, 16)), ((64, 32), (40, 20)), ((40, 24), (64, 48))])
def test_intrinsics_follow_a_real_resize(size, new):
    W, H = size
    w, h = new
    ramps = _ramps(W, H)
    by_cv2 = cv2.resize(ramps, (w, h), interpolation=cv2.INTER_LINEAR)
    by_torch = F.interpolate(torch.from_numpy(ramps).permute(2, 0, 1)[None], size=(h, w), mode="bilinear",
                             align_corners=False)[0].permute(1, 2, 0).numpy()
    np.testing.assert_allclose(by_cv2[2:-2, 2:-2], by_torch[2:-2, 2:-2], atol=1e-4)  # the two resizes agree
    K = np.array([[50.0, 0, 31.3], [0, 48.0, 15.6], [0, 0, 1]])
    K2 = scale_intrinsics(K, size, new)
    for i, j in [(3, 2), (w // 2, h // 2), (w - 4, h - 3)]:
        x, y = by_cv2[j, i]  # where the centre of resized pixel (i, j) was in the original image
        np.testing.assert_allclose(map_pixels([[x, y]], size, new)[0], [i, j], atol=1e-4)
        np.testing.assert_allclose(map_pixels([[i, j]], new, size)[0], [x, y], atol=1e-4)
        # the same ray through both cameras: K^-1 (x, y, 1) and K2^-1 (i, j, 1) are one direction
        np.testing.assert_allclose(np.linalg.solve(K, [x, y, 1.0]), np.linalg.solve(K2, [i, j, 1.0]), atol=1e-5)
    # hand-worked, 64 -> 32: cx' = (31.3 + 0.5) / 2 - 0.5 = 15.4 (plain scaling would say 15.65)
    if new == (32, 16):
        assert K2[0, 0] == 25 and K2[0, 2] == pytest.approx(15.4) and K2[1, 2] == pytest.approx((15.6 + 0.5) / 2 - 0.5)


def test_training_rig_and_the_baseline_rule():
    assert training_rig({"baseline_m": 0.54, "fx_over_width": 0.58, "sequences": ["00"]}) == {"baseline_m": 0.54, "fx_over_width": 0.58}
    assert training_rig({}) is None and training_rig(None) is None and training_rig({"baseline_m": -1}) is None
    trained = {"baseline_m": 0.54, "fx_over_width": 0.58}
    assert choose_baseline(0.3, trained, 0.6) == (0.3, "given")  # an explicit flag wins
    assert choose_baseline(None, trained, 0.6) == (0.54, "training rig (checkpoint)")  # the rig the disparity encodes
    assert choose_baseline(None, None, 0.6) == (0.6, "input calibration")  # an old checkpoint without meta
    assert choose_baseline(None, None, None) == (None, "unknown")
    with pytest.raises(InputError):
        choose_baseline(-1.0, trained, None)
