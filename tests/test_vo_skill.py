"""Motion skill (vo.skill): exact on hand-built drives, 0 for the constant predictor, real KITTI 09 as truth."""

import numpy as np
import pytest

from advo.vo import geometry as G
from advo.vo.pose_io import read_kitti_poses
from advo.vo.skill import frame_motions, masked_errors, mean_motion, motion_skill, pooled_skill

from _paths import SHARED  # noqa: E402


def drive(steps_m, yaws_rad) -> np.ndarray:
    """Poses of a planar drive: each frame moves steps_m[i] forward, then turns yaws_rad[i] (about camera y)."""
    euler = np.zeros((len(steps_m), 3))
    euler[:, 1] = yaws_rad
    trans = np.zeros((len(steps_m), 3))
    trans[:, 2] = steps_m
    return G.integrate_euler(euler, trans)


def test_frame_motions_inverts_integration():
    rng = np.random.default_rng(1)
    poses = drive(rng.uniform(0.5, 1.5, 50), rng.normal(0, 0.02, 50))
    euler, trans = frame_motions(poses)
    assert euler.shape == trans.shape == (50, 3)
    np.testing.assert_allclose(G.integrate_euler(euler, trans), poses, atol=1e-9)


def test_perfect_prediction_has_skill_one_and_constant_has_zero():
    rng = np.random.default_rng(2)
    steps, yaws = rng.uniform(0.6, 1.4, 200), rng.normal(0, 0.03, 200)
    gt = drive(steps, yaws)
    ref = {"euler": np.array([0.0, 0.0, 0.0]), "trans": np.array([0.0, 0.0, 1.0])}
    perfect = motion_skill(gt, gt, ref)
    assert perfect["forward"]["skill"] == pytest.approx(1.0) and perfect["yaw"]["skill"] == pytest.approx(1.0)
    assert perfect["yaw"]["correlation"] == pytest.approx(1.0)
    # The constant predictor (1 m forward, no turn, every frame) is exactly the reference: skill 0.
    constant = motion_skill(drive(np.ones(200), np.zeros(200)), gt, ref)
    assert constant["forward"]["skill"] == pytest.approx(0.0, abs=1e-9)
    assert constant["yaw"]["skill"] == pytest.approx(0.0, abs=1e-9)
    assert np.isnan(constant["yaw"]["correlation"])
    # Hand-worked: reference RMSE of the forward step is RMS(steps - 1); a 10 % scale error costs 0.1 * RMS(steps).
    assert constant["forward"]["reference_rmse"] == pytest.approx(np.sqrt(np.mean((steps - 1) ** 2)), rel=1e-9)
    scaled = motion_skill(drive(1.1 * steps, yaws), gt, ref)
    assert scaled["forward"]["rmse"] == pytest.approx(0.1 * np.sqrt(np.mean(steps ** 2)), rel=1e-6)
    assert scaled["yaw"]["skill"] == pytest.approx(1.0)
    assert scaled["forward"]["mean_pred"] == pytest.approx(1.1 * steps.mean(), rel=1e-6)


def test_worse_than_constant_is_negative_and_pooling_weights_by_count():
    rng = np.random.default_rng(3)
    gt = drive(rng.uniform(0.8, 1.2, 100), rng.normal(0, 0.01, 100))
    ref = mean_motion([gt])
    flipped_turns = drive(frame_motions(gt)[1][:, 2], -frame_motions(gt)[0][:, 1])
    s = motion_skill(flipped_turns, gt, ref)
    assert s["yaw"]["skill"] < -2 and s["yaw"]["correlation"] == pytest.approx(-1.0)
    a = motion_skill(gt, gt, ref)
    pooled = pooled_skill([a, s], [100, 100])
    expected = 1 - s["yaw"]["rmse"] ** 2 / (a["yaw"]["reference_rmse"] ** 2 + s["yaw"]["reference_rmse"] ** 2)
    assert pooled["yaw"] == pytest.approx(expected)


def test_mean_motion_of_real_kitti_and_errors():
    poses = read_kitti_poses(SHARED / "kitti" / "poses" / "09.txt")
    ref = mean_motion([poses[:800], poses[800:]])
    euler, trans = frame_motions(poses)
    keep = np.ones(len(trans), bool)
    keep[799] = False  # the pair across the split is not in either part
    np.testing.assert_allclose(ref["trans"], trans[keep].mean(0), rtol=1e-9)
    assert 0.9 < ref["trans"][2] < 1.3  # KITTI 09 drives about 1 m per frame, forward
    with pytest.raises(ValueError, match="differ"):
        motion_skill(poses[:10], poses[:11], ref)
    with pytest.raises(ValueError, match="N >= 2"):
        frame_motions(poses[:1])


def test_masked_errors_on_a_hand_built_turn():
    # 10 straight frames at 1 m, then 10 turning frames (0.05 rad each) at 0.5 m; the "net" reads the turn
    # at 60 % of its size and 0.3 m per turning frame, the straight frames exactly.
    steps, yaws = np.r_[np.ones(10), np.full(10, 0.5)], np.r_[np.zeros(10), np.full(10, 0.05)]
    est_steps, est_yaws = np.r_[np.ones(10), np.full(10, 0.3)], np.r_[np.zeros(10), np.full(10, 0.03)]
    gt_e, gt_t = frame_motions(drive(steps, yaws))
    pr_e, pr_t = frame_motions(drive(est_steps, est_yaws))
    turning = np.abs(gt_e[:, 1]) > 0.01
    assert turning.sum() == 10
    out = masked_errors(pr_e, pr_t, gt_e, gt_t, turning)
    assert out["frames"] == 10
    assert out["yaw_gain"] == pytest.approx(0.6)
    assert out["yaw_rmse_deg"] == pytest.approx(np.degrees(0.02))
    assert out["yaw_bias_deg"] == pytest.approx(-np.degrees(0.02))
    assert out["forward_pred_m"] == pytest.approx(0.3) and out["forward_gt_m"] == pytest.approx(0.5)
    assert out["forward_rmse_m"] == pytest.approx(0.2)
    straight = masked_errors(pr_e, pr_t, gt_e, gt_t, ~turning)
    assert straight["yaw_rmse_deg"] == pytest.approx(0.0, abs=1e-9) and np.isnan(straight["yaw_gain"])  # no true yaw
    none = masked_errors(pr_e, pr_t, gt_e, gt_t, np.zeros(20, bool))
    assert none["frames"] == 0 and np.isnan(none["forward_rmse_m"])
    with pytest.raises(ValueError, match="bool mask"):
        masked_errors(pr_e, pr_t, gt_e, gt_t, turning.astype(int))
