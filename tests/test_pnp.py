"""PnP on tracks with depth (`advo.pipeline.classical.pnp`, ``fallback.source="pnp"``): hand-built scenes whose
motion is known, against the analytic projection, and the run's plumbing of the option."""
from __future__ import annotations

import numpy as np
import pytest

from advo.depth.errors import InputError
from advo.pipeline.classical.config import ClassicalVOConfig
from advo.pipeline.classical.fallback import RotationFallbackConfig
from advo.pipeline.classical.pnp import joint_step, lift, pnp_step, pnp_steps
from advo.vo.geometry import euler_to_matrix

K = np.array([[300.0, 0.0, 320.0], [0.0, 300.0, 96.0], [0.0, 0.0, 1.0]])  # a 640 x 192 camera
SIZE = (640, 192)


def _project(X: np.ndarray) -> np.ndarray:
    x = X @ K.T
    return x[:, :2] / x[:, 2:]


def _facade(depth_m: float = 8.0):
    """Pixels (M, 2) on a grid over a frontal facade ``depth_m`` away and its depth map (48, 160) at a quarter size."""
    u, v = np.meshgrid(np.linspace(40, 600, 15), np.linspace(20, 172, 8))
    return np.c_[u.ravel(), v.ravel()], np.full((48, 160), depth_m)


def test_levenberg_marquardt_fits_a_known_curve_and_huber_weighs_by_hand():
    from advo.pipeline.classical.least_squares import huber_weights, levenberg_marquardt

    x = np.linspace(0.0, 2.0, 30)
    y = 3.0 * np.exp(-1.5 * x) + 0.5
    fit, cost = levenberg_marquardt(lambda p: p[0] * np.exp(-p[1] * x) + p[2] - y, np.array([1.0, 0.5, 0.0]), iters=50)
    np.testing.assert_allclose(fit, [3.0, 1.5, 0.5], atol=1e-5)
    assert cost < 1e-10
    np.testing.assert_allclose(huber_weights(np.array([0.2, -0.5, 2.0, -8.0]), 0.5), [1.0, 1.0, 0.5, 0.25])


def test_levenberg_marquardt_with_an_analytic_jacobian_fits_the_same_curve():
    from advo.pipeline.classical.least_squares import levenberg_marquardt

    x = np.linspace(0.0, 2.0, 30)
    y = 3.0 * np.exp(-1.5 * x) + 0.5
    residuals = lambda p: p[0] * np.exp(-p[1] * x) + p[2] - y
    jacobian = lambda p: np.column_stack([np.exp(-p[1] * x), -p[0] * x * np.exp(-p[1] * x), np.ones_like(x)])
    fit, cost = levenberg_marquardt(residuals, np.array([1.0, 0.5, 0.0]), iters=50, jacobian=jacobian)
    np.testing.assert_allclose(fit, [3.0, 1.5, 0.5], atol=1e-7)
    assert cost < 1e-14
    calls = []
    levenberg_marquardt(lambda p: calls.append(1) or residuals(p), np.array([1.0, 0.5, 0.0]), iters=3, jacobian=jacobian)
    assert len(calls) <= 3 * 2 + 1  # no residual evaluations for a Jacobian: the start and each step's trials


def test_the_heading_refinements_analytic_jacobian_matches_differences():
    """dE/dx (Rodrigues' own Jacobian, the heading's derivative) and the Sampson errors' derivative through it,
    against central differences of `sampson_px` over `_motion`'s parameters, for both heading signs; `SampsonTerms`'
    linear map against the direct formula."""
    from advo.pipeline.classical.two_view import SampsonTerms, _essential_and_derivatives, _motion, _skew, sampson_px

    rng = np.random.default_rng(5)
    x0 = np.c_[rng.normal(size=(60, 2)) * 0.3, np.ones(60)]
    x1 = x0 + np.c_[rng.normal(size=(60, 2)) * 0.01, np.zeros(60)]
    x = np.array([0.05, -0.1, 0.02, 0.1, -0.05])
    for sign in (1.0, -1.0):
        E, dE = _essential_and_derivatives(x, sign)
        R, t = _motion(x, sign)
        np.testing.assert_allclose(E, _skew(t) @ R, atol=1e-15)
        np.testing.assert_allclose(_essential_and_derivatives(x, sign, derivatives=False), E, atol=0)
        terms = SampsonTerms(x0, x1, 300.0)
        r, J = terms.residuals_and_jacobian(E, dE)
        np.testing.assert_allclose(r, sampson_px(R, t, x0, x1, 300.0), atol=1e-12)  # the direct formula
        np.testing.assert_allclose(terms.residuals(E), r, atol=1e-12)
        h = 1e-6 * np.eye(5)
        numeric = np.stack([(sampson_px(*_motion(x + h[k], sign), x0, x1, 300.0)
                             - sampson_px(*_motion(x - h[k], sign), x0, x1, 300.0)) / 2e-6 for k in range(5)], 1)
        assert np.abs(numeric).max() > 10.0
        np.testing.assert_allclose(J, numeric, rtol=0, atol=1e-6)


def test_the_whole_refinement_cost_has_its_analytic_jacobian_with_the_coupled_prior():
    """`forward_cost`'s Jacobian, the prior's rows with a coupling to the yaw included, against central differences of
    its residuals (Huber weights on, a prior centre off the parameters)."""
    from advo.pipeline.classical.two_view import SampsonTerms, forward_cost

    rng = np.random.default_rng(6)
    x0 = np.c_[rng.normal(size=(60, 2)) * 0.3, np.ones(60)]
    x1 = x0 + np.c_[rng.normal(size=(60, 2)) * 0.01, np.zeros(60)]
    x = np.array([0.01, 0.03, -0.01, 0.06, -0.02])
    for coupling in (0.0, 1.5):
        residuals, jacobian, centre = forward_cost(SampsonTerms(x0, x1, 300.0), 1.0, 0.5, 57.3, np.array([0.02, 0.01]),
                                                   coupling, prior_yaw=0.01)
        np.testing.assert_allclose(centre(x), [0.02 + coupling * (0.03 - 0.01), 0.01], atol=1e-15)  # hand-worked
        h = 1e-6 * np.eye(5)
        numeric = np.stack([(residuals(x + h[k]) - residuals(x - h[k])) / 2e-6 for k in range(5)], 1)
        np.testing.assert_allclose(jacobian(x), numeric, rtol=0, atol=1e-5)
        assert abs(jacobian(x)[-2, 1] + 57.3 * coupling) < 1e-12  # the coupled row: d(prior)/d(yaw)


def test_huber_slope_is_the_derivative_of_the_robust_residual():
    from advo.pipeline.classical.least_squares import huber_slope, huber_weights

    r = np.array([-3.1, -0.7, -0.3, 0.1, 0.45, 0.6, 2.2])
    h = 1e-7
    numeric = ((r + h) * huber_weights(r + h, 0.5) - (r - h) * huber_weights(r - h, 0.5)) / (2 * h)
    np.testing.assert_allclose(huber_slope(r, 0.5), numeric, atol=1e-7)
    np.testing.assert_allclose(huber_slope(np.array([0.2, 2.0, -8.0]), 0.5), [1.0, 0.25, 0.125])


def test_sampson_px_is_zero_on_exact_tracks_and_batches_row_by_row():
    from advo.pipeline.classical.two_view import sampson_px

    rng = np.random.default_rng(4)
    X = np.column_stack([rng.uniform(-5, 5, 40), rng.uniform(-2, 1.5, 40), rng.uniform(4, 30, 40)])
    R = euler_to_matrix(np.array([0.01, -0.03, 0.002])).T
    t = np.array([0.05, -0.01, -0.9])  # frame i -> i+1 coordinates
    x0 = X / X[:, 2:]
    X1 = X @ R.T + t
    x1 = X1 / X1[:, 2:]
    assert np.abs(sampson_px(R, t, x0, x1, 300.0)).max() < 1e-10  # the epipolar constraint holds exactly
    Rs = np.stack([euler_to_matrix(e) for e in rng.normal(scale=0.05, size=(5, 3))])
    ts = rng.normal(size=(5, 3))
    batch = sampson_px(Rs, ts, x0, x1, 300.0)  # five wrong motions at once
    assert batch.shape == (5, 40) and np.abs(batch).max() > 1.0
    np.testing.assert_allclose(batch, np.stack([sampson_px(Rk, tk, x0, x1, 300.0) for Rk, tk in zip(Rs, ts)]),
                               rtol=1e-12, atol=1e-12)


def test_lift_inverts_the_projection():
    pixels, _ = _facade()
    X = lift(pixels, np.full(len(pixels), 8.0), K)
    np.testing.assert_allclose(X[:, 2], 8.0)
    np.testing.assert_allclose(_project(X), pixels, atol=1e-9)
    with pytest.raises(ValueError, match="lift"):
        lift(pixels, np.ones(3), K)


def test_pnp_reads_a_slow_turn_in_front_of_one_flat_facade_at_its_metric_length():
    """A 2-degree left turn while creeping 0.3 m (plus 2 cm sideways) in front of one plane: the essential
    matrix's worst case (planar, short baseline); PnP on the depth returns the motion, metric."""
    pixels, depth = _facade()
    R_ji = euler_to_matrix(np.array([0.0, np.radians(2.0), 0.0]))  # frame i+1 in frame i
    T_ji = np.array([0.02, 0.0, 0.3])
    X0 = lift(pixels, np.full(len(pixels), 8.0), K)
    X1 = (X0 - T_ji) @ R_ji  # frame-i points in frame i+1: R_ji^T (X - T_ji)
    step = pnp_step(pixels, _project(X1), depth, SIZE, K, ClassicalVOConfig())
    assert step is not None and step.status == "ok"
    np.testing.assert_allclose(step.R, R_ji, atol=1e-7)
    np.testing.assert_allclose(step.t, T_ji, atol=1e-6)


def test_pnp_votes_outlying_tracks_out():
    pixels, depth = _facade()
    R_ji = euler_to_matrix(np.array([0.0, np.radians(-1.0), 0.0]))
    T_ji = np.array([0.0, 0.0, 0.5])
    p1 = _project((lift(pixels, np.full(len(pixels), 8.0), K) - T_ji) @ R_ji)
    p1[::6] += 25.0  # every sixth track jumped: mismatches
    step = pnp_step(pixels, p1, depth, SIZE, K, ClassicalVOConfig())
    np.testing.assert_allclose(step.R, R_ji, atol=1e-7)
    np.testing.assert_allclose(step.t, T_ji, atol=1e-6)
    assert len(step.pixels) == len(pixels) - len(pixels[::6])


def test_pnp_gives_up_without_enough_tracks_with_depth():
    pixels, depth = _facade()
    p1 = pixels + 1.0
    conf = ClassicalVOConfig()
    assert pnp_step(pixels, p1, np.zeros_like(depth), SIZE, K, conf) is None  # sky everywhere: no depth
    assert pnp_step(pixels, p1, np.full_like(depth, 80.0), SIZE, K, conf) is None  # beyond max_depth
    assert pnp_step(pixels[:5], p1[:5], depth, SIZE, K, conf) is None  # too few tracks
    with pytest.raises(ValueError, match="pnp_step"):
        pnp_step(pixels, p1[:-1], depth, SIZE, K, conf)


def _two_walls():
    """A facade ahead-left at 6-9 m and a far wall on the right (planes in inverse depth, so the bilinear depth
    lookup is exact), 400 random tracks over both, and the depth map (48, 160) at a quarter size."""
    def inv_depth(u, v):
        return np.where(u < 320, 1 / 6.0 - (u / 320) * (1 / 6.0 - 1 / 9.0), 1 / 20.0 + (v / 192) * 0.01)

    uu, vv = np.meshgrid((np.arange(160) + 0.5) * 4 - 0.5, (np.arange(48) + 0.5) * 4 - 0.5)
    rng = np.random.default_rng(0)
    p0 = np.c_[rng.uniform(20, 620, 400), rng.uniform(10, 182, 400)]
    return p0, 1 / inv_depth(p0[:, 0], p0[:, 1]), 1 / inv_depth(uu, vv), uu < 320, rng


def _yaw_deg(R):
    return float(np.degrees(np.arctan2(R[0, 2], R[2, 2])))


def test_joint_keeps_the_yaw_where_the_near_facades_depth_is_off():
    """Tracks good to 0.1 px over two walls, a 2-degree turn creeping 0.3 m. On the exact depth PnP and the joint
    refinement both return the motion; with the near facade's depth 20 % too far (a depth net's typical miss),
    PnP trades yaw for translation (0.09 degrees off here) while the joint estimate, whose epipolar errors do not
    depend on depth, stays within 0.03 degrees."""
    p0, Z, depth, near, rng = _two_walls()
    R_ji = euler_to_matrix(np.array([0.0, np.radians(2.0), 0.0]))
    T_ji = np.array([0.03, 0.0, 0.3])
    p1 = _project((lift(p0, Z, K) - T_ji) @ R_ji) + rng.normal(0.0, 0.1, p0.shape)
    conf = ClassicalVOConfig()
    for step in (pnp_step(p0, p1, depth, SIZE, K, conf), joint_step(p0, p1, depth, SIZE, K, conf)):
        assert step.status == "ok"
        assert abs(_yaw_deg(step.R) - 2.0) < 0.01
        np.testing.assert_allclose(step.t, T_ji, atol=5e-3)
    biased = np.where(near, depth * 1.2, depth)
    pnp, joint = pnp_step(p0, p1, biased, SIZE, K, conf), joint_step(p0, p1, biased, SIZE, K, conf)
    assert abs(_yaw_deg(pnp.R) - 2.0) > 0.05  # the case the joint refinement is for
    assert abs(_yaw_deg(joint.R) - 2.0) < 0.03
    assert abs(np.linalg.norm(joint.t) - np.linalg.norm(T_ji)) < 0.1  # the metric length, within the depth's error


def test_joint_reports_a_standing_camera_and_gives_up_without_depth():
    p0, _, depth, _, _ = _two_walls()
    conf = ClassicalVOConfig()
    still = joint_step(p0, p0.copy(), depth, SIZE, K, conf)
    assert still.status == "static"
    np.testing.assert_allclose(still.R, np.eye(3))
    assert joint_step(p0, p0 + 2.0, np.zeros_like(depth), SIZE, K, conf) is None
    with pytest.raises(ValueError, match="method"):
        pnp_steps([], [], K, conf, method="icp")


def test_a_bad_source_fails_where_the_config_is_built():
    with pytest.raises(InputError, match="fallback.source"):
        RotationFallbackConfig(source="lidar")
    with pytest.raises(InputError, match="pnp_threshold_px"):
        RotationFallbackConfig(pnp_threshold_px=0.0)
    with pytest.raises(InputError, match="depth_weight"):
        RotationFallbackConfig(depth_weight=0.0)


def test_the_run_takes_pnps_metric_motion_in_gated_pairs(monkeypatch):
    """``source="pnp"`` in the run's fallback: PnP (stubbed) gets each span's frames and the metric depth of
    each pair's first frame (a wall 5 m away); a gated pair takes its rotation, and under
    ``translation="classical"`` its metric step as it is; a pair PnP failed on keeps the net's motion."""
    from types import SimpleNamespace

    import advo.pipeline.classical.pnp as pnp
    from advo.pipeline.classical.two_view import Step
    from advo.pipeline.stages import run
    from advo.vo.geometry import integrate, relative_poses

    turn = euler_to_matrix(np.array([0.0, np.radians(2.0), 0.0]))
    seen = {}

    def fake_pnp_steps(images, depths, K, conf, threshold_px=1.0, method="pnp", depth_weight=0.1):
        seen["frames"], seen["depths"], seen["threshold"] = len(images), [float(np.median(d)) for d in depths], threshold_px
        return [Step(turn, np.array([0.05, 0.0, 0.3]), "ok"), Step(np.eye(3), np.zeros(3), "failed"),
                Step(turn, np.array([0.0, 0.0, 0.25]), "ok"), Step(turn, np.array([0.0, 0.0, 0.25]), "ok")]

    monkeypatch.setattr(pnp, "pnp_steps", fake_pnp_steps)
    calib = SimpleNamespace(fx_over_width=lambda cam: 0.311, K=lambda cam: np.eye(3), T_cam_cam0=lambda cam: np.eye(4),
                            image_size=lambda cam: (16, 8))
    seq = SimpleNamespace(calib=calib, __len__=lambda: 5)
    backing = integrate(np.tile(np.eye(3), (4, 1, 1)), np.tile([0.0, 0.0, -0.2], (4, 1)))  # the net reads a step back
    walls = [np.full((8, 16), 0.311 / 5.0, dtype=np.float32)] * 5
    conf = RotationFallbackConfig(source="pnp", translation="classical", pnp_threshold_px=2.0)
    poses, swapped, blended, _ = run.apply_classical_fallback(seq, 2, backing, walls, 1.0, conf)
    assert swapped == 3 and blended == 0 and seen["frames"] == 5 and seen["threshold"] == 2.0
    np.testing.assert_allclose(seen["depths"], [5.0] * 5, rtol=1e-6)  # metres, from the cached disparity
    motions = relative_poses(poses)
    np.testing.assert_allclose(motions[:, :3, 3], [[0.05, 0.0, 0.3], [0.0, 0.0, -0.2], [0.0, 0.0, 0.25], [0.0, 0.0, 0.25]],
                               atol=1e-9)
    np.testing.assert_allclose(motions[1, :3, :3], np.eye(3), atol=1e-12)  # the failed pair: the net's own
    np.testing.assert_allclose(motions[[0, 2, 3], :3, :3], np.stack([turn] * 3), atol=1e-9)
    kept = relative_poses(run.apply_classical_fallback(seq, 2, backing, walls, 1.0,
                                                           RotationFallbackConfig(source="pnp", length_blend=0.0))[0])
    np.testing.assert_allclose(kept[:, :3, 3], relative_poses(backing)[:, :3, 3], atol=1e-9)  # translation="advo": the net's steps
    poses, swapped, blended, relengthed = run.apply_classical_fallback(seq, 2, backing, walls, 1.0, RotationFallbackConfig(source="pnp"))
    halfway = relative_poses(poses)
    assert (swapped, relengthed) == (3, 3)  # the failed pair is neither
    # lengths halfway to PnP's (0.3041, -, 0.25, 0.25) along the net's direction, which PnP does not get a say in:
    # the two readings disagree here on the sign of the step, and only the rotation and the length are blended
    np.testing.assert_allclose(halfway[:, :3, 3], [[0.0, 0.0, -(0.2 + np.hypot(0.05, 0.3)) / 2], [0.0, 0.0, -0.2],
                                                   [0.0, 0.0, -0.225], [0.0, 0.0, -0.225]], atol=1e-9)


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    from advo.pipeline.cli import main as cli

    root = tmp_path_factory.mktemp("pnp") / "world"
    assert cli(["synth", "--out", str(root), "--seq", "00", "--procedural", "--frames", "12", "--size", "384x128",
                "--seed", "3"]) == 0
    return root


@pytest.mark.parametrize("method, yaw_tol_deg, heading_tol_deg", [("pnp", 0.5, 10.0), ("joint", 0.1, 3.0)])
def test_pnp_steps_on_the_worlds_exact_depth_follow_the_ground_truth(world, method, yaw_tol_deg, heading_tol_deg):
    """Rendered frames of camera 2 with the world's exact depth: every step, conjugated into camera 0, matches the
    ground-truth motion (a reference the renderer fixes, independent of the method) in yaw and metric step.
    PnP alone is the looser (0.33 degrees of yaw and 8 of heading at worst here: few of this small, fast drive's
    tracks agree to 1 px); the epipolar errors hold the joint estimate to 0.1 and 3."""
    import cv2

    from advo.pipeline.classical.odometry import to_cam0
    from advo.pipeline.data.kitti import CameraImages, open_sequence
    from advo.vo.geometry import relative_poses, to_homogeneous

    seq = open_sequence(world, "00")
    depth_dir = world / "sequences" / "00" / "depth_2"
    depths = [cv2.imread(str(p), cv2.IMREAD_UNCHANGED).astype(np.float64) / 256.0 for p in sorted(depth_dir.glob("*.png"))]
    images = CameraImages(seq, 2)
    steps = pnp_steps(images, depths, seq.calib.K(2), ClassicalVOConfig(), method=method)
    assert [s.status for s in steps] == ["ok"] * (len(depths) - 1)
    motions = to_cam0(to_homogeneous(np.stack([s.R for s in steps]), np.stack([s.t for s in steps])), seq.calib.T_cam_cam0(2))
    truth = relative_poses(seq.poses)
    yaw = lambda m: np.degrees(np.arctan2(m[:, 0, 2], m[:, 2, 2]))
    assert np.abs(yaw(motions) - yaw(truth)).max() < yaw_tol_deg
    length, true_length = np.linalg.norm(motions[:, :3, 3], axis=1), np.linalg.norm(truth[:, :3, 3], axis=1)
    assert true_length.min() > 1.0  # it moves: the lengths are a real check
    assert np.abs(length / true_length - 1).max() < 0.12  # tracks over this small, fast drive are good to a few per cent
    assert abs(length.mean() / true_length.mean() - 1) < 0.04
    heading = motions[:, :3, 3] / length[:, None]
    assert (heading @ (truth[:, :3, 3] / true_length[:, None]).T).diagonal().min() > np.cos(np.radians(heading_tol_deg))
