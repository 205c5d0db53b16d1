"""The classical rotation fallback (`advo.pipeline.classical.fallback`, `advo run --rotation-fallback classical`):
the gate on hand-worked frames, the re-chaining against analytic trajectories, and the run's plumbing
against `advo baseline`'s own rotations."""
from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from advo.depth.errors import InputError
from advo.pipeline.classical.fallback import (RotationFallbackConfig, blend_lengths, blend_rotations, facing_depth, fallback_mask,
                                        opposed_steps,
                                        rotation_gap_deg, tracked_spans, with_classical_motions)
from advo.vo.geometry import euler_to_matrix, integrate, relative_poses, to_homogeneous


def _turning(yaw_deg, step=(0.0, 0.0, 1.0)):
    """Poses (N+1, 4, 4) of a drive that turns yaw_deg[k] and moves ``step`` (in its own frame) at pair k."""
    euler = np.zeros((len(yaw_deg), 3))
    euler[:, 1] = np.radians(yaw_deg)
    m = to_homogeneous(euler_to_matrix(euler), np.tile(step, (len(yaw_deg), 1)))
    return integrate(m[:, :3, :3], m[:, :3, 3])


def test_facing_depth_reads_the_central_half_in_metres():
    d = np.full((8, 16), 0.001, dtype=np.float32)  # a far border ...
    d[2:6, 4:12] = 0.0311  # ... around a central half at 0.311 / 0.0311 = 10 m
    assert facing_depth(d, 0.311, 1.0) == pytest.approx(10.0, rel=1e-5)
    assert facing_depth(d, 0.311, 0.5) == pytest.approx(5.0, rel=1e-5)  # metric depth scales with the baseline
    assert facing_depth(d[None], 0.311, 1.0) == pytest.approx(10.0, rel=1e-5)  # a (C, H, W) map: its first channel
    assert facing_depth(np.zeros((8, 16)), 0.311, 1.0) == float("inf")  # sky: nothing faced


def test_the_gate_needs_a_near_surface_and_a_classical_turn():
    classical = relative_poses(_turning([1.0, 1.0, 0.1, -2.0]))
    facing = np.array([5.0, 20.0, 5.0, 8.0, 3.0])  # frame t-1 of pair t-1 -> t decides
    mask = fallback_mask(facing, classical, RotationFallbackConfig(near_m=11.0, min_yaw_deg=0.42))
    np.testing.assert_array_equal(mask, [True, False, False, True])  # far / too little turn / a right turn counts
    assert not fallback_mask(facing, classical, RotationFallbackConfig(near_m=1.0)).any()
    with pytest.raises(ValueError):
        fallback_mask(facing[:-1], classical, RotationFallbackConfig())


def test_with_rotations_swaps_only_the_masked_rotations():
    truth = _turning([0.0, 3.0, 3.0, 0.0], step=(0.1, 0.0, 1.0))
    under_read = _turning([0.0, 1.0, 1.0, 0.0], step=(0.1, 0.0, 1.0))  # the turn read at a third, steps right
    true_motions = relative_poses(truth)
    np.testing.assert_array_equal(with_classical_motions(under_read, true_motions, np.zeros(4, bool)), under_read)
    np.testing.assert_allclose(with_classical_motions(under_read, true_motions, np.array([False, True, True, False])), truth, atol=1e-9)
    half = with_classical_motions(under_read, true_motions, np.array([False, True, False, False]))
    heading = np.degrees(np.arctan2(half[-1, 0, 2], half[-1, 2, 2]))
    assert heading == pytest.approx(3.0 + 1.0, abs=1e-9)  # the first turn read right, the second as before
    start = to_homogeneous(euler_to_matrix(np.array([[0.0, 0.5, 0.0]])), np.array([[1.0, 2.0, 3.0]]))[0]
    moved = start @ under_read  # the first pose is kept, whatever it is
    np.testing.assert_allclose(with_classical_motions(moved, true_motions, np.ones(4, bool)), start @ truth, atol=1e-9)
    with pytest.raises(ValueError):
        with_classical_motions(under_read, true_motions, np.zeros(3, bool))
    with pytest.raises(ValueError):
        with_classical_motions(under_read, truth, np.zeros(4, bool))  # poses where motions belong


def test_a_blend_moves_along_the_geodesic():
    yaw = lambda deg: euler_to_matrix(np.array([[0.0, np.radians(deg), 0.0]]))  # (1, 3, 3)
    np.testing.assert_allclose(blend_rotations(yaw(0.0), yaw(4.0), 0.5), yaw(2.0), atol=1e-12)  # hand-worked: half the turn
    np.testing.assert_allclose(blend_rotations(yaw(1.0), yaw(-3.0), 0.25), yaw(0.0), atol=1e-12)
    rng = np.random.default_rng(0)
    A = euler_to_matrix(rng.normal(0.0, 0.05, (6, 3)))
    B = euler_to_matrix(rng.normal(0.0, 0.05, (6, 3)))
    np.testing.assert_allclose(blend_rotations(A, B, 0.0), A, atol=1e-12)
    np.testing.assert_allclose(blend_rotations(A, B, 1.0), B, atol=1e-12)
    mid = blend_rotations(A, B, 0.5)
    half = np.transpose(A, (0, 2, 1)) @ mid  # the same relative rotation twice is A's way to B
    np.testing.assert_allclose(half @ half, np.transpose(A, (0, 2, 1)) @ B, atol=1e-12)
    np.testing.assert_allclose(np.transpose(mid, (0, 2, 1)) @ mid, np.tile(np.eye(3), (6, 1, 1)), atol=1e-12)
    with pytest.raises(ValueError):
        blend_rotations(A, B[:3], 0.5)


def test_blended_pairs_turn_part_of_the_way_and_gated_ones_the_whole_way():
    truth = _turning([0.0, 4.0, 4.0, 2.0], step=(0.1, 0.0, 1.0))
    net = _turning([0.0, 2.0, 0.0, 0.0], step=(0.1, 0.0, 1.0))
    classical = relative_poses(truth)
    gate = np.array([False, False, True, False])
    read = np.array([True, True, True, False])  # the last pair: the tracker failed
    out = relative_poses(with_classical_motions(net, classical, gate, "advo", read, 0.5))
    yaw = np.degrees(np.arctan2(out[:, 0, 2], out[:, 2, 2]))
    np.testing.assert_allclose(yaw, [0.0, 3.0, 4.0, 0.0], atol=1e-9)  # halfway / whole (gated) / kept (not read)
    np.testing.assert_allclose(out[:, :3, 3], relative_poses(net)[:, :3, 3], atol=1e-12)  # the net's steps
    np.testing.assert_array_equal(with_classical_motions(net, classical, np.zeros(4, bool), "advo", read, 0.0), net)
    with pytest.raises(InputError, match="fallback.blend"):
        RotationFallbackConfig(blend=1.5)


def test_a_length_blend_moves_the_step_lengths_and_keeps_their_directions():
    steps = np.array([[0.0, 0.0, 1.0], [0.6, 0.0, 0.8], [0.0, 0.0, 2.0], [0.0, 0.0, 0.0]])
    lengths = np.array([3.0, 2.0, np.nan, 1.0])
    out = blend_lengths(steps, lengths, 0.5)  # hand-worked: lengths 2 and 1.5, the unknown and the standing step kept
    np.testing.assert_allclose(out, [[0.0, 0.0, 2.0], [0.9, 0.0, 1.2], [0.0, 0.0, 2.0], [0.0, 0.0, 0.0]], atol=1e-12)
    np.testing.assert_allclose(blend_lengths(steps, lengths, 0.0), steps, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(blend_lengths(steps, lengths, 1.0)[:2], axis=1), [3.0, 2.0], atol=1e-12)
    with pytest.raises(ValueError):
        blend_lengths(steps, lengths[:3], 0.5)
    with pytest.raises(InputError, match="fallback.length_blend"):
        RotationFallbackConfig(length_blend=float("nan"))


def test_a_length_far_from_the_metric_one_takes_it_whole():
    steps = np.array([[0.0, 0.0, 1.2], [0.0, 0.0, 0.5], [0.0, 0.0, 0.2], [0.0, 0.0, 0.9]])
    lengths = np.array([0.5, 0.6, 0.5, np.nan])
    # hand-worked at factor 2: 1.2 is 2.4x 0.5 (whole: 0.5), 0.5 against 0.6 blended (0.55), 0.2 is 0.4x (whole), no length
    np.testing.assert_allclose(blend_lengths(steps, lengths, 0.5, outlier_ratio=2.0)[:, 2], [0.5, 0.55, 0.5, 0.9], atol=1e-12)
    np.testing.assert_allclose(blend_lengths(steps, lengths, 0.5)[:, 2], [0.85, 0.55, 0.35, 0.9], atol=1e-12)
    for bad in (1.0, 0.5, float("nan")):
        with pytest.raises(InputError, match="length_outlier_ratio"):
            RotationFallbackConfig(length_outlier_ratio=bad)
    with pytest.raises(InputError, match="needs fallback.length_blend"):
        RotationFallbackConfig(length_outlier_ratio=2.0, length_blend=0.0)  # it would do nothing


def test_with_classical_motions_blends_the_lengths_of_every_own_step():
    truth = _turning([0.0, 2.0, 0.0], step=(0.0, 0.0, 1.0))
    classical = relative_poses(_turning([0.0, 2.0, 0.0], step=(0.0, 0.0, 3.0)))  # metric steps of length 3
    lengths = np.array([3.0, 3.0, np.nan])  # the last pair: too few points with depth
    gate = np.array([False, True, False])
    out = relative_poses(with_classical_motions(truth, classical, gate, "advo", None, 0.0, lengths, 0.5))
    np.testing.assert_allclose(np.linalg.norm(out[:, :3, 3], axis=1), [2.0, 2.0, 1.0], atol=1e-12)  # a gated pair too
    whole = relative_poses(with_classical_motions(truth, classical, gate, "classical", None, 0.0, lengths, 0.5))
    np.testing.assert_allclose(np.linalg.norm(whole[:, :3, 3], axis=1), [2.0, 3.0, 1.0], atol=1e-12)  # its step comes whole
    np.testing.assert_array_equal(with_classical_motions(truth, classical, np.zeros(3, bool), "advo", None, 0.0,
                                                         np.full(3, np.nan), 0.5), truth)  # nothing to blend: unchanged
    far = relative_poses(with_classical_motions(truth, classical, gate, "advo", None, 0.0, np.array([3.0, 1.5, np.nan]),
                                                0.5, length_outlier_ratio=2.0))
    np.testing.assert_allclose(np.linalg.norm(far[:, :3, 3], axis=1), [3.0, 1.25, 1.0], atol=1e-12)  # 3x: whole; 1.5x: blended
    with pytest.raises(ValueError):
        with_classical_motions(truth, classical, gate, "advo", None, 0.0, lengths[:2], 0.5)


def test_rotation_gap_is_the_angle_between_two_readings():
    yaw = lambda deg: euler_to_matrix(np.array([[0.0, np.radians(deg), 0.0]]))
    np.testing.assert_allclose(rotation_gap_deg(yaw(1.0), yaw(-2.5)), [3.5], atol=1e-9)
    rng = np.random.default_rng(1)
    A = euler_to_matrix(rng.normal(0.0, 0.1, (5, 3)))
    np.testing.assert_allclose(rotation_gap_deg(A, A), np.zeros(5), atol=1e-5)
    axis_angle = np.array([[0.0, 0.0, np.radians(7.0)]])  # a roll of 7 degrees on top of A[0]
    B = A[:1] @ euler_to_matrix(axis_angle)
    np.testing.assert_allclose(rotation_gap_deg(A[:1], B), [7.0], atol=1e-9)
    with pytest.raises(ValueError):
        rotation_gap_deg(A, A[:2])


def test_the_tracker_runs_only_around_the_pairs_that_face_a_near_surface():
    far, near = 50.0, 5.0
    facing = np.array([far] * 10 + [near] * 2 + [far] * 3 + [near] + [far] * 8)  # 24 frames, 23 pairs
    # pairs (10, 11), (11, 12) and (15, 16) need a classical motion; 3 frames of warm-up before each
    assert tracked_spans(facing, 11.0, warmup=3) == [(7, 17)]  # 12 + 3 warm-up reaches back into the first span
    assert tracked_spans(facing, 11.0, warmup=1) == [(9, 13), (14, 17)]
    assert tracked_spans(facing, 1.0) == []  # nothing near: no tracking at all
    assert tracked_spans(np.full(5, near), 11.0) == [(0, 5)]  # near everywhere: every frame, clipped at 0
    last = np.array([far] * 5 + [near, far])  # the last pair's first frame is near
    assert tracked_spans(last, 11.0, warmup=0) == [(5, 7)]
    for a, b in tracked_spans(facing, 11.0, warmup=2):  # every needed pair lies inside a span
        assert 0 <= a < b <= len(facing)
    needed = np.flatnonzero(facing[:-1] < 11.0)
    spans = tracked_spans(facing, 11.0, warmup=2)
    assert all(any(a <= k and k + 1 < b for a, b in spans) for k in needed)


def test_a_bad_fallback_setting_fails_where_the_config_is_built():
    from advo.pipeline.stages.run import RunConfig

    with pytest.raises(InputError, match="rotation_fallback"):
        RunConfig(input="x", rotation_fallback="orb")
    with pytest.raises(InputError, match="near_m"):
        RotationFallbackConfig(near_m=0.0)


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    from _ckpts import depth_checkpoint, vo_checkpoint
    from advo.pipeline.cli import main as cli
    from advo.vo.network import VONetConfig

    d = tmp_path_factory.mktemp("fallback")
    size = (96, 32)
    depth = depth_checkpoint(d / "depth.pt", size)
    vo = vo_checkpoint(d / "vo.pt", VONetConfig(input="disparity", attention=True, input_size=size))
    assert cli(["synth", "--out", str(d / "world"), "--seq", "00", "--procedural", "--frames", "10", "--size", "192x64",
                "--seed", "3"]) == 0
    return d, depth, vo


def _run(drive, out, *extra):
    from advo.pipeline.cli import main as cli

    d, depth, vo = drive
    assert cli(["run", "--input", str(d / "world"), "--seq", "00", "--out", str(out), "--depth-ckpt", str(depth),
                "--vo-ckpt", str(vo), "--no-cloud", "--no-plot", *extra]) == 0
    from advo.vo.pose_io import read_kitti_poses

    return read_kitti_poses(out / "trajectory.txt"), json.loads((out / "summary.json").read_text())


def _as_the_runs_tracker(folder):
    """An `advo baseline --config` file with the tracker settings `advo run`'s fallback uses (its heading coupling)."""
    from advo.pipeline.stages.run import RunConfig

    path = folder / "tracker.yaml"
    path.write_text(yaml.safe_dump({"heading_coupling": RunConfig().fallback.heading_coupling}))
    return path


def test_run_takes_the_baselines_rotations_where_the_gate_opens(drive, tmp_path):
    from advo.pipeline.cli import main as cli
    from advo.vo.pose_io import read_kitti_poses

    d, _, _ = drive
    plain, summary = _run(drive, tmp_path / "plain", "--rotation-fallback", "none")
    assert "rotation_fallback_pairs" not in summary
    closed = tmp_path / "closed.yaml"
    closed.write_text(yaml.safe_dump({"rotation_fallback": "classical", "fallback": {"near_m": 1e-6, "blend": 0.0, "length_blend": 0.0}}))
    shut, summary = _run(drive, tmp_path / "shut", "--config", str(closed))
    assert summary["rotation_fallback_pairs"] == 0 and summary["rotation_blended_pairs"] == 0
    assert summary["length_blended_pairs"] == 0
    np.testing.assert_array_equal(shut, plain)  # a gate that never opens changes nothing without a blend
    wide = tmp_path / "wide.yaml"
    wide.write_text(yaml.safe_dump({"rotation_fallback": "classical", "fallback": {"near_m": 1e9, "min_yaw_deg": 0.0, "length_blend": 0.0}}))
    every, summary = _run(drive, tmp_path / "every", "--config", str(wide))
    assert summary["rotation_fallback_pairs"] == len(plain) - 1
    assert cli(["baseline", "--data", str(d / "world"), "--seq", "00", "--out", str(tmp_path / "bl"), "--scale", "gt",
                "--config", str(_as_the_runs_tracker(tmp_path))]) == 0
    classical = read_kitti_poses(tmp_path / "bl" / "00.txt")
    np.testing.assert_allclose(relative_poses(every)[:, :3, :3], relative_poses(classical)[:, :3, :3], atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(relative_poses(every)[:, :3, 3], axis=1),
                               np.linalg.norm(relative_poses(plain)[:, :3, 3], axis=1), atol=1e-6)  # AD-VO's steps kept
    # the gate shut, the default blend: each rotation halfway between the net's and the baseline's (flag beats file)
    halfway, summary = _run(drive, tmp_path / "half", "--config", str(closed), "--rotation-blend", "0.5")
    assert summary["rotation_fallback_pairs"] == 0 and summary["rotation_blended_pairs"] == len(plain) - 1
    R_net, R_half = relative_poses(plain)[:, :3, :3], relative_poses(halfway)[:, :3, :3]
    step = np.transpose(R_net, (0, 2, 1)) @ R_half
    np.testing.assert_allclose(step @ step, np.transpose(R_net, (0, 2, 1)) @ relative_poses(classical)[:, :3, :3], atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(relative_poses(halfway)[:, :3, 3], axis=1),
                               np.linalg.norm(relative_poses(plain)[:, :3, 3], axis=1), atol=1e-6)
    from advo.pipeline.stages.run import RunConfig  # the resolved setting is saved next to the output
    saved = yaml.safe_load((tmp_path / "every" / "run_config.yaml").read_text())
    assert saved["rotation_fallback"] == "classical" and saved["fallback"]["near_m"] == 1e9
    assert RunConfig().rotation_fallback == "classical"  # the default, measured on the validation windows
    assert RunConfig().fallback.blend == 0.5 and RunConfig().fallback.length_blend == 0.5


def test_run_blends_step_lengths_toward_the_baselines_metric_ones(drive, tmp_path):
    """The gate shut and no rotation blend: ``--length-blend 1`` gives AD-VO's rotations and directions of travel at
    the step lengths of `advo baseline --scale disparity` on the run's own cache (the same tracker and the same
    points against the same depth), and the default 0.5 their mean with AD-VO's lengths."""
    from advo.pipeline.cli import main as cli
    from advo.vo.pose_io import read_kitti_poses

    d, _, _ = drive
    plain, _ = _run(drive, tmp_path / "plain", "--rotation-fallback", "none")
    closed = tmp_path / "closed.yaml"
    closed.write_text(yaml.safe_dump({"fallback": {"near_m": 1e-6, "blend": 0.0}}))
    whole, summary = _run(drive, tmp_path / "whole", "--config", str(closed), "--length-blend", "1")
    assert summary["rotation_blended_pairs"] == 0 and summary["length_blended_pairs"] == len(plain) - 1
    cache = json.loads((tmp_path / "whole" / "summary.json").read_text())["cache"]
    assert cli(["baseline", "--data", str(d / "world"), "--seq", "00", "--out", str(tmp_path / "bl"), "--config",
                str(_as_the_runs_tracker(tmp_path)), "--scale", "disparity",
                "--cache", cache]) == 0
    baseline = json.loads((tmp_path / "bl" / "00_baseline.json").read_text())
    assert baseline["scale_held"] == 0  # every step has its own metric length to compare with
    metric = np.linalg.norm(relative_poses(read_kitti_poses(tmp_path / "bl" / "00.txt"))[:, :3, 3], axis=1)
    own = np.linalg.norm(relative_poses(plain)[:, :3, 3], axis=1)
    assert np.abs(metric - own).max() > 1e-3  # the two readings differ, so the blend can be seen
    m_plain, m_whole = relative_poses(plain), relative_poses(whole)
    np.testing.assert_allclose(np.linalg.norm(m_whole[:, :3, 3], axis=1), metric, rtol=1e-6)
    np.testing.assert_allclose(m_whole[:, :3, :3], m_plain[:, :3, :3], atol=1e-9)  # AD-VO's rotations ...
    unit = lambda m: m[:, :3, 3] / np.linalg.norm(m[:, :3, 3], axis=1, keepdims=True)
    np.testing.assert_allclose(unit(m_whole), unit(m_plain), atol=1e-6)  # ... and directions of travel
    half, summary = _run(drive, tmp_path / "half", "--config", str(closed))
    np.testing.assert_allclose(np.linalg.norm(relative_poses(half)[:, :3, 3], axis=1), (own + metric) / 2, rtol=1e-6)


def test_a_pair_the_tracker_failed_on_keeps_the_nets_rotation(monkeypatch):
    """The run's fallback over a fake drive that faces a wall 5 m away throughout: the classical tracker
    (stubbed) turns 2 degrees per pair but fails on pair 1, whose held motion must not be used."""
    from types import SimpleNamespace

    import advo.pipeline.classical.odometry as odometry
    from advo.pipeline.classical.two_view import Step
    from advo.pipeline.stages import run

    turn = euler_to_matrix(np.array([0.0, np.radians(2.0), 0.0]))
    statuses = ["ok", "failed", "ok", "ok"]

    def fake_steps(images, K, conf, progress=True):
        assert len(images) == 5  # one span: every frame faces the wall
        return [Step(turn, np.array([0.0, 0.0, 1.0]), status) for status in statuses]

    monkeypatch.setattr(odometry, "estimate_steps", fake_steps)
    calib = SimpleNamespace(fx_over_width=lambda cam: 0.311, K=lambda cam: np.eye(3), T_cam_cam0=lambda cam: np.eye(4),
                            image_size=lambda cam: (16, 8))
    seq = SimpleNamespace(calib=calib, __len__=lambda: 5)
    straight = _turning([0.0] * 4)
    walls = [np.full((8, 16), 0.311 / 5.0, dtype=np.float32)] * 5
    poses, swapped, blended, relengthed = run.apply_classical_fallback(seq, 2, straight, walls, 1.0, RotationFallbackConfig())
    assert swapped == 3 and blended == 0  # every read pair is gated; the failed one is neither
    assert relengthed == 0  # the stub's steps have no triangulated points: no metric length, AD-VO's kept
    yaw = np.degrees(np.arctan2(relative_poses(poses)[:, 0, 2], relative_poses(poses)[:, 2, 2]))
    np.testing.assert_allclose(yaw, [2.0, 0.0, 2.0, 2.0], atol=1e-9)
    np.testing.assert_allclose(relative_poses(poses)[:, :3, 3], relative_poses(straight)[:, :3, 3], atol=1e-9)  # AD-VO's steps


def test_one_drive_mixes_gated_blended_and_failed_pairs(monkeypatch):
    """A fake drive that faces a wall 5 m away in frames 0-1 and open road 50 m away after: the tracker (stubbed)
    turns 2 degrees per pair and fails on pair 3, the net reads straight. Pairs 0-1 take the classical 2 degrees
    whole, pair 2 is blended halfway (1 degree), pair 3 keeps the net's 0. With no yaw threshold a failed pair in
    front of the wall is still not gated (its held motion is never used)."""
    from types import SimpleNamespace

    import advo.pipeline.classical.odometry as odometry
    from advo.pipeline.classical.two_view import Step
    from advo.pipeline.stages import run

    turn = euler_to_matrix(np.array([0.0, np.radians(2.0), 0.0]))
    statuses = ["ok", "ok", "ok", "failed"]
    monkeypatch.setattr(odometry, "estimate_steps", lambda images, K, conf, progress=True:  # spans start at frame 0
                        [Step(turn, np.array([0.0, 0.0, 1.0]), statuses[j]) for j in range(len(images) - 1)])
    calib = SimpleNamespace(fx_over_width=lambda cam: 0.311, K=lambda cam: np.eye(3), T_cam_cam0=lambda cam: np.eye(4),
                            image_size=lambda cam: (16, 8))
    seq = SimpleNamespace(calib=calib, __len__=lambda: 5)
    straight = _turning([0.0] * 4)
    disparity = [np.full((8, 16), 0.311 / (5.0 if t < 2 else 50.0), dtype=np.float32) for t in range(5)]

    def yaws(poses):
        m = relative_poses(poses)
        return np.degrees(np.arctan2(m[:, 0, 2], m[:, 2, 2]))

    poses, swapped, blended, _ = run.apply_classical_fallback(seq, 2, straight, disparity, 1.0, RotationFallbackConfig())
    assert (swapped, blended) == (2, 1)
    np.testing.assert_allclose(yaws(poses), [2.0, 2.0, 1.0, 0.0], atol=1e-9)
    statuses[:] = ["ok", "failed", "ok", "ok"]
    poses, swapped, blended, _ = run.apply_classical_fallback(seq, 2, straight, disparity, 1.0,
                                                               RotationFallbackConfig(min_yaw_deg=0.0, blend=0.0))
    assert (swapped, blended) == (1, 0)  # pair 1 faces the wall but failed: neither gated nor blended
    np.testing.assert_allclose(yaws(poses), [2.0, 0.0, 0.0, 0.0], atol=1e-9)
    statuses[:] = ["ok", "ok", "ok", "ok"]
    for cap, expected in ((1.9, [2.0, 2.0, 0.0, 0.0]), (2.1, [2.0, 2.0, 1.0, 1.0])):  # the readings differ by 2 degrees
        poses, swapped, blended, _ = run.apply_classical_fallback(seq, 2, straight, disparity, 1.0,
                                                                      RotationFallbackConfig(blend_cap_deg=cap))
        assert (swapped, blended) == (2, 0 if cap < 2 else 2)
        np.testing.assert_allclose(yaws(poses), expected, atol=1e-9)


def test_a_gated_pair_can_take_the_classical_step_or_its_direction():
    truth = _turning([0.0, 3.0, 3.0, 0.0], step=(0.1, 0.0, 1.0))
    backing = _turning([0.0, 1.0, 1.0, 0.0], step=(0.0, 0.0, -0.5))  # a net that reads the creep as backing off
    true_motions = relative_poses(truth)
    mask = np.array([False, True, True, False])
    swapped = relative_poses(with_classical_motions(backing, true_motions, mask, "classical"))
    np.testing.assert_allclose(swapped[mask], true_motions[mask], atol=1e-9)  # the classical motion, whole
    np.testing.assert_allclose(swapped[~mask], relative_poses(backing)[~mask], atol=1e-9)
    direction = relative_poses(with_classical_motions(backing, true_motions, mask, "direction"))
    want = np.array([0.1, 0.0, 1.0]) / np.hypot(0.1, 1.0) * 0.5  # the true direction at the net's 0.5 m
    np.testing.assert_allclose(direction[mask, :3, 3], [want, want], atol=1e-9)
    np.testing.assert_allclose(direction[mask, :3, :3], true_motions[mask, :3, :3], atol=1e-9)
    with pytest.raises(ValueError, match="translation"):
        with_classical_motions(backing, true_motions, mask, "gt")
    with pytest.raises(InputError, match="fallback.translation"):
        RotationFallbackConfig(translation="gt")


def test_opposed_steps_are_the_pairs_that_point_more_than_90_degrees_apart():
    own = np.array([[0.0, 0.0, -0.2], [0.0, 0.0, 0.5], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.3, 0.0, -0.1]])
    classical = np.array([[0.1, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [-0.2, 0.0, 1.0]])
    # hand-worked dot products: -0.2, 0.5, 0 (exactly 90 degrees: not opposed), standing, -0.06 - 0.1
    np.testing.assert_array_equal(opposed_steps(own, classical), [True, False, False, False, True])
    np.testing.assert_array_equal(opposed_steps(own, np.zeros_like(own)), np.zeros(5, bool))  # no classical step
    with pytest.raises(ValueError, match="opposed_steps"):
        opposed_steps(own, classical[:4])


def test_an_opposed_step_takes_the_trackers_direction_or_step():
    truth = _turning([0.0, 2.0, 2.0, 0.0], step=(0.1, 0.0, 1.0))
    net = integrate(relative_poses(truth)[:, :3, :3], np.array([[0.1, 0, 1], [0, 0, -0.5], [0, 0, -0.5], [0.1, 0, 1.0]]))
    classical = relative_poses(truth)
    opposed = np.array([False, True, True, False])
    gate = np.array([False, False, True, False])
    unit = np.array([0.1, 0.0, 1.0]) / np.hypot(0.1, 1.0)
    out = relative_poses(with_classical_motions(net, classical, np.zeros(4, bool), opposed=opposed,
                                                opposed_translation="direction"))
    np.testing.assert_allclose(out[1:3, :3, 3], [unit * 0.5, unit * 0.5], atol=1e-9)  # the tracker's way, the net's 0.5 m
    np.testing.assert_allclose(out[[0, 3]], relative_poses(net)[[0, 3]], atol=1e-9)
    whole = relative_poses(with_classical_motions(net, classical, gate, "advo", opposed=opposed, opposed_translation="classical"))
    np.testing.assert_allclose(whole[1:3, :3, 3], classical[1:3, :3, 3], atol=1e-9)  # gated under "advo" too
    # a gated pair under "direction" is taken as the gate says; the length blend comes after the direction
    lengths = np.array([np.nan, 1.5, 1.5, np.nan])
    mixed = relative_poses(with_classical_motions(net, classical, gate, "direction", None, 0.0, lengths, 0.5,
                                                  opposed, "classical"))
    np.testing.assert_allclose(mixed[1, :3, 3], classical[1, :3, 3], atol=1e-9)  # whole: no length blend
    np.testing.assert_allclose(mixed[2, :3, 3], unit * 1.0, atol=1e-9)  # the gate's direction, (0.5 + 1.5) / 2 m
    np.testing.assert_array_equal(with_classical_motions(net, classical, np.zeros(4, bool), opposed=np.zeros(4, bool),
                                                         opposed_translation="direction"), net)
    with pytest.raises(ValueError, match="opposed mask"):
        with_classical_motions(net, classical, gate, opposed=opposed[:3], opposed_translation="direction")
    with pytest.raises(ValueError, match="opposed_translation"):
        with_classical_motions(net, classical, gate, opposed=opposed, opposed_translation="gt")
    with pytest.raises(InputError, match="fallback.opposed"):
        RotationFallbackConfig(opposed="forward")


def test_the_run_takes_the_trackers_direction_where_the_net_reads_a_step_backwards(monkeypatch):
    """A fake drive along open road (never gated): the tracker (stubbed) reads every pair as a straight unit step
    forward and fails on pair 3; the net reads pairs 1 and 3 backwards. With ``opposed="direction"`` pair 1 steps
    forward at the net's length; pair 3 (not read) and the default keep the net's steps."""
    from types import SimpleNamespace

    import advo.pipeline.classical.odometry as odometry
    from advo.pipeline.classical.two_view import Step
    from advo.pipeline.stages import run

    statuses = ["ok", "ok", "ok", "failed"]
    couplings = []

    def fake_steps(images, K, conf, progress=True):
        couplings.append(conf.heading_coupling)  # the tracker the fallback's settings make
        return [Step(np.eye(3), np.array([0.0, 0.0, 1.0]), statuses[j]) for j in range(len(images) - 1)]

    monkeypatch.setattr(odometry, "estimate_steps", fake_steps)
    calib = SimpleNamespace(fx_over_width=lambda cam: 0.311, K=lambda cam: np.eye(3), T_cam_cam0=lambda cam: np.eye(4),
                            image_size=lambda cam: (16, 8))
    seq = SimpleNamespace(calib=calib, __len__=lambda: 5)
    steps = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -0.4], [0.0, 0.0, 1.0], [0.0, 0.0, -0.4]])
    net = integrate(np.tile(np.eye(3), (4, 1, 1)), steps)
    road = [np.full((8, 16), 0.311 / 50.0, dtype=np.float32)] * 5
    conf = RotationFallbackConfig(blend=0.0, length_blend=0.0, opposed="direction")
    poses, swapped, blended, _ = run.apply_classical_fallback(seq, 2, net, road, 1.0, conf)
    assert (swapped, blended) == (0, 0)
    want = steps.copy()
    want[1] = [0.0, 0.0, 0.4]
    np.testing.assert_allclose(relative_poses(poses)[:, :3, 3], want, atol=1e-9)
    poses, *_ = run.apply_classical_fallback(seq, 2, net, road, 1.0, RotationFallbackConfig(heading_coupling=0.25))
    np.testing.assert_allclose(relative_poses(poses)[:, :3, 3], steps, atol=1e-9)  # opposed off (the default): the net's
    assert couplings == [1.0, 0.25]  # RotationFallbackConfig's default coupling, then the one asked for
    assert run.fallback_tracker(RotationFallbackConfig(heading_coupling=0.5)) == \
        run.FALLBACK_CLASSICAL.__class__(heading_coupling=0.5)  # advo baseline's settings otherwise
    with pytest.raises(InputError, match="heading_coupling"):
        RotationFallbackConfig(heading_coupling=-1.0)


def test_the_classical_step_takes_its_length_from_the_cached_depth(monkeypatch):
    """``translation="classical"``: a gated pair's step is the tracker's unit step times the median ratio of
    the cached metric depth to its unit-baseline depths at the tracked pixels (here 5 m against 6.25: 0.8 m);
    a pair whose points have no depth keeps the net's step length along the classical direction; a failed
    pair keeps the net's motion."""
    from types import SimpleNamespace

    import advo.pipeline.classical.odometry as odometry
    from advo.pipeline.classical.two_view import Step
    from advo.pipeline.stages import run

    turn = euler_to_matrix(np.array([0.0, np.radians(2.0), 0.0]))
    pixels = np.array([[9.0 + i % 6, 1.0 + i % 6] for i in range(40)])  # in the right half of a 16 x 8 frame
    steps = [Step(turn, np.array([0.0, 0.0, 1.0]), "ok", pixels, np.full(40, 6.25)),
             Step(turn, np.array([0.0, 0.0, 1.0]), "failed"),
             Step(turn, np.array([0.6, 0.0, 0.8]), "ok", pixels, np.full(40, 6.25)),
             Step(turn, np.array([0.6, 0.0, 0.8]), "ok", pixels, np.full(40, 6.25))]
    monkeypatch.setattr(odometry, "estimate_steps", lambda images, K, conf, progress=True: steps)
    calib = SimpleNamespace(fx_over_width=lambda cam: 0.311, K=lambda cam: np.eye(3), T_cam_cam0=lambda cam: np.eye(4),
                            image_size=lambda cam: (16, 8))
    seq = SimpleNamespace(calib=calib, __len__=lambda: 5)
    straight = _turning([0.0] * 4, step=(0.0, 0.0, 1.5))
    walls = [np.full((8, 16), 0.311 / 5.0, dtype=np.float32)] * 5  # a wall 5 m away
    walls[3] = np.where(np.arange(16) < 8, walls[0], 0.0).astype(np.float32)  # frame 3: sky on the right half
    poses, swapped, _, _ = run.apply_classical_fallback(seq, 2, straight, walls, 1.0,
                                                         RotationFallbackConfig(translation="classical"))
    assert swapped == 3
    steps_out = relative_poses(poses)[:, :3, 3]
    np.testing.assert_allclose(steps_out[0], [0.0, 0.0, 0.8], atol=1e-6)  # 5 m / 6.25 at unit baseline
    np.testing.assert_allclose(steps_out[1], [0.0, 0.0, 1.5], atol=1e-9)  # failed: the net's motion
    np.testing.assert_allclose(steps_out[2], [0.48, 0.0, 0.64], atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(steps_out[3]), 1.5, atol=1e-6)  # too few points with depth
    np.testing.assert_allclose(steps_out[3] / 1.5, [0.6, 0.0, 0.8], atol=1e-6)
    # the gate shut, the length blend alone: the net's direction at the mean of its 1.5 and the metric 0.8 m, the
    # failed pair and the one without depth at the net's length
    shut = RotationFallbackConfig(near_m=1e-6, blend=0.0)
    poses, swapped, blended, relengthed = run.apply_classical_fallback(seq, 2, straight, walls, 1.0, shut)
    assert (swapped, blended, relengthed) == (0, 0, 2)
    np.testing.assert_allclose(relative_poses(poses)[:, :3, 3], [[0.0, 0.0, 1.15], [0.0, 0.0, 1.5], [0.0, 0.0, 1.15],
                                                                 [0.0, 0.0, 1.5]], atol=1e-6)
    # camera 2 sits 6 cm beside camera 0: the metric step is camera 0's, whose turn moves it a little differently
    T_cam_cam0 = np.eye(4)
    T_cam_cam0[0, 3] = 0.06
    calib.T_cam_cam0 = lambda cam: T_cam_cam0
    def metric_cam0(direction):  # camera 2's metric step (0.8 m along its unit step) seen as camera 0's
        m_cam = np.eye(4)
        m_cam[:3, :3], m_cam[:3, 3] = turn, 0.8 * np.asarray(direction)
        return np.linalg.norm((np.linalg.inv(T_cam_cam0) @ m_cam @ T_cam_cam0)[:3, 3])

    expected = [(1.5 + metric_cam0([0.0, 0.0, 1.0])) / 2, 1.5, (1.5 + metric_cam0([0.6, 0.0, 0.8])) / 2, 1.5]
    assert abs(expected[0] - 1.15) > 5e-4 and abs(expected[2] - 1.15) > 5e-5  # the lever arm shows
    poses = run.apply_classical_fallback(seq, 2, straight, walls, 1.0, shut)[0]
    np.testing.assert_allclose(np.linalg.norm(relative_poses(poses)[:, :3, 3], axis=1), expected, atol=1e-6)


def test_the_tracker_reads_every_frame_only_for_a_blend(monkeypatch):
    """Either blend needs the classical motion of every pair, so the worker thread starts; with both at 0 (or the
    fallback off, or PnP, which needs the cached depth) it does not."""
    from types import SimpleNamespace

    from advo.pipeline.classical import background
    from advo.pipeline.stages import run
    from advo.pipeline.stages.run import RunConfig

    started = []
    monkeypatch.setattr(background, "BackgroundSteps", lambda frames, K, conf: started.append(conf.heading_coupling)
                        or SimpleNamespace(cancel=lambda: None))
    seq = SimpleNamespace(calib=SimpleNamespace(K=lambda cam: np.eye(3)))
    cases = [({}, True), ({"blend": 0.0}, True), ({"length_blend": 0.0}, True), ({"blend": 0.0, "length_blend": 0.0}, False),
             ({"blend": 0.0, "length_blend": 0.0, "opposed": "direction"}, True), ({"source": "pnp"}, False)]
    for fallback, wanted in cases:
        conf = RunConfig(input="x", fallback=RotationFallbackConfig(**fallback))
        assert conf.fallback.tracks_every_pair == (fallback.get("blend", 0.5) > 0 or fallback.get("length_blend", 0.5) > 0
                                                   or fallback.get("opposed", "advo") != "advo")
        with run._background_tracking(conf, seq, 2) as tracking:
            assert (tracking is not None) == wanted, fallback
    with run._background_tracking(RunConfig(input="x", rotation_fallback="none"), seq, 2) as tracking:
        assert tracking is None
    assert started == [1.0] * 4  # the worker tracks with the fallback's coupled heading prior


def test_run_takes_the_depth_aided_source_from_its_config_file(drive, tmp_path, capsys):
    """``fallback.source`` through `advo run --config`: "joint" with a gate open on every pair runs over the
    drive's own cached depth and counts its pairs (a pair it fails on keeps AD-VO's motion), and the resolved
    source is saved beside the output; an unknown source is one line and exit 2, nothing written."""
    from advo.pipeline.cli import main as cli

    d, depth, vo = drive
    plain, _ = _run(drive, tmp_path / "plain", "--rotation-fallback", "none")
    joint = tmp_path / "joint.yaml"
    joint.write_text(yaml.safe_dump({"fallback": {"source": "joint", "near_m": 1e9, "min_yaw_deg": 0.0,
                                                  "translation": "classical"}}))
    poses, summary = _run(drive, tmp_path / "joint", "--config", str(joint))
    assert 1 <= summary["rotation_fallback_pairs"] <= len(plain) - 1  # all 9 here; an ISA's other bf16 depth may fail a few
    assert np.isfinite(poses).all() and poses.shape == plain.shape and not np.allclose(poses, plain)
    saved = yaml.safe_load((tmp_path / "joint" / "run_config.yaml").read_text())
    assert saved["fallback"]["source"] == "joint" and saved["fallback"]["depth_weight"] == 0.1
    for extra, words in ((["--rotation-blend", "1.5"], "fallback.blend"), (["--rotation-blend", "nan"], "fallback.blend"),
                         (["--rotation-blend", "0.5", "--rotation-fallback", "none"], "--rotation-fallback classical"),
                         (["--length-blend", "-0.1"], "fallback.length_blend"), (["--length-blend", "nan"], "fallback.length_blend"),
                         (["--length-blend", "0.5", "--rotation-fallback", "none"], "--rotation-fallback classical")):
        capsys.readouterr()
        assert cli(["run", "--input", str(d / "world"), "--seq", "00", "--out", str(tmp_path / "bad"), "--depth-ckpt",
                    str(depth), "--vo-ckpt", str(vo), "--no-cloud", "--no-plot", *extra]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and words in err[0], (extra, err)
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"fallback": {"source": "lidar"}}))
    capsys.readouterr()
    assert cli(["run", "--input", str(d / "world"), "--seq", "00", "--out", str(tmp_path / "bad"), "--depth-ckpt", str(depth),
                "--vo-ckpt", str(vo), "--config", str(bad), "--no-cloud", "--no-plot"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "fallback.source" in err[0]
    assert not (tmp_path / "bad" / "trajectory.txt").exists()


def test_the_background_tracker_hands_on_its_error_and_stops_with_a_failed_run(drive, tmp_path, monkeypatch, capsys):
    """With a blend the tracker reads every frame in a worker thread beside the depth net: its error is the run's
    (one line, exit 2, nothing written), and a run that fails elsewhere leaves no worker behind."""
    import threading

    import advo.pipeline.classical.odometry as odometry
    from advo.pipeline.cli import main as cli
    from advo.vo.inference import PosePredictor

    d, depth, vo = drive
    args = ["run", "--input", str(d / "world"), "--seq", "00", "--depth-ckpt", str(depth), "--vo-ckpt", str(vo),
            "--no-cloud", "--no-plot"]

    def broken(images, K, conf, progress=True):
        raise InputError("frame 3: the tracker's test failure")

    monkeypatch.setattr(odometry, "estimate_steps", broken)
    capsys.readouterr()
    assert cli(args + ["--out", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "the tracker's test failure" in err[0]
    assert not (tmp_path / "a" / "trajectory.txt").exists()
    monkeypatch.undo()

    def endless(images, K, conf, progress=True):  # a tracker that would read frames until told to stop
        import time

        while True:
            images[0]
            time.sleep(0.005)

    seen = []

    def failing_vo(self, *a, **k):
        seen.extend(t.name for t in threading.enumerate())
        raise InputError("vo: the test's failure")

    monkeypatch.setattr(odometry, "estimate_steps", endless)
    monkeypatch.setattr(PosePredictor, "run_sequence", failing_vo)
    assert cli(args + ["--out", str(tmp_path / "b")]) == 2
    assert "advo-classical-tracking" in seen  # it ran beside the depth stage ...
    assert not any(t.name == "advo-classical-tracking" for t in threading.enumerate())  # ... and was stopped


def test_background_steps_are_the_trackers_own_and_stop_when_cancelled(monkeypatch):
    """`BackgroundSteps` hands back exactly what `estimate_steps` returns for the same frames, raises the worker's
    error in the caller, and a cancelled worker ends at its next frame read."""
    import threading
    import time

    import advo.pipeline.classical.odometry as odometry
    from advo.pipeline.classical.background import BackgroundSteps, CancellableFrames
    from advo.pipeline.classical.config import ClassicalVOConfig

    frames = [np.full((4, 4, 3), i, np.uint8) for i in range(6)]
    monkeypatch.setattr(odometry, "estimate_steps", lambda images, K, conf, progress=True: [int(images[i][0, 0, 0]) for i in range(len(images))])
    assert BackgroundSteps(frames, np.eye(3), ClassicalVOConfig()).steps() == [0, 1, 2, 3, 4, 5]

    def broken(images, K, conf, progress=True):
        raise ValueError("frame 2 is broken")

    monkeypatch.setattr(odometry, "estimate_steps", broken)
    with pytest.raises(ValueError, match="frame 2 is broken"):
        BackgroundSteps(frames, np.eye(3), ClassicalVOConfig()).steps()

    reads = []

    def endless(images, K, conf, progress=True):
        while True:
            reads.append(images[0])
            time.sleep(0.002)

    monkeypatch.setattr(odometry, "estimate_steps", endless)
    job = BackgroundSteps(frames, np.eye(3), ClassicalVOConfig(), name="test-endless")
    while not reads:
        time.sleep(0.002)
    job.cancel()
    assert not job._thread.is_alive() and not any(t.name == "test-endless" for t in threading.enumerate())
    with pytest.raises(RuntimeError, match="cancelled"):
        job.steps()
    stop = threading.Event()
    lazy = CancellableFrames(frames, stop)
    assert len(lazy) == 6 and lazy[3] is frames[3]
    stop.set()
    with pytest.raises(Exception) as cancelled:
        lazy[3]
    assert type(cancelled.value).__name__ == "_Cancelled" and len(lazy) == 6

    monkeypatch.setattr(odometry, "estimate_steps", broken)
    failed = BackgroundSteps(frames, np.eye(3), ClassicalVOConfig())
    failed._thread.join()
    with pytest.raises(ValueError, match="frame 2 is broken"):
        failed.raise_if_failed()  # without waiting: the error is already there
    BackgroundSteps(frames, np.eye(3), ClassicalVOConfig()).cancel()
