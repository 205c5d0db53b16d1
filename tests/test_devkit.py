"""The vectorised devkit against the paper's table, hand-worked poses and a loop port of the C++ code."""
import math

import numpy as np
import pytest

from advo.depth.errors import InputError
from advo.vo import devkit
from advo.vo.pose_io import read_kitti_poses

from _paths import SHARED  # noqa: E402
POSES = SHARED / "kitti" / "poses"
F32 = np.float32


# ---------------------------------------------------------------- reference: evaluate_odometry.cpp, line by line
def ref_calc_sequence_errors(poses_gt, poses_result):
    """Straight port of calcSequenceErrors (float = np.float32, double = Python float)."""
    lengths = [100, 200, 300, 400, 500, 600, 700, 800]
    step_size = 10
    # trajectoryDistances
    dist = [F32(0)]
    for i in range(1, len(poses_gt)):
        P1, P2 = poses_gt[i - 1], poses_gt[i]
        dx = F32(P1[0, 3] - P2[0, 3])
        dy = F32(P1[1, 3] - P2[1, 3])
        dz = F32(P1[2, 3] - P2[2, 3])
        dist.append(F32(dist[i - 1] + np.sqrt(dx * dx + dy * dy + dz * dz)))
    dist_d = [float(d) for d in dist]  # exact copies, for fast Python comparisons
    out = []
    for first_frame in range(0, len(poses_gt), step_size):
        for length in lengths:
            threshold = float(F32(dist[first_frame] + F32(length)))
            last_frame = -1  # lastFrameFromSegmentLength
            for i in range(first_frame, len(dist_d)):
                if dist_d[i] > threshold:
                    last_frame = i
                    break
            if last_frame == -1:
                continue
            pose_delta_gt = np.linalg.inv(poses_gt[first_frame]) @ poses_gt[last_frame]
            pose_delta_result = np.linalg.inv(poses_result[first_frame]) @ poses_result[last_frame]
            pose_error = np.linalg.inv(pose_delta_result) @ pose_delta_gt
            a, b, c = F32(pose_error[0, 0]), F32(pose_error[1, 1]), F32(pose_error[2, 2])
            d = F32(0.5 * (float(a + b + c) - 1.0))
            r_err = F32(math.acos(float(max(min(d, F32(1.0)), F32(-1.0)))))
            ex, ey, ez = F32(pose_error[0, 3]), F32(pose_error[1, 3]), F32(pose_error[2, 3])
            t_err = F32(np.sqrt(ex * ex + ey * ey + ez * ez))
            num_frames = F32(last_frame - first_frame + 1)
            speed = F32(length / (0.1 * float(num_frames)))
            out.append((first_frame, last_frame, r_err / F32(length), t_err / F32(length), F32(length), speed))
    return out


def ref_save_stats(errs):
    t_err, r_err = F32(0), F32(0)
    for e in errs:
        t_err = F32(t_err + e[3])
        r_err = F32(r_err + e[2])
    num = F32(len(errs))
    return float(t_err / num), float(r_err / num)


# --------------------------------------------------------------------------------------- helpers
def _rodrigues(w):
    th = np.linalg.norm(w)
    if th < 1e-15:
        return np.eye(3)
    k = w / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(th) * K + (1 - math.cos(th)) * K @ K


def perturb(gt, seed, rot_sigma=2e-4, scale_sigma=0.02, bias=0.01):
    """Re-integrate the ground truth's frame-to-frame motions with rotation noise and a scale drift."""
    rng = np.random.default_rng(seed)
    out = np.empty_like(gt)
    out[0] = gt[0]
    for i in range(1, len(gt)):
        rel = np.linalg.inv(gt[i - 1]) @ gt[i]
        noisy = np.eye(4)
        noisy[:3, :3] = _rodrigues(rng.normal(0, rot_sigma, 3)) @ rel[:3, :3]
        noisy[:3, 3] = rel[:3, 3] * (1 + bias + rng.normal(0, scale_sigma))
        out[i] = out[i - 1] @ noisy
    return out


def straight_line(n, step=1.0):
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, 2, 3] = step * np.arange(n)
    return T


# ----------------------------------------------------------------------------------------- tests
def test_paper_avg_and_std():
    counts = [2813, 958, 464]
    t_avg, t_std = devkit.pooled_mean_std([9.21, 7.43, 7.26], counts)
    r_avg, r_std = devkit.pooled_mean_std([0.0341, 0.0320, 0.0317], counts)
    assert round(t_avg, 2) == 8.59 and round(t_std, 3) == 0.868
    assert round(r_avg, 4) == 0.0334 and round(r_std, 3) == 0.001
    # an unweighted mean/std would not reproduce the table
    assert round(float(np.mean([9.21, 7.43, 7.26])), 2) != 8.59
    assert round(float(np.std([9.21, 7.43, 7.26])), 3) != 0.868


def test_segment_counts_of_the_test_sequences():
    # the paper's std weights (2813, 958, 464) are exactly the devkit's sub-sequence counts of 08/09/10
    for seq, n in [("08", 2813), ("09", 958), ("10", 464)]:
        gt = read_kitti_poses(POSES / f"{seq}.txt")
        assert len(devkit.sequence_errors(gt, gt)) == n


@pytest.mark.parametrize("seq, seed", [("09", 1), ("04", 2)])
def test_matches_loop_port_of_cpp(seq, seed):
    gt = read_kitti_poses(POSES / f"{seq}.txt")
    res = perturb(gt, seed)
    ref = ref_calc_sequence_errors(gt, res)
    got = devkit.sequence_errors(gt, res)
    assert len(got) == len(ref) > 0
    ff, lf, r, t, ln, sp = (np.array(col) for col in zip(*ref))
    np.testing.assert_array_equal(got.first_frame, ff)
    np.testing.assert_array_equal(got.last_frame, lf)
    np.testing.assert_array_equal(got.length, ln)
    np.testing.assert_array_equal(got.speed, sp)
    assert got.t_err.dtype == np.float32 and got.r_err.dtype == np.float32
    np.testing.assert_allclose(got.t_err, t, rtol=1e-6, atol=0)
    # near 0 float32 acos is coarse; compare in cosine space to two float32 steps
    np.testing.assert_allclose(np.cos(got.r_err * ln), np.cos(r * ln), rtol=0, atol=2.5e-7)
    assert np.mean(got.r_err == r) > 0.99 and np.mean(got.t_err == t) > 0.99  # bit-exact here
    t_mean, r_mean = devkit.mean_errors(got)
    t_ref, r_ref = ref_save_stats(ref)
    assert t_mean == pytest.approx(t_ref, rel=1e-6) and r_mean == pytest.approx(r_ref, rel=1e-5)
    assert 0.005 < t_mean < 0.2  # the perturbation is a realistic few-percent drift


def test_distances_are_sequential_float32():
    gt = read_kitti_poses(POSES / "09.txt")
    dist = devkit.trajectory_distances(gt)
    assert dist.dtype == np.float32 and dist[0] == 0
    steps = np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1)
    assert float(dist[-1]) == pytest.approx(steps.sum(), rel=1e-4)  # ~1.7 km of sequence 09
    acc = F32(0)
    for k in range(1, 200):
        d = (gt[k - 1, :3, 3] - gt[k, :3, 3]).astype(np.float32)
        acc = F32(acc + np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]))
        assert dist[k] == acc


def test_straight_line_scale_error_hand_worked():
    # 1 m per frame along z, result 10 % too long. The devkit's last frame is the first one *beyond*
    # first + len, i.e. first + len + 1, so a sub-sequence covers len + 1 m and its error is 0.1 (len+1).
    n = 1001
    gt, res = straight_line(n), straight_line(n, 1.1)
    seg = devkit.sequence_errors(gt, res)
    expected, count = [], 0
    for L in devkit.LENGTHS:
        m = (n - 1 - int(L) - 1) // 10 + 1  # starts f = 0, 10, ... with f + L + 1 <= 1000
        sel = seg.length == L
        assert sel.sum() == m
        np.testing.assert_array_equal(seg.last_frame[sel] - seg.first_frame[sel], L + 1)
        np.testing.assert_allclose(seg.t_err[sel], 0.1 * (L + 1) / L, rtol=1e-6)
        np.testing.assert_allclose(seg.speed[sel], L / (0.1 * (L + 2)), rtol=1e-6)
        expected += [0.1 * (L + 1) / L] * m
        count += m
    assert (seg.r_err == 0).all() and len(seg) == count
    r = devkit.evaluate_sequence(gt, res)
    assert r.segments == count and r.r_err_deg_per_m == 0.0
    # the devkit sums the float errors in float: a few 1e-6 of relative rounding
    assert r.t_err_pct == pytest.approx(100 * np.mean(expected), rel=1e-5)
    # positions are exactly a scaled copy: sim3 aligns them perfectly, se3 cannot
    assert devkit.ate(gt, res, align="sim3") < 1e-9
    assert devkit.ate(gt, res, align="se3") > 10
    # RPE: every step is 0.1 m too long, no rotation error
    rpe_t, rpe_r = devkit.rpe(gt, res)
    assert rpe_t == pytest.approx(0.1, rel=1e-9) and rpe_r == 0.0


def test_exact_result_and_constant_offset_have_zero_error():
    gt = read_kitti_poses(POSES / "04.txt")
    G = np.eye(4)
    G[:3, :3] = _rodrigues(np.array([0.1, -0.7, 0.3]))
    G[:3, 3] = [5, -2, 100]
    moved = G @ gt  # the same trajectory in another world frame: devkit and ATE do not see it
    r = devkit.evaluate_sequence(gt, moved)
    assert r.segments > 0 and r.t_err_pct < 1e-4 and r.r_err_deg_per_m < 0.05 / 100
    assert r.ate_m < 1e-9 and r.rpe_t_m < 1e-9


def test_constant_yaw_drift_hand_worked():
    # result turns 1e-4 rad about y per frame on the straight line: rotation error = 1e-4 (len + 1) / len
    n, w = 1001, 1e-4
    gt = straight_line(n)
    res = gt.copy()
    for i in range(n):
        res[i, :3, :3] = _rodrigues(np.array([0.0, w * i, 0.0]))
    seg = devkit.sequence_errors(gt, res)
    np.testing.assert_allclose(seg.r_err, w * (seg.length + 1) / seg.length, rtol=2e-3)
    _, rpe_r = devkit.rpe(gt, res)
    assert rpe_r == pytest.approx(np.degrees(w), rel=1e-6)


def test_length_mismatch_is_refused():
    gt = straight_line(300)
    with pytest.raises(InputError, match="result has 299 poses, ground truth 300"):
        devkit.sequence_errors(gt, gt[:-1])


def test_short_sequence_has_no_segments():
    gt = straight_line(50)  # 49 m < 100 m
    r = devkit.evaluate_sequence(gt, gt)
    assert r.segments == 0 and math.isnan(r.t_err_pct)
    s = devkit.summarize([r, devkit.evaluate_sequence(straight_line(200), straight_line(200, 1.05))])
    assert s["avg"]["t_err_pct"] == pytest.approx(5 * 101 / 100, rel=1e-5) and s["std"]["t_err_pct"] == 0.0


def test_summary_is_pooled_over_sub_sequences():
    a = devkit.evaluate_sequence(straight_line(401), straight_line(401, 1.02))
    b = devkit.evaluate_sequence(straight_line(1001), straight_line(1001, 1.10))
    s = devkit.summarize([a, b])
    pooled = np.concatenate([a.errors.t_err, b.errors.t_err]).astype(np.float64).mean() * 100
    assert s["avg"]["t_err_pct"] == pytest.approx(pooled, rel=1e-5)  # float32 running sum
    w_avg, w_std = devkit.pooled_mean_std([a.t_err_pct, b.t_err_pct], [a.segments, b.segments])
    assert s["avg"]["t_err_pct"] == pytest.approx(w_avg, rel=1e-5)
    assert s["std"]["t_err_pct"] == pytest.approx(w_std, rel=1e-5)


def test_error_plots_follow_devkit_bins():
    gt = read_kitti_poses(POSES / "09.txt")
    seg = devkit.sequence_errors(gt, perturb(gt, 5))
    L, t, r = devkit.errors_by_length(seg)
    assert list(L) == list(devkit.LENGTHS)
    for k, length in enumerate(L):
        np.testing.assert_allclose(t[k], seg.t_err[seg.length == length].mean(), rtol=1e-6)
    S, ts, rs = devkit.errors_by_speed(seg)
    for k, s in enumerate(S):
        sel = np.abs(seg.speed - s) < 2.0
        assert sel.sum() >= 3
        np.testing.assert_allclose(ts[k], seg.t_err[sel].mean(), rtol=1e-6)


def test_umeyama_recovers_similarity():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(100, 3))
    R0 = _rodrigues(np.array([0.3, 0.2, -1.0]))
    Y = 2.5 * X @ R0.T + [1, 2, 3]
    R, t, s = devkit.umeyama(X, Y, with_scale=True)
    np.testing.assert_allclose(R, R0, atol=1e-12)
    np.testing.assert_allclose(t, [1, 2, 3], atol=1e-12)
    assert s == pytest.approx(2.5)
