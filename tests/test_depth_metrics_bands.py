"""Depth abs rel by distance band: hand-worked values, edges, pooling over images."""
import numpy as np
import pytest

from advo.depth.metrics import DEPTH_BANDS, abs_rel_by_band, band_names, evaluate_depth, pool_bands, valid_pairs


def test_band_names_follow_the_edges():
    assert band_names() == ["0-10", "10-20", "20-40", "40-80"]
    assert band_names((0.5, 2.5)) == ["0.5-2.5"]
    for bad in ((10.0,), (0.0, 20.0, 10.0), (5.0, 5.0)):
        with pytest.raises(ValueError, match="increasing"):
            band_names(bad)


def test_abs_rel_by_band_hand_worked():
    # relative errors 0.2, 0, 0.2, 0, 0.5 at 5, 8, 15, 30, 60 m
    bands = abs_rel_by_band(np.array([5.0, 8.0, 15.0, 30.0, 60.0]), np.array([4.0, 8.0, 18.0, 30.0, 90.0]))
    assert list(bands) == band_names(DEPTH_BANDS)
    assert bands["0-10"] == {"abs_rel": pytest.approx(0.1), "pixels": 2}
    assert bands["10-20"] == {"abs_rel": pytest.approx(0.2), "pixels": 1}
    assert bands["20-40"] == {"abs_rel": 0.0, "pixels": 1}
    assert bands["40-80"] == {"abs_rel": pytest.approx(0.5), "pixels": 1}


def test_a_band_holds_its_lower_edge_not_its_upper_one():
    bands = abs_rel_by_band(np.array([10.0, 20.0, 80.0]), np.array([11.0, 30.0, 1.0]))
    assert bands["0-10"] == {"abs_rel": None, "pixels": 0}  # empty: no value, not 0
    assert bands["10-20"] == {"abs_rel": pytest.approx(0.1), "pixels": 1}
    assert bands["20-40"] == {"abs_rel": pytest.approx(0.5), "pixels": 1}
    assert bands["40-80"]["pixels"] == 0  # 80 m lies above the last band


def test_pool_bands_weighs_pixels_not_images():
    a = abs_rel_by_band(np.array([5.0, 8.0, 15.0]), np.array([4.0, 8.0, 18.0]))  # 0-10: 0.2, 0; 10-20: 0.2
    b = abs_rel_by_band(np.array([12.0, 14.0, 16.0]), np.array([6.0, 7.0, 8.0]))  # 10-20: three pixels at 0.5
    pooled = pool_bands([a, b])
    assert pooled["0-10"] == {"abs_rel": pytest.approx(0.1), "pixels": 2}
    assert pooled["10-20"] == {"abs_rel": pytest.approx((0.2 + 3 * 0.5) / 4), "pixels": 4}
    assert pooled["40-80"] == {"abs_rel": None, "pixels": 0}
    with pytest.raises(ValueError):
        pool_bands([])


def test_valid_pairs_masks_clamps_and_reads_non_finite_as_far():
    gt = np.array([[0.0, 5.0, 100.0], [20.0, 40.0, 60.0]])
    pred = np.array([[3.0, np.nan, 5.0], [np.inf, 0.0, 200.0]])
    g, p = valid_pairs(gt, pred, max_depth=80.0, min_depth=1e-3)
    np.testing.assert_array_equal(g, [5.0, 20.0, 40.0, 60.0])  # no measurement (0) and beyond the cap left out
    np.testing.assert_array_equal(p, [80.0, 80.0, 1e-3, 80.0])
    assert valid_pairs(np.zeros((2, 2)), np.ones((2, 2))) is None
    with pytest.raises(ValueError, match="shape"):
        valid_pairs(np.ones((2, 2)), np.ones((2, 3)))
    # the capped metrics read the same pixels
    assert evaluate_depth(gt, pred)["abs_rel"] == pytest.approx(np.mean(np.abs(g - p) / g))
