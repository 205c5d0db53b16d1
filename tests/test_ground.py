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
# `road_distance` reads one way: on this road's texture a step then reads up to about 1.2 % off
ROAD_REL = 0.015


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


def test_a_lens_falloff_fixed_in_the_image_does_not_shorten_the_step():
    """Both frames darkened towards the corners as a lens's vignetting does (1 - 0.35 r^2, r the offset from the
    image's centre over half its width and height, the synthetic world's model; and a round falloff over the
    half-diagonal): the falloff stays where it is while the road moves through the image, which pulled a fit of the
    plane alone towards less motion (4-10 % short); the fit's own falloff gains keep the step."""
    W, H = SIZE
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    oval = 1 - 0.35 * (((u - (W - 1) / 2) / ((W - 1) / 2)) ** 2 + ((v - (H - 1) / 2) / ((H - 1) / 2)) ** 2) / 2
    round_ = 1 - 0.35 * ((u - (W - 1) / 2) ** 2 + (v - (H - 1) / 2) ** 2) / ((W / 2) ** 2 + (H / 2) ** 2)
    T0, T1 = pose([0.0, 0.0, 0.0]), pose([0.02, 0.0, 1.0], yaw_deg=0.3)
    R, t, length = motion(T0, T1)
    I0, I1 = render(T0), render(T1)
    for falloff in (oval, round_):
        plane = fit_road_plane(I0 * falloff, I1 * falloff, K, R, t, CONF)
        assert plane is not None and HEIGHT / plane.distance == pytest.approx(length, rel=0.01)


def test_a_turn_read_with_the_trackers_errors_gives_the_true_step():
    """A sharp turn (3 degrees a frame) handed to the fit with a tracker's errors there (rendered drives: its rotation
    0.1-0.2 degrees off, its direction of travel 4-7 degrees): rotation 0.06 / 0.12 / 0.06 degrees off in pitch / yaw /
    roll, direction 4-5 degrees. A plane fitted under that motion bends to it (10 % short, or no plane at all); the
    road read with the motion free (its rotation held to the tracker's by a prior of the tracker's usual accuracy)
    gives the step's length within a few per cent and its direction within half a degree."""
    from advo.pipeline.classical.ground import road_distance

    T0, T1 = pose([0.0, 0.0, 0.0]), pose([0.05, 0.0, 1.0], yaw_deg=3.0)
    R, t, length = motion(T0, T1)
    I0, I1 = render(T0), render(T1)
    centre = -R.T @ t  # camera 1's centre in frame 0
    for rotation_error, direction_error in (([0.06, 0.12, 0.06], 4.0), ([0.06, -0.12, -0.06], -5.0)):
        R_trk = euler_to_matrix(np.radians(rotation_error)) @ R
        t_trk = euler_to_matrix(np.radians([0.0, direction_error, 0.0])) @ t
        distance, _, direction = road_distance(I0, I1, K, R_trk, t_trk, CONF)
        assert HEIGHT / distance == pytest.approx(length, rel=0.035)
        assert np.degrees(np.arccos(np.clip(direction @ centre, -1, 1))) < 0.5


def test_a_wall_across_the_road_is_no_plane():
    T0, T1 = pose([0.0, 0.0, 0.0]), pose([0.0, 0.0, 1.0])
    assert step_length(T0, T1, wall_z=4.0)[0] is None  # the whole road region sees the wall
    assert step_length(T0, T1, wall_z=40.0)[0] is not None  # far away it leaves the road in view


def test_a_parked_car_in_the_lane_is_rejected_by_the_robust_fit():
    T0, T1 = pose([0.0, 0.0, 0.0]), pose([0.0, 0.0, 1.0])
    plane, length = step_length(T0, T1, car=(11.0, 0.3, 2.5))  # its back covers part of the lane ahead
    # with the motion free as well as the plane, the car's back still pulls the fit by about 2 %
    assert plane is not None and HEIGHT / plane.distance == pytest.approx(length, rel=0.025)
    assert plane.share < 0.95  # the car's pixels do not match


def test_road_distance_reads_one_way_either_way():
    """`road_distance` is exactly the public one-way fit (the same blur, the same arithmetic to the bit): backward,
    frame i+1's road onto frame i under the inverse motion, its direction that fit's t; forward, frame i's onto frame
    i+1, its direction -R^T t of that fit's motion (camera 1's centre in frame 0, either way). Forward, the nearest
    rows leave frame 1; backward, every region pixel lands in frame 0."""
    from advo.pipeline.classical.ground import road_distance, road_region, _prepared, _Matcher

    T0, T1 = pose([0.0, 0.0, 0.0]), pose([0.05, 0.0, 1.1], yaw_deg=0.8)
    I0, I1 = render(T0), render(T1)
    R, t, length = motion(T0, T1)
    true = -R.T @ t
    back, ahead = fit_road_plane(I1, I0, K, R.T, -R.T @ t, CONF), fit_road_plane(I0, I1, K, R, t, CONF)
    centres = (back.direction, -ahead.rotation.T @ ahead.direction)
    for backward, plane, centre in ((True, back, centres[0]), (False, ahead, centres[1])):
        distance, confidence, direction = road_distance(I0, I1, K, R, t, CONF, backward=backward)
        assert distance == plane.distance and confidence == plane.confidence
        np.testing.assert_allclose(direction, centre / np.linalg.norm(centre), rtol=0, atol=1e-15)
        assert HEIGHT / distance == pytest.approx(length, rel=ROAD_REL)
        assert np.degrees(np.arccos(np.clip(direction @ true, -1, 1))) < 0.5
    # the true plane's homography: backward every region pixel lands inside frame 0, forward some leave frame 1
    P0, P1 = _prepared(I0, I1, CONF)
    pixels = road_region(K, SIZE, CONF)
    n = np.array([0.0, 1.0, 0.0])
    in_view = []
    for (A, B, Rw, tw, T_from) in ((P0, P1, R, t * length, T0), (P1, P0, R.T, -R.T @ t * length, T1)):
        m = _Matcher(A, B, K, Rw, pixels, CONF.huber)
        p = np.r_[0.0, 0.0, 0.0, tw, n / (HEIGHT - T_from[1, 3]), 0.0, 0.0]
        in_view.append(m.residuals(p)[1].mean())
    assert in_view[1] == 1.0 and in_view[0] < 0.99


def test_ground_heights_read_each_pair_and_skip_failed_ones():
    poses = [pose([0.0, 0.0, z]) for z in (0.0, 0.8, 1.8)]
    images = [render(T) for T in poses]
    steps = []
    for T0, T1 in zip(poses, poses[1:]):
        R, t, _ = motion(T0, T1)
        steps.append(Step(R.T, -R.T @ t, "ok"))  # `two_view.Step` holds the inverse motion
    steps.append(Step(np.eye(3), np.zeros(3), "failed"))
    h, c, d = ground_heights(images + [images[-1]], steps, K, CONF)
    np.testing.assert_allclose(HEIGHT / h[:2], [0.8, 1.0], rtol=ROAD_REL)
    from advo.pipeline.classical.ground import road_distance  # the pairs read take the two ways in turn, backward first

    for k, backward in ((0, True), (1, False)):
        R, t, _ = motion(poses[k], poses[k + 1])
        assert h[k] == road_distance(images[k], images[k + 1], K, R, t, CONF, backward=backward)[0]
    assert np.isnan(h[2]) and c[2] == 0 and (c[:2] > 0.5).all()
    np.testing.assert_allclose(d[:2], [[0.0, 0.0, 1.0]] * 2, atol=0.005)  # straight ahead, as the step's t
    assert np.isnan(d[2]).all()


def test_step_lengths_are_running_medians_of_the_pairs_that_saw_the_road():
    heights = np.array([1.65, np.nan, 1.65 / 2, 1.65 / 1.2, np.nan, np.nan, np.nan, 1.65 / 0.5])
    got = ground_step_lengths(heights, 1.65, window=3)
    # windows of 3 over the seen lengths 1, -, 2, 1.2, -, -, -, 0.5; pair 5 sees none: the nearest seen pair's
    # (the earlier on a tie)
    np.testing.assert_allclose(got, [1.0, 1.5, 1.6, 1.6, 1.2, 1.2, 0.5, 0.5])
    np.testing.assert_allclose(ground_step_lengths(heights, 3.3, window=1)[[0, 2, 3, 7]], [2.0, 4.0, 2.4, 1.0])
    assert ground_step_lengths(np.full(4, np.nan), 1.65, 3) is None
    held = ground_step_lengths(heights, 1.65, window=3, hold=False)  # pair 5 has none in its window: none
    assert np.isnan(held[5]) and np.array_equal(np.delete(held, 5), np.delete(got, 5))


@pytest.mark.parametrize("bad", [0.0, -1.65, float("nan"), float("inf")])
def test_a_bad_camera_height_is_an_input_error(bad):
    with pytest.raises(InputError, match="camera height"):
        GroundConfig(camera_height=bad)


# ------------------------------------------------------------------------------ advo run's scale source
def _drive(zs=(0.0, 0.8, 1.8)):
    """Rendered frames along z and their steps as the tracker holds them (`two_view.Step`: the inverse motion)."""
    poses = [pose([0.0, 0.0, z]) for z in zs]
    steps = []
    for T0, T1 in zip(poses, poses[1:]):
        R, t, _ = motion(T0, T1)
        steps.append(Step(R.T, -R.T @ t, "ok"))
    return [render(T) for T in poses], steps


def test_ground_lengths_of_the_pairs_asked_for():
    from advo.pipeline.classical.fallback_tracking import ground_lengths

    frames, steps = _drive((0.0, 0.8, 1.8, 2.4))
    steps[2] = None  # untracked
    conf = GroundConfig(camera_height=HEIGHT, window=1)
    lengths, confidence, directions = ground_lengths(frames, steps, np.array([True, False, True]), K, np.eye(4), conf)
    assert lengths[0] == pytest.approx(0.8, rel=ROAD_REL) and confidence[0] > 0.5
    assert np.isnan(lengths[1:]).all() and (confidence[1:] == 0).all()
    np.testing.assert_allclose(directions[0], [0.0, 0.0, 1.0], atol=0.005)
    assert np.isnan(directions[1:]).all()
    T = np.eye(4)
    T[0, 3] = -0.06  # camera 2 beside camera 0: a straight step is as long for both
    assert ground_lengths(frames, steps, np.array([True, False, False]), K, T, conf)[0][0] == pytest.approx(lengths[0])


def test_the_scale_ratio_hand_worked():
    from advo.pipeline.classical.fallback_tracking import scale_ratio

    assert scale_ratio(np.array([1.0, 2.0, np.nan]), np.array([1.1, 1.8, 3.0])) == pytest.approx(1.0)
    assert scale_ratio(np.array([2.0, np.nan]), np.array([np.nan, np.nan])) is None


def test_the_pairs_whose_road_the_run_reads():
    """Of the read pairs: every ROAD_EVERY-th with the road's scale, every RATIO_EVERY-th with the depth's (the
    summary's ratio), none with the depth's and no camera height; hand-worked on eight pairs, one of them unread."""
    from advo.pipeline.classical import fallback
    from advo.pipeline.classical.fallback_config import RotationFallbackConfig

    assert (fallback.ROAD_EVERY, fallback.RATIO_EVERY) == (2, 10)
    wanted = np.array([True, False, True, True, True, True, True, True])  # read pairs 0, 2, 3, 4, 5, 6, 7
    ground = GroundConfig(camera_height=HEIGHT)
    assert np.flatnonzero(list(fallback.road_pairs(wanted, RotationFallbackConfig(ground=ground)))).tolist() == [0, 3, 5, 7]
    depth = RotationFallbackConfig(scale_source="depth", ground=ground)
    assert np.flatnonzero(list(fallback.road_pairs(wanted, depth))).tolist() == [0]
    assert not any(fallback.road_pairs(wanted, RotationFallbackConfig(scale_source="depth")))


def test_the_runs_road_and_its_report(monkeypatch):
    from advo.pipeline.classical import fallback
    from advo.pipeline.classical.fallback_config import RotationFallbackConfig

    frames, steps = _drive()
    depth = np.array([0.9, 1.1])  # the depth net's lengths, 1.125 and 1.1 times short of the road's
    assert RotationFallbackConfig().scale_source == "road"  # the default (docs/experiments.md)
    ground = GroundConfig(camera_height=HEIGHT, camera_height_source="test", window=1)
    conf = RotationFallbackConfig(ground=ground)
    lengths, confidence, _ = fallback.read_road(frames, steps, K, np.eye(4), conf)  # every second read pair: pair 0
    assert lengths[0] == pytest.approx(0.8, rel=ROAD_REL) and np.isnan(lengths[1]) and confidence[1] == 0
    monkeypatch.setattr(fallback, "ROAD_EVERY", 1)
    road = fallback.read_road(frames, steps, K, np.eye(4), conf)
    np.testing.assert_allclose(road[0], [0.8, 1.0], rtol=ROAD_REL)
    report = fallback._road_report(depth, road, conf)
    assert report["road_seen_pairs"] == 2 and report["camera_height_source"] == "test"
    assert report["ground_to_depth_scale_median"] == pytest.approx(np.median(road[0] / depth))
    assert fallback._road_report(depth, road, RotationFallbackConfig(scale_source="depth")) == {}  # no height: no road
    steps[0] = Step(steps[0].R, steps[0].t, "failed")  # a pair the tracker failed on is never read
    assert np.isnan(fallback.read_road(frames, steps, K, np.eye(4), conf)[0][0])
    for retired in ("ground", "combined", "lidar"):
        with pytest.raises(InputError, match="scale_source"):
            RotationFallbackConfig(scale_source=retired)
    with pytest.raises(InputError, match="camera's height"):
        fallback.read_road(frames, steps, K, np.eye(4), RotationFallbackConfig())


def test_the_matcher_reads_more_points_than_remap_takes_in_one_row():
    """cv2.remap takes fewer than 2^15 columns: a full-size KITTI road region at stride 1 holds more points. On a
    linear ramp bilinear reading is exact, so every one of 40000 points reads its own value."""
    from advo.pipeline.classical.ground import _Matcher

    v, u = np.mgrid[0:64, 0:96].astype(np.float32)
    ramp = 2.0 * u + 3.0 * v
    pts = np.random.default_rng(0).uniform([0, 0], [95, 63], (40000, 2))
    match = _Matcher(ramp, ramp, K, np.eye(3), pts, 4.0)
    np.testing.assert_allclose(match.ref, 2.0 * pts[:, 0] + 3.0 * pts[:, 1], atol=1e-2)


def test_the_coarse_match_is_the_full_match_on_every_kth_pixel():
    """The coarse search's matcher reads the same frames at every k-th region pixel: its residuals are the full
    matcher's at those pixels, under a motion, a plane and gains alike."""
    from advo.pipeline.classical.ground import _Matcher

    rng = np.random.default_rng(3)
    I0, I1 = (rng.uniform(0, 255, (64, 96)).astype(np.float32) for _ in range(2))
    pts = rng.uniform([10, 30], [85, 60], (1001, 2))
    full = _Matcher(I0, I1, K, np.eye(3), pts, 4.0)
    sub = full.coarse(4)
    p = np.r_[0.001, -0.002, 0.0005, 0.01, 0.0, -1.0, 0.0, 0.6, 0.05, 0.02, -0.01]
    r_full, ok_full, _ = full.residuals(p)
    r_sub, ok_sub, _ = sub.residuals(p)
    assert len(r_sub) == 251 and ok_full[::4].any()
    np.testing.assert_array_equal(ok_sub, ok_full[::4])
    np.testing.assert_allclose(r_sub, r_full[::4], rtol=0, atol=1e-9)
    full.residuals(p * 0.5)  # the full matcher's buffers and rotation cache are its own
    np.testing.assert_allclose(sub.residuals(p)[0], r_sub, rtol=0, atol=0)


def test_real_kitti_frames_road_step_is_the_stereo_step():
    """Six real KITTI frames (sequence 00, grey camera 0, full size): the road plane's step 0 -> 1, at KITTI's 1.65 m
    and the tracker's own motion, is the step KITTI's calibrated stereo pair measures (frame 0's SGBM depth, PnP onto
    frame 1's tracks): both about 0.67 m. The ground-truth pose says 0.86 m; over these frames its steps disagree
    with the images' (the stereo and the road agree with each other, and the stereo road lies 1.65-1.7 m below)."""
    import cv2

    from _paths import SHARED
    from advo.pipeline.classical.config import ClassicalVOConfig
    from advo.pipeline.classical.odometry import estimate_steps
    from advo.pipeline.classical.ground import road_distance
    from advo.pipeline.data.kitti import open_sequence

    seq = open_sequence(SHARED / "kitti" / "real", "00")
    K0, (L, R1, I1) = seq.calib.K(0), (seq.image(i, cam)[..., 0] for i, cam in ((0, 0), (0, 1), (1, 0)))
    f, baseline = K0[0, 0], seq.calib.baseline(0, 1)
    sgbm = cv2.StereoSGBM_create(0, 128, 7, P1=8 * 49, P2=32 * 49, uniquenessRatio=10, speckleWindowSize=100,
                                 speckleRange=2, mode=cv2.STEREO_SGBM_MODE_HH)
    disp = sgbm.compute(L, R1).astype(np.float32) / 16
    corners = cv2.goodFeaturesToTrack(L, 3000, 0.01, 8)
    tracked, status, _ = cv2.calcOpticalFlowPyrLK(L, I1, corners, None, winSize=(21, 21), maxLevel=3)
    back, status_back, _ = cv2.calcOpticalFlowPyrLK(I1, L, tracked, None, winSize=(21, 21), maxLevel=3)
    p0, p1 = corners[:, 0], tracked[:, 0]
    d = disp[p0[:, 1].round().astype(int), p0[:, 0].round().astype(int)]
    good = (status.ravel() == 1) & (status_back.ravel() == 1) & (np.linalg.norm(back[:, 0] - p0, axis=1) < 0.5) & (d > 3)
    X = np.c_[p0[good], np.ones(good.sum())] @ np.linalg.inv(K0).T * (f * baseline / d[good])[:, None]
    _, _, t_pnp, _ = cv2.solvePnPRansac(X, p1[good], K0, None, reprojectionError=1.0, iterationsCount=500)
    stereo_step = float(np.linalg.norm(t_pnp))

    step = estimate_steps([seq.image(0, 0), seq.image(1, 0)], K0, ClassicalVOConfig(), progress=False)[0]
    R = step.R.T  # `two_view.Step` holds the inverse motion
    distance, _, _ = road_distance(L, I1, K0, R, -R @ step.t, GroundConfig())
    assert 0.6 < stereo_step < 0.75
    assert 1.65 / distance == pytest.approx(stereo_step, rel=0.03)


@pytest.mark.parametrize("key, bad", [("min_depression_deg", -1.0), ("min_depression_deg", 90.0),
                                      ("min_depression_deg", float("nan")), ("window", 4)])
def test_the_road_region_must_start_below_the_horizon_and_the_window_be_odd(key, bad):
    with pytest.raises(InputError, match=f"ground.{key}"):
        GroundConfig(**{key: bad})
    GroundConfig(min_depression_deg=0.0, window=1)  # the horizon's row on, and no running median: fine


def test_road_calibration_hand_worked():
    from advo.pipeline.classical.fallback_combine import road_calibration

    own = np.array([1.0, 1.0, 2.0, 1.0, 1.0, 1.0])
    road = np.array([1.2, np.nan, 2.6, 1.3, 1.2, np.nan])  # ratios 1.2, -, 1.3, 1.3, 1.2
    # a window wider than the drive: one factor, the median of the four ratios
    np.testing.assert_allclose(road_calibration(own, road, 99, 1), 1.25)
    # window 3 (one pair either side) with at least 2 ratios in it, else the drive's median 1.25
    np.testing.assert_allclose(road_calibration(own, road, 3, 2), [1.25, 1.25, 1.3, 1.3, 1.25, 1.25])
    np.testing.assert_allclose(road_calibration(own, road, 3, 1), [1.2, 1.25, 1.3, 1.3, 1.25, 1.2])
    # fewer road pairs than min_pairs: the scale is left alone
    np.testing.assert_array_equal(road_calibration(own, road, 99, 5), np.ones(6))
    with pytest.raises(ValueError, match="road_calibration"):
        road_calibration(own, road[:3], 3, 1)


def test_the_road_source_carries_the_trajectory_onto_the_road():
    """A drive whose AD-VO steps are 0.8 times the road's (a net whose scale is off): with scale_source road
    the chained trajectory's length is the road's; with depth it keeps the net's."""
    from advo.pipeline.classical import fallback
    from advo.pipeline.classical.fallback_combine import road_calibration

    frames, steps = _drive((0.0, 0.8, 1.8, 2.4))
    ground = GroundConfig(camera_height=HEIGHT, camera_height_source="test", window=1)
    road, confidence, _ = fallback.ground_lengths(frames, steps, np.ones(3, bool), K, np.eye(4), ground)
    assert (confidence > 0).all()
    own = 0.8 * road
    np.testing.assert_allclose(own * road_calibration(own, road, 301, 3), road, rtol=1e-12)


def test_pairs_between_the_roads_readings_take_their_running_median():
    """The road read on pairs 0 and 3 of four (steps 0.8, 1.0, 0.6, 0.8 m): with a window of 3 pairs 1 and 2 take
    the length of the read pair beside them; with a window of 1 they have none."""
    from advo.pipeline.classical.fallback_tracking import ground_lengths

    frames, steps = _drive((0.0, 0.8, 1.8, 2.4, 3.2))
    asked = np.array([True, False, False, True])
    lengths, confidence, _ = ground_lengths(frames, steps, asked, K, np.eye(4), GroundConfig(camera_height=HEIGHT, window=3))
    assert (confidence[[0, 3]] > 0).all() and (confidence[[1, 2]] == 0).all()
    np.testing.assert_allclose(lengths, [0.8, 0.8, 0.8, 0.8], rtol=0.05)  # one pair read one way: within 5 %
    assert lengths[1] == pytest.approx(lengths[0], rel=1e-12) and lengths[2] == pytest.approx(lengths[3], rel=1e-12)
    alone = ground_lengths(frames, steps, asked, K, np.eye(4), GroundConfig(camera_height=HEIGHT, window=1))[0]
    assert np.isnan(alone[[1, 2]]).all() and alone[0] == pytest.approx(0.8, rel=ROAD_REL)
    steps[1] = Step(steps[1].R, steps[1].t, "failed")  # a pair the tracker failed on has no step to give a length
    assert np.isnan(ground_lengths(frames, steps, asked, K, np.eye(4), GroundConfig(camera_height=HEIGHT, window=3))[0][1])


def test_steps_take_the_roads_lengths_where_it_gives_one_hand_worked():
    """`onto_road`: the road's length where it has one, the calibration's factor elsewhere, a standing step kept;
    `fallback.road_scale` on motions whose lengths change with the speed while the net's scale drifts."""
    from advo.pipeline.classical import fallback
    from advo.pipeline.classical.fallback_combine import onto_road

    own = np.array([1.0, 1.0, 2.0, 0.0, 1.0])
    road = np.array([1.2, np.nan, 2.6, 1.0, np.nan])
    factors, taken = onto_road(own, road, np.full(5, 1.1))
    np.testing.assert_allclose(factors, [1.2, 1.1, 1.3, 1.0, 1.1])
    assert taken.tolist() == [True, False, True, False, False]  # the standing step takes no length
    with pytest.raises(ValueError, match="onto_road"):
        onto_road(own, road[:3], np.ones(5))
    true = np.linspace(0.5, 1.5, 40)  # speeding up; the net reads 0.6 of it at first, 0.9 at the end
    motions = np.tile(np.eye(4), (40, 1, 1))
    motions[:, 2, 3] = true * np.linspace(0.6, 0.9, 40)
    seen = np.where(np.arange(40) % 2 == 0, true, np.nan)  # the road gives every other pair's length
    factors, taken, calibration = fallback.road_scale(motions, seen)
    assert np.array_equal(taken, np.isfinite(seen))
    lengths = motions[:, 2, 3] * factors
    np.testing.assert_allclose(lengths[::2], true[::2], rtol=1e-12)  # the road's own, exactly
    ratio = seen[::2] / motions[::2, 2, 3]
    np.testing.assert_allclose(calibration, np.median(ratio))  # a window wider than the drive: one factor
    np.testing.assert_allclose(lengths[1::2], motions[1::2, 2, 3] * np.median(ratio), rtol=1e-12)


def test_steps_take_the_roads_directions_where_it_read_one_hand_worked():
    """`fallback.onto_road_directions`: a step the road read is turned onto the road's direction, its length kept;
    a step it did not read (NaN) and a standing one are kept; the rotations are never touched."""
    from advo.pipeline.classical import fallback

    motions = np.tile(np.eye(4), (3, 1, 1))
    motions[:, :3, 3] = [[0.0, 0.0, 2.0], [0.3, 0.0, 0.4], [0.0, 0.0, 0.0]]
    motions[1, :3, :3] = euler_to_matrix(np.radians([0.0, 3.0, 0.0]))
    directions = np.array([[0.6, 0.0, 0.8], [np.nan] * 3, [0.0, 0.0, 1.0]])
    before = motions.copy()
    turned = fallback.onto_road_directions(motions, directions)
    assert turned.tolist() == [True, False, False]
    np.testing.assert_allclose(motions[0, :3, 3], [1.2, 0.0, 1.6], atol=1e-12)  # length 2 along (0.6, 0, 0.8)
    np.testing.assert_array_equal(motions[1:], before[1:])
    np.testing.assert_array_equal(motions[:, :3, :3], before[:, :3, :3])
