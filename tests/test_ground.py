"""The road-plane scale (`advo.pipeline.classical.ground`, `scale.ground_heights`/`ground_step_lengths`) on exact
geometry: points on a road 1.65 m below a camera with KITTI's intrinsics, moved by a known step."""
from __future__ import annotations

import numpy as np
import pytest

from advo.depth.errors import InputError
from advo.pipeline.classical.config import ClassicalVOConfig
from advo.pipeline.classical.ground import GroundConfig, fit_road_plane
from advo.pipeline.classical.scale import ground_heights, ground_step_lengths
from advo.pipeline.classical.two_view import Step, two_view
from advo.vo.geometry import euler_to_matrix

K = np.array([[718.856, 0.0, 607.1928], [0.0, 718.856, 185.2157], [0.0, 0.0, 1.0]])  # KITTI 00, camera 0
W, H = 1241, 376
HEIGHT = 1.65
CONF = GroundConfig()


def project(X):
    """Camera-frame points (M, 3) -> (pixels (M, 2), in-image mask (M,))."""
    p = (X @ K.T)[:, :2] / X[:, 2:]
    return p, (X[:, 2] > 0.5) & (p[:, 0] >= 0) & (p[:, 0] < W) & (p[:, 1] >= 0) & (p[:, 1] < H)


def road(rng, n=400):
    """World points (camera at the origin, level): the road y = 1.65, 4 m either side, 6-25 m ahead."""
    return np.column_stack([rng.uniform(-4, 4, n), np.full(n, HEIGHT), rng.uniform(6, 25, n)])


def unit_step(X_cam, step_m):
    """A pair's `Step` as the tracker's triangulation gives it: the pixels of the camera-frame points (M, 3) in frame i
    and their depths at unit baseline (the true depths over the step's length)."""
    p, ok = project(X_cam)
    return Step(np.eye(3), np.array([0.0, 0.0, 1.0]), "ok", p[ok], X_cam[ok, 2] / step_m)


def test_points_on_the_road_give_the_exact_step():
    rng = np.random.default_rng(0)
    step = unit_step(road(rng), 0.87)
    h, c = ground_heights([step], K, CONF)
    assert HEIGHT / h[0] == pytest.approx(0.87, rel=1e-9) and c[0] > 0.9


def test_a_camera_pitched_two_degrees_still_gives_the_exact_step():
    rng = np.random.default_rng(1)
    R = euler_to_matrix(np.array([np.radians(2.0), 0.0, np.radians(1.0)]))  # pitch 2 deg, roll 1 deg
    X = road(rng) @ R  # world -> camera: R^T X
    plane = fit_road_plane(X / 1.3, CONF)  # the scene at the scale of a 1.3 m step
    assert plane is not None and plane.distance == pytest.approx(HEIGHT / 1.3, rel=1e-9)
    assert np.degrees(np.arccos(plane.normal[1])) == pytest.approx(np.degrees(np.arccos(R[1, 1])), abs=1e-6)
    h, _ = ground_heights([unit_step(X, 1.3)], K, CONF)
    assert HEIGHT / h[0] == pytest.approx(1.3, rel=1e-9)


def test_a_wall_across_the_road_is_no_plane():
    rng = np.random.default_rng(2)
    wall = np.column_stack([rng.uniform(-4, 4, 300), rng.uniform(0.6, HEIGHT - 0.01, 300), np.full(300, 8.0)])
    assert fit_road_plane(wall, CONF) is None
    near_road = road(rng, 30)
    near_road[:, 2] = rng.uniform(6, 7.9, 30)  # a strip of road before the wall: too small a share
    assert fit_road_plane(np.r_[wall, near_road], CONF) is None
    h, c = ground_heights([unit_step(wall, 1.0)], K, CONF)
    assert np.isnan(h[0]) and c[0] == 0


def test_a_steep_plane_is_no_road():
    rng = np.random.default_rng(3)
    X = road(rng) @ euler_to_matrix(np.array([np.radians(20.0), 0.0, 0.0]))  # a slope 20 deg out of the camera's level
    assert fit_road_plane(X, CONF) is None
    assert fit_road_plane(X, GroundConfig(max_tilt_deg=25.0)) is not None


def test_parked_cars_above_the_road_are_rejected():
    """A third of the region's points on two parked cars (hoods 0.8 m and sides down to 0.2 m) beside the lane: the robust fit keeps
    the road's distance exactly; a least-squares plane through all points would not."""
    rng = np.random.default_rng(4)
    road_pts = road(rng, 300)
    cars = []
    for x0 in (-3.0, 2.6):
        top = np.column_stack([rng.uniform(x0 - 0.9, x0 + 0.9, 50), np.full(50, HEIGHT - 0.8), rng.uniform(7, 11, 50)])
        side = np.column_stack([np.full(50, x0 + (0.9 if x0 < 0 else -0.9)), rng.uniform(HEIGHT - 0.8, HEIGHT - 0.2, 50),
                                rng.uniform(7, 11, 50)])
        cars += [top, side]
    X = np.r_[road_pts, *cars]
    plane = fit_road_plane(X, CONF)
    assert plane is not None and plane.distance == pytest.approx(HEIGHT, rel=1e-9)
    from advo.pipeline.classical.ground import road_region

    assert plane.inliers == road_region(road_pts, CONF).sum() and plane.share < 0.8
    centred = X - X.mean(0)
    assert abs(np.linalg.svd(centred)[2][-1] @ X.mean(0)) < 0.98 * HEIGHT  # all points: biased


def test_two_view_on_exact_tracks_gives_the_step_length():
    """End to end through the tracker's two-view step: a road and two house fronts, the camera moving 1.1 m forward
    with a little yaw, tracks with 0.05 px noise; the road plane of the triangulated inliers gives the metric length."""
    rng = np.random.default_rng(5)
    walls = np.column_stack([np.r_[np.full(200, -6.0), np.full(200, 7.0)], rng.uniform(-3, HEIGHT, 400),
                             rng.uniform(8, 40, 400)])
    X = np.r_[road(rng, 500), walls]
    R_ji = euler_to_matrix(np.array([0.0, np.radians(0.5), 0.0]))
    T_ji = 1.1 * np.array([0.01, 0.0, 1.0]) / np.linalg.norm([0.01, 0.0, 1.0])
    X1 = (X - T_ji) @ R_ji  # frame-i points in frame i+1: R_ji^T (X - T_ji)
    p0, ok0 = project(X)
    p1, ok1 = project(X1)
    ok = ok0 & ok1
    p0, p1 = p0[ok].astype(np.float32), (p1[ok] + rng.normal(0, 0.05, p1[ok].shape)).astype(np.float32)
    step = two_view(p0, p1, K, ClassicalVOConfig())
    assert step is not None and step.status == "ok"
    h, c = ground_heights([step], K, CONF)
    assert HEIGHT / h[0] == pytest.approx(1.1, rel=0.01) and c[0] > 0.5


def test_step_lengths_are_running_medians_of_the_pairs_that_saw_the_road():
    heights = np.array([1.65, np.nan, 1.65 / 2, 1.65 / 1.2, np.nan, np.nan, np.nan, 1.65 / 0.5])
    got = ground_step_lengths(heights, 1.65, window=3)
    # windows of 3 over the seen lengths 1, -, 2, 1.2, -, -, -, 0.5; pair 5 sees none: the nearest seen pair's (the earlier on a tie)
    np.testing.assert_allclose(got, [1.0, 1.5, 1.6, 1.6, 1.2, 1.2, 0.5, 0.5])
    np.testing.assert_allclose(ground_step_lengths(heights, 3.3, window=1)[[0, 2, 3, 7]], [2.0, 4.0, 2.4, 1.0])
    assert ground_step_lengths(np.full(4, np.nan), 1.65, 3) is None


@pytest.mark.parametrize("bad", [0.0, -1.65, float("nan"), float("inf")])
def test_a_bad_camera_height_is_an_input_error(bad):
    with pytest.raises(InputError, match="camera height"):
        GroundConfig(camera_height=bad)
