"""The road-plane scale (`advo.pipeline.classical.ground`, `scale.ground_heights`/`ground_step_lengths`) on rendered
planes: a textured road 1.65 m below a camera with KITTI's fx/W, moved by a known step; a wall across the road; a
parked car's back in the lane."""
from __future__ import annotations

import numpy as np
import pytest

import _corridor as C
from advo.depth.errors import InputError
from advo.pipeline.classical.ground import GroundConfig, fit_road_plane
from advo.pipeline.classical.scale import ground_heights, ground_step_lengths
from advo.pipeline.classical.two_view import Step
from advo.vo.geometry import euler_to_matrix

SIZE = (640, 192)  # the shipped weights' size: enough rows of road to tell a tilt from a distance
K = C.intrinsics(*SIZE)
HEIGHT = 1.65
CONF = GroundConfig()


def pose(position, pitch_deg=0.0, yaw_deg=0.0):
    """T_w_cam (4, 4): world axes x right, y down, z forward, the road at y = HEIGHT."""
    T = np.eye(4)
    T[:3, :3] = euler_to_matrix(np.radians([pitch_deg, yaw_deg, 0.0]))
    T[:3, 3] = position
    return T


def render(T_w_cam, wall_z=None, car=None, ss=2):
    """Grey image (H, W) float 0..255 of the road (and a wall across it at z = ``wall_z``, or a car's back: ``car`` =
    (z, x_left, x_right) from 0.2 to 1.4 m above the road) seen from ``T_w_cam``; supersampled ``ss`` x ``ss``."""
    W, H = SIZE
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    c = T_w_cam[:3, 3]
    acc = np.zeros((H, W))
    for dy in (np.arange(ss) + 0.5) / ss - 0.5:
        for dx in (np.arange(ss) + 0.5) / ss - 0.5:
            rays = np.stack([(u + dx - K[0, 2]) / K[0, 0], (v + dy - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
            d = rays @ T_w_cam[:3, :3].T
            with np.errstate(divide="ignore", invalid="ignore"):
                t_road = np.where(d[..., 1] > 0, (HEIGHT - c[1]) / d[..., 1], np.inf)
                walls = [(wall_z, -np.inf, np.inf, -np.inf, HEIGHT)] if wall_z is not None else []
                if car is not None:
                    walls.append((car[0], car[1], car[2], HEIGHT - 1.4, HEIGHT - 0.2))
                # the road's texture stretched along z, where the view foreshortens it: no finer than a pixel's footprint
                t_best, colour = t_road, C._noise((c[0] + d[..., 0] * t_road) / 2, (c[2] + d[..., 2] * t_road) / 8)
                for z, x0, x1, y0, y1 in walls:
                    t_w = np.where(d[..., 2] > 0, (z - c[2]) / d[..., 2], np.inf)
                    x, y = c[0] + d[..., 0] * t_w, c[1] + d[..., 1] * t_w
                    hit = (t_w < t_best) & (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
                    t_best = np.where(hit, t_w, t_best)
                    colour = np.where(hit, 0.3 + C._noise(x + 50.0, y), colour)
            colour = np.where(np.isfinite(t_best), colour, 0.9)  # sky
            acc += colour
    return 255.0 * acc / ss ** 2


def motion(T0, T1):
    """[R | t] mapping frame-0 coordinates to frame-1 ones -> (R (3, 3), t (3,) unit, |t| metres)."""
    M = np.linalg.inv(T1) @ T0
    length = np.linalg.norm(M[:3, 3])
    return M[:3, :3], M[:3, 3] / length, length


def step_length(T0, T1, conf=CONF, **scene):
    R, t, length = motion(T0, T1)
    plane = fit_road_plane(render(T0, **scene), render(T1, **scene), K, R, t, conf)
    return plane, length


def test_a_road_gives_the_step_length():
    T0, T1 = pose([0.0, 0.0, 0.0]), pose([0.02, 0.0, 0.9], yaw_deg=0.5)
    plane, length = step_length(T0, T1)
    assert plane is not None and HEIGHT / plane.distance == pytest.approx(length, rel=0.01)
    assert plane.share > 0.9 and plane.confidence > 0.5


def test_a_camera_pitched_two_degrees_still_gives_the_step_length():
    T0, T1 = pose([0.0, 0.0, 0.0], pitch_deg=-2.0), pose([0.0, 0.0, 1.2], pitch_deg=-2.0)
    plane, length = step_length(T0, T1)
    assert plane is not None and HEIGHT / plane.distance == pytest.approx(length, rel=0.01)
    # the plane's normal in the camera's frame is the world's down axis, pitched with the camera
    assert np.degrees(np.arccos(np.clip(plane.normal @ T0[:3, :3][1], -1, 1))) < 0.5


def test_a_wall_across_the_road_is_no_plane():
    T0, T1 = pose([0.0, 0.0, 0.0]), pose([0.0, 0.0, 1.0])
    assert step_length(T0, T1, wall_z=4.0)[0] is None  # the whole road region sees the wall
    assert step_length(T0, T1, wall_z=40.0)[0] is not None  # far away it leaves the road in view


def test_a_parked_car_in_the_lane_is_rejected_by_the_robust_fit():
    T0, T1 = pose([0.0, 0.0, 0.0]), pose([0.0, 0.0, 1.0])
    plane, length = step_length(T0, T1, car=(9.0, 0.3, 2.5))  # its back covers part of the lane ahead
    assert plane is not None and HEIGHT / plane.distance == pytest.approx(length, rel=0.01)
    assert plane.share < 0.95  # the car's pixels do not match


def test_ground_heights_read_each_pair_and_skip_failed_ones():
    poses = [pose([0.0, 0.0, z]) for z in (0.0, 0.8, 1.8)]
    images = [render(T) for T in poses]
    steps = []
    for T0, T1 in zip(poses, poses[1:]):
        R, t, _ = motion(T0, T1)
        steps.append(Step(R.T, -R.T @ t, "ok"))  # `two_view.Step` holds the inverse motion
    steps.append(Step(np.eye(3), np.zeros(3), "failed"))
    h, c = ground_heights(images + [images[-1]], steps, K, CONF)
    np.testing.assert_allclose(HEIGHT / h[:2], [0.8, 1.0], rtol=0.01)
    assert np.isnan(h[2]) and c[2] == 0 and (c[:2] > 0.5).all()


def test_step_lengths_are_running_medians_of_the_pairs_that_saw_the_road():
    heights = np.array([1.65, np.nan, 1.65 / 2, 1.65 / 1.2, np.nan, np.nan, np.nan, 1.65 / 0.5])
    got = ground_step_lengths(heights, 1.65, window=3)
    # windows of 3 over the seen lengths 1, -, 2, 1.2, -, -, -, 0.5; pair 5 sees none: the nearest seen pair's
    # (the earlier on a tie)
    np.testing.assert_allclose(got, [1.0, 1.5, 1.6, 1.6, 1.2, 1.2, 0.5, 0.5])
    np.testing.assert_allclose(ground_step_lengths(heights, 3.3, window=1)[[0, 2, 3, 7]], [2.0, 4.0, 2.4, 1.0])
    assert ground_step_lengths(np.full(4, np.nan), 1.65, 3) is None


@pytest.mark.parametrize("bad", [0.0, -1.65, float("nan"), float("inf")])
def test_a_bad_camera_height_is_an_input_error(bad):
    with pytest.raises(InputError, match="camera height"):
        GroundConfig(camera_height=bad)
