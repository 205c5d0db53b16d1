"""The classical fallback (`advo.pipeline.classical.fallback*`, `advo run --rotation-fallback classical`): the pure
combine on hand-made arrays, the gate and the tracked spans on hand-worked frames, the metric lengths on a wall of
known depth, and the run's plumbing against `advo baseline`'s own rotations and metric lengths."""
from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from advo.depth.errors import InputError
from advo.pipeline.classical.fallback_combine import (blend_lengths, blend_rotations, combine_motions, fallback_mask,
                                                      redirect_steps)
from advo.pipeline.classical.fallback_config import RotationFallbackConfig
from advo.pipeline.classical.fallback_tracking import (classical_motions, facing_depth, metric_lengths,
                                                       spans_to_track, track_pairs, tracked_spans)
from advo.pipeline.classical.scale import MetricDepths
from advo.pipeline.classical.two_view import Step
from advo.vo.geometry import euler_to_matrix, integrate, relative_poses, to_homogeneous

NEAR, FAR = 5.0, 50.0  # facing depths (m): a wall in front, open road


def _yaw(deg) -> np.ndarray:
    return euler_to_matrix(np.array([[0.0, np.radians(deg), 0.0]]))[0]


def _motions(yaw_deg, steps) -> np.ndarray:
    """(N-1, 4, 4) motions turning yaw_deg[k] degrees and moving steps[k] (3,) at pair k."""
    return to_homogeneous(np.stack([_yaw(d) for d in yaw_deg]), np.asarray(steps, dtype=np.float64))


def _yaws(motions) -> np.ndarray:
    return np.degrees(np.arctan2(motions[:, 0, 2], motions[:, 2, 2]))


def _turning(yaw_deg, step=(0.0, 0.0, 1.0)):
    """Poses (N+1, 4, 4) of a drive that turns yaw_deg[k] and moves ``step`` (in its own frame) at pair k."""
    m = _motions(yaw_deg, np.tile(step, (len(yaw_deg), 1)))
    return integrate(m[:, :3, :3], m[:, :3, 3])


# ------------------------------------------------------------------------------------------ the pure combine
def test_the_combine_blends_gates_and_keeps_what_the_tracker_did_not_read():
    """Five pairs, AD-VO straight at 1 m, the tracker turning 4 degrees at 2 m: pair 0 faces a wall (gated: the
    classical 4 degrees whole), pair 1 faces the road (blended halfway: 2 degrees, length (1 + 2) / 2 = 1.5 along
    AD-VO's direction, which the direction gate is opened to keep), pair 2 failed, pair 3 stood still and pair 4
    was not tracked: AD-VO's motion, each."""
    advo = _motions([0.0] * 5, [[0.6, 0.0, 0.8]] * 5)  # unit steps, sideways
    classical = _motions([4.0] * 5, [[0.0, 0.0, 2.0]] * 5)
    status = np.array(["ok", "ok", "failed", "static", "untracked"])
    lengths = np.array([2.0, 2.0, 2.0, 2.0, 2.0])  # the caller's, even where the tracker did not read: never used
    facing = np.array([NEAR, FAR, NEAR, NEAR, NEAR, FAR])
    conf = RotationFallbackConfig(blend=0.5, length_blend=0.5, max_direction_deg=180.0)
    out, counts = combine_motions(advo, classical, status, lengths, facing, conf)
    np.testing.assert_allclose(_yaws(out), [4.0, 2.0, 0.0, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(out[:, :3, 3], [[0.9, 0.0, 1.2], [0.9, 0.0, 1.2], [0.6, 0.0, 0.8], [0.6, 0.0, 0.8],
                                               [0.6, 0.0, 0.8]], atol=1e-12)  # AD-VO's direction at 1.5 m where read
    np.testing.assert_allclose(out[2:], advo[2:], atol=0)
    assert counts == {"rotation_fallback_pairs": 1, "rotation_blended_pairs": 1, "redirected_pairs": 0, "length_blended_pairs": 2,
                      "tracked_pairs": 4, "tracker_failed_pairs": 1, "tracker_static_pairs": 1}


def test_a_step_far_off_the_trackers_direction_takes_it_with_its_own_length():
    """The tracker straight ahead at every pair. AD-VO's steps: 36.87 degrees sideways (0.6, 0, 0.8), 5.71 degrees
    (0.1, 0, 1.0), backwards (0, 0, -2), and the sideways one again on a pair the tracker failed on. With the gate at
    10 degrees the first and third turn onto the tracker's direction (1 m and 2 m ahead), the second and the
    unread one keep AD-VO's; then the length blend (0.5 toward 3 m) scales each read step along what it became."""
    advo = _motions([0.0] * 4, [[0.6, 0.0, 0.8], [0.1, 0.0, 1.0], [0.0, 0.0, -2.0], [0.6, 0.0, 0.8]])
    classical = _motions([0.0] * 4, [[0.0, 0.0, 1.0]] * 4)
    status = np.array(["ok", "ok", "ok", "failed"])
    lengths = np.full(4, 3.0)
    out, counts = combine_motions(advo, classical, status, lengths, np.full(5, FAR), RotationFallbackConfig())
    near = np.hypot(0.1, 1.0)
    np.testing.assert_allclose(out[:, :3, 3], [[0.0, 0.0, 2.0], [0.1 * (0.5 + 1.5 / near), 0.0, 0.5 + 1.5 / near],
                                               [0.0, 0.0, 2.5], [0.6, 0.0, 0.8]], atol=1e-12)
    assert counts["redirected_pairs"] == 2 and counts["length_blended_pairs"] == 3
    kept, _ = combine_motions(advo, classical, status, lengths, np.full(5, FAR), RotationFallbackConfig(max_direction_deg=180.0))
    assert kept[2, 2, 3] < 0  # the gate opened: the backward step stays backward


def test_redirect_steps_on_hand_worked_vectors():
    """The boundary is strict (a step exactly at the limit stays); a NaN or zero direction and a standing step are
    left alone; the turned step keeps its length."""
    steps = np.array([[1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 3.0, 0.0], [0.0, 3.0, 0.0], [0.0, 0.0, 0.0]])
    dirs = np.array([[0.0, 1.0, 0.0], [0.0, 2.0, 0.0], [np.nan] * 3, [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    out, turned = redirect_steps(steps, dirs, 45.0 + 1e-9)
    np.testing.assert_allclose(out, [[0.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 3.0, 0.0], [0.0, 3.0, 0.0], [0.0, 0.0, 0.0]], atol=1e-12)
    assert turned.tolist() == [True, False, False, False, False]
    out, turned = redirect_steps(steps, dirs, 44.0)
    np.testing.assert_allclose(out[1], [0.0, np.sqrt(2.0), 0.0], atol=1e-12)
    with pytest.raises(ValueError):
        redirect_steps(steps, dirs[:, :2], 10.0)


@pytest.mark.parametrize("bad", [0.0, -5.0, 180.5, float("nan")])
def test_a_bad_direction_gate_is_a_one_line_error(bad):
    with pytest.raises(InputError, match="fallback.max_direction_deg must lie in"):
        RotationFallbackConfig(max_direction_deg=bad)


def test_the_combines_weights_move_each_reading_part_of_the_way():
    """Hand-worked weights: a rotation blend of 0.25 between 0 and 4 degrees gives 1 degree; a length blend of 1 the
    metric length whole; a NaN length and a standing AD-VO step keep AD-VO's step (neither counted); both weights 0
    change nothing but the gated pair's rotation."""
    advo = _motions([0.0] * 4, [[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    classical = _motions([4.0] * 4, [[0.0, 0.0, 1.0]] * 4)
    status = np.array(["ok"] * 4)
    lengths = np.array([3.0, 3.0, np.nan, 3.0])
    facing = np.full(5, FAR)
    out, counts = combine_motions(advo, classical, status, lengths, facing, RotationFallbackConfig(blend=0.25, length_blend=1.0))
    np.testing.assert_allclose(_yaws(out), [1.0] * 4, atol=1e-9)
    np.testing.assert_allclose(out[:, 2, 3], [3.0, 3.0, 1.0, 0.0], atol=1e-12)
    assert (counts["rotation_blended_pairs"], counts["length_blended_pairs"]) == (4, 2)
    facing[1] = NEAR  # pair 1 gated
    out, counts = combine_motions(advo, classical, status, lengths, facing, RotationFallbackConfig(blend=0.0, length_blend=0.0))
    np.testing.assert_allclose(_yaws(out), [0.0, 4.0, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(out[:, :3, 3], advo[:, :3, 3], atol=0)
    assert (counts["rotation_fallback_pairs"], counts["rotation_blended_pairs"], counts["length_blended_pairs"]) == (1, 0, 0)


def test_the_combine_refuses_arrays_of_the_wrong_shape_or_status():
    advo, status, lengths, facing = np.tile(np.eye(4), (3, 1, 1)), np.array(["ok"] * 3), np.ones(3), np.full(4, FAR)
    conf = RotationFallbackConfig()
    for args in ((advo[:2], advo, status, lengths, facing), (advo, advo, status[:2], lengths, facing),
                 (advo, advo, status, lengths[:2], facing), (advo, advo, status, lengths, facing[:3])):
        with pytest.raises(ValueError):
            combine_motions(*args, conf)
    with pytest.raises(ValueError, match="status"):
        combine_motions(advo, advo, np.array(["ok", "ok", "lost"]), lengths, facing, conf)


def test_the_gate_needs_a_near_surface_and_a_classical_turn():
    classical = relative_poses(_turning([1.0, 1.0, 0.1, -2.0]))
    facing = np.array([5.0, 20.0, 5.0, 8.0, 3.0])  # frame t-1 of pair t-1 -> t decides
    mask = fallback_mask(facing, classical, RotationFallbackConfig(near_m=11.0, min_yaw_deg=0.42))
    np.testing.assert_array_equal(mask, [True, False, False, True])  # far / too little turn / a right turn counts
    assert not fallback_mask(facing, classical, RotationFallbackConfig(near_m=1.0)).any()
    with pytest.raises(ValueError):
        fallback_mask(facing[:-1], classical, RotationFallbackConfig())


def test_a_blend_moves_along_the_geodesic():
    np.testing.assert_allclose(blend_rotations(_yaw(0.0)[None], _yaw(4.0)[None], 0.5), _yaw(2.0)[None], atol=1e-12)
    np.testing.assert_allclose(blend_rotations(_yaw(1.0)[None], _yaw(-3.0)[None], 0.25), _yaw(0.0)[None], atol=1e-12)
    rng = np.random.default_rng(0)
    A = euler_to_matrix(rng.normal(0.0, 0.05, (6, 3)))
    B = euler_to_matrix(rng.normal(0.0, 0.05, (6, 3)))
    np.testing.assert_allclose(blend_rotations(A, B, 0.0), A, atol=1e-12)
    np.testing.assert_allclose(blend_rotations(A, B, 1.0), B, atol=1e-12)
    mid = blend_rotations(A, B, 0.5)
    half = np.transpose(A, (0, 2, 1)) @ mid  # the same relative rotation twice is A's way to B
    np.testing.assert_allclose(half @ half, np.transpose(A, (0, 2, 1)) @ B, atol=1e-12)
    with pytest.raises(ValueError):
        blend_rotations(A, B[:3], 0.5)


def test_a_length_blend_moves_the_step_lengths_and_keeps_their_directions():
    steps = np.array([[0.0, 0.0, 1.0], [0.6, 0.0, 0.8], [0.0, 0.0, 2.0], [0.0, 0.0, 0.0]])
    lengths = np.array([3.0, 2.0, np.nan, 1.0])
    out = blend_lengths(steps, lengths, 0.5)  # hand-worked: lengths 2 and 1.5, the unknown and the standing step kept
    np.testing.assert_allclose(out, [[0.0, 0.0, 2.0], [0.9, 0.0, 1.2], [0.0, 0.0, 2.0], [0.0, 0.0, 0.0]], atol=1e-12)
    np.testing.assert_allclose(blend_lengths(steps, lengths, 0.0), steps, atol=1e-12)
    with pytest.raises(ValueError):
        blend_lengths(steps, lengths[:3], 0.5)


# ------------------------------------------------------------------------ what is tracked, and its readings
def test_facing_depth_reads_the_central_half_in_metres():
    d = np.full((8, 16), 0.001, dtype=np.float32)  # a far border ...
    d[2:6, 4:12] = 0.0311  # ... around a central half at 0.311 / 0.0311 = 10 m
    assert facing_depth(d, 0.311, 1.0) == pytest.approx(10.0, rel=1e-5)
    assert facing_depth(d, 0.311, 0.5) == pytest.approx(5.0, rel=1e-5)  # metric depth scales with the baseline
    assert facing_depth(d[None], 0.311, 1.0) == pytest.approx(10.0, rel=1e-5)  # a (C, H, W) map: its first channel
    assert facing_depth(np.zeros((8, 16)), 0.311, 1.0) == float("inf")  # sky: nothing faced


def test_the_tracker_runs_only_around_the_pairs_that_face_a_near_surface():
    facing = np.array([FAR] * 10 + [NEAR] * 2 + [FAR] * 3 + [NEAR] + [FAR] * 8)  # 24 frames, 23 pairs
    # pairs (10, 11), (11, 12) and (15, 16) need a classical motion; 3 frames of warm-up before each
    assert tracked_spans(facing, 11.0, warmup=3) == [(7, 17)]  # 12 + 3 warm-up reaches back into the first span
    assert tracked_spans(facing, 11.0, warmup=1) == [(9, 13), (14, 17)]
    assert tracked_spans(facing, 1.0) == []  # nothing near: no tracking at all
    assert tracked_spans(np.full(5, NEAR), 11.0) == [(0, 5)]  # near everywhere: every frame, clipped at 0
    assert tracked_spans(np.array([FAR] * 5 + [NEAR, FAR]), 11.0, warmup=0) == [(5, 7)]  # the last pair


def test_one_decision_says_what_the_tracker_reads():
    """A blend needs every pair, known before any depth exists; the fast mode's spans wait for the facing depth."""
    facing = np.array([FAR] * 6 + [NEAR] + [FAR] * 3)
    for blends in ({}, {"blend": 0.0}, {"length_blend": 0.0}):
        conf = RotationFallbackConfig(**blends)
        assert conf.tracks_every_pair and spans_to_track(conf, 10) == spans_to_track(conf, 10, facing) == [(0, 10)]
    fast = RotationFallbackConfig(blend=0.0, length_blend=0.0)
    assert not fast.tracks_every_pair and spans_to_track(fast, 10) is None
    assert spans_to_track(fast, 10, facing) == [(3, 8)]


def test_the_classical_motions_are_camera_zeros_and_only_read_pairs_count():
    """Camera 2 sits b = 6 cm right of camera 0 (T_cam_cam0 = [I, b]): its step R, t_c is camera 0's R,
    t_c + (R - I) b (hand-worked); failed, static and untracked pairs give the identity and their status."""
    T_cam_cam0 = np.eye(4)
    T_cam_cam0[0, 3] = 0.06
    R = _yaw(10.0)
    steps = [Step(R, np.array([0.0, 0.0, 1.0]), "ok"), Step(R, np.array([0.0, 0.0, 1.0]), "failed"),
             Step(np.eye(3), np.zeros(3), "static"), None]
    motions, status = classical_motions(steps, T_cam_cam0)
    assert status.tolist() == ["ok", "failed", "static", "untracked"]
    c, s = np.cos(np.radians(10.0)), np.sin(np.radians(10.0))
    np.testing.assert_allclose(motions[0, :3, :3], R, atol=1e-12)
    np.testing.assert_allclose(motions[0, :3, 3], [0.06 * (c - 1.0), 0.0, 1.0 - 0.06 * s], atol=1e-12)
    np.testing.assert_allclose(motions[1:], np.tile(np.eye(4), (3, 1, 1)), atol=0)


def test_metric_lengths_are_the_depth_ratio_of_the_read_pairs():
    """A wall 5 m away (disparity 0.311 / 5 at f/W 0.311, baseline 1 m) against tracked points at 6.25 m for a unit
    step: the step is 0.8 m. A pair whose points see sky, a failed one and one not asked for get NaN."""
    pixels = np.array([[9.0 + i % 6, 1.0 + i % 6] for i in range(40)])  # in the right half of a 16 x 8 frame
    ok = lambda t: Step(np.eye(3), np.asarray(t, dtype=np.float64), "ok", pixels, np.full(40, 6.25))
    steps = [ok([0.0, 0.0, 1.0]), Step(np.eye(3), np.array([0.0, 0.0, 1.0]), "failed"), ok([0.6, 0.0, 0.8]),
             ok([0.6, 0.0, 0.8]), ok([0.0, 0.0, 1.0])]
    wall = np.full((8, 16), 0.311 / 5.0, dtype=np.float32)
    sky = np.where(np.arange(16) < 8, wall, 0.0).astype(np.float32)  # the right half: no depth
    depths = MetricDepths([wall, wall, wall, sky, wall, wall], 0.311, 1.0)
    np.testing.assert_allclose(depths[0], np.full((8, 16), 5.0), rtol=1e-6)
    wanted = np.array([True, True, True, True, False])
    lengths = metric_lengths(steps, wanted, depths, (16, 8), np.eye(4), RotationFallbackConfig().tracker)
    np.testing.assert_allclose(lengths, [0.8, np.nan, 0.8, np.nan, np.nan], rtol=1e-6)


# ------------------------------------------------------------------------------------------- the run's plumbing
def test_a_bad_fallback_setting_fails_where_the_config_is_built(tmp_path):
    from advo.depth.engine.config import resolve_config
    from advo.pipeline.stages.run import RunConfig

    with pytest.raises(InputError, match="rotation_fallback"):
        RunConfig(input="x", rotation_fallback="orb")
    with pytest.raises(InputError, match="near_m"):
        RotationFallbackConfig(near_m=0.0)
    for key, value in (("blend", 1.5), ("length_blend", float("nan"))):
        with pytest.raises(InputError, match=f"fallback.{key}"):
            RotationFallbackConfig(**{key: value})
    for removed in ("translation", "source", "opposed", "blend_cap_deg", "heading_coupling"):  # options no more
        with pytest.raises(InputError, match=removed):
            resolve_config(RunConfig, None, {f"fallback.{removed}": 1})
    assert RunConfig().rotation_fallback == "classical"
    assert (RunConfig().fallback.blend, RunConfig().fallback.length_blend) == (0.75, 0.5)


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
    from advo.vo.pose_io import read_kitti_poses

    d, depth, vo = drive
    assert cli(["run", "--input", str(d / "world"), "--seq", "00", "--out", str(out), "--depth-ckpt", str(depth),
                "--vo-ckpt", str(vo), "--no-cloud", "--no-plot", *extra]) == 0
    return read_kitti_poses(out / "trajectory.txt"), json.loads((out / "summary.json").read_text())


def _as_the_runs_tracker(folder):
    """An `advo baseline --config` file with the settings of the fallback's tracker (`RotationFallbackConfig.tracker`)."""
    from advo.depth.engine.config import to_dict

    files = {"data", "seq", "out", "scale", "cache", "oracle", "cam", "baseline"}
    path = folder / "tracker.yaml"
    path.write_text(yaml.safe_dump({k: v for k, v in to_dict(RotationFallbackConfig().tracker).items() if k not in files}))
    return path


def test_track_pairs_tracks_each_span_afresh_and_reuses_a_whole_drive(drive):
    from advo.pipeline.classical.odometry import estimate_steps
    from advo.pipeline.classical.fallback_tracking import FrameSpan
    from advo.pipeline.data.kitti import CameraImages, open_sequence

    d, _, _ = drive
    seq = open_sequence(d / "world", "00")
    frames, K, tracker = CameraImages(seq, 2), seq.calib.K(2), RotationFallbackConfig().tracker
    steps = track_pairs(frames, K, [(1, 4), (6, 10)], tracker)
    assert [s is None for s in steps] == [True, False, False, True, True, True, False, False, False]
    for (a, b) in ((1, 4), (6, 10)):  # each span from its own first frame: the tracker's own steps of that span
        for got, want in zip(steps[a:b - 1], estimate_steps(FrameSpan(frames, a, b), K, tracker, progress=False)):
            np.testing.assert_array_equal(got.R, want.R)
            assert got.status == want.status
    whole = [Step(np.eye(3), np.zeros(3), "static")] * 9
    assert track_pairs(frames, K, [(0, 10)], tracker, whole) == whole  # the worker's steps, not tracked again
    with pytest.raises(RuntimeError, match="precomputed"):
        track_pairs(frames, K, [(0, 10)], tracker, whole[:5])


def test_run_takes_the_baselines_rotations_where_the_gate_opens(drive, tmp_path):
    from advo.pipeline.cli import main as cli
    from advo.vo.pose_io import read_kitti_poses

    d, _, _ = drive
    plain, summary = _run(drive, tmp_path / "plain", "--rotation-fallback", "none")
    assert "rotation_fallback_pairs" not in summary
    closed = tmp_path / "closed.yaml"
    closed.write_text(yaml.safe_dump({"rotation_fallback": "classical", "fallback": {"near_m": 1e-6, "blend": 0.0, "length_blend": 0.0}}))
    shut, summary = _run(drive, tmp_path / "shut", "--config", str(closed))
    assert summary["rotation_fallback_pairs"] == summary["rotation_blended_pairs"] == summary["length_blended_pairs"] == 0
    assert summary["tracked_pairs"] == 0  # the fast mode: nothing faces a surface that near, nothing is tracked
    np.testing.assert_array_equal(shut, plain)  # a gate that never opens changes nothing without a blend
    every, summary = _run(drive, tmp_path / "every", "--set", "fallback.near_m=1e9", "--set", "fallback.min_yaw_deg=0",
                          "--set", "fallback.max_direction_deg=0.000001", "--length-blend", "0")
    read = len(plain) - 1 - summary["tracker_failed_pairs"] - summary["tracker_static_pairs"]
    assert summary["tracked_pairs"] == len(plain) - 1 and summary["rotation_fallback_pairs"] == read == len(plain) - 1
    assert cli(["baseline", "--data", str(d / "world"), "--seq", "00", "--out", str(tmp_path / "bl"), "--scale", "gt",
                "--config", str(_as_the_runs_tracker(tmp_path))]) == 0
    classical = read_kitti_poses(tmp_path / "bl" / "00.txt")
    np.testing.assert_allclose(relative_poses(every)[:, :3, :3], relative_poses(classical)[:, :3, :3], atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(relative_poses(every)[:, :3, 3], axis=1),
                               np.linalg.norm(relative_poses(plain)[:, :3, 3], axis=1), atol=1e-6)  # AD-VO's lengths kept
    unit = lambda m: m[:, :3, 3] / np.linalg.norm(m[:, :3, 3], axis=1, keepdims=True)
    assert summary["redirected_pairs"] == read  # the direction gate shut tight: every read step the tracker's way
    # the combine reads the tracker's unit step carried to camera 0; the baseline's metric one differs in direction by
    # the lever arm of camera c's offset through the turn, (R - I) t / length: below 1e-4 on this drive
    np.testing.assert_allclose(unit(relative_poses(every)), unit(relative_poses(classical)), atol=1e-4)
    # the gate shut, a blend of 0.5: each rotation halfway between the net's and the baseline's (flag beats file)
    halfway, summary = _run(drive, tmp_path / "half", "--config", str(closed), "--rotation-blend", "0.5")
    assert summary["rotation_fallback_pairs"] == 0 and summary["rotation_blended_pairs"] == len(plain) - 1
    R_net, R_half = relative_poses(plain)[:, :3, :3], relative_poses(halfway)[:, :3, :3]
    step = np.transpose(R_net, (0, 2, 1)) @ R_half
    np.testing.assert_allclose(step @ step, np.transpose(R_net, (0, 2, 1)) @ relative_poses(classical)[:, :3, :3], atol=1e-6)
    saved = yaml.safe_load((tmp_path / "every" / "run_config.yaml").read_text())  # the resolved setting, saved
    ground = saved["fallback"].pop("ground")  # the road scale's settings, its camera height resolved from the input
    assert ground["camera_height"] > 0 and ground["camera_height_source"]
    assert saved["rotation_fallback"] == "classical" and saved["fallback"] == {"near_m": 1e9, "min_yaw_deg": 0.0,
                                                                               "blend": 0.75, "length_blend": 0.0,
                                                                               "max_direction_deg": 1e-6, "scale_source": "road"}


def test_run_blends_step_lengths_toward_the_baselines_metric_ones(drive, tmp_path):
    """The gates shut and no rotation blend: ``--length-blend 1`` gives AD-VO's rotations and directions of travel at
    the step lengths of `advo baseline --scale disparity` on the run's own cache (the same tracker and the same
    points against the same depth), and the default 0.5 their mean with AD-VO's lengths."""
    from advo.pipeline.cli import main as cli
    from advo.vo.pose_io import read_kitti_poses

    d, _, _ = drive
    plain, _ = _run(drive, tmp_path / "plain", "--rotation-fallback", "none")
    closed = tmp_path / "closed.yaml"
    closed.write_text(yaml.safe_dump({"fallback": {"near_m": 1e-6, "blend": 0.0, "max_direction_deg": 180.0,
                                                   "scale_source": "depth"}}))  # the road's lengths not taken
    whole, summary = _run(drive, tmp_path / "whole", "--config", str(closed), "--length-blend", "1")
    assert summary["rotation_blended_pairs"] == 0 and summary["length_blended_pairs"] == len(plain) - 1
    assert cli(["baseline", "--data", str(d / "world"), "--seq", "00", "--out", str(tmp_path / "bl"), "--config",
                str(_as_the_runs_tracker(tmp_path)), "--scale", "disparity", "--cache", summary["cache"]]) == 0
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


def test_bad_blend_flags_are_one_line_and_exit_2(drive, tmp_path, capsys):
    from advo.pipeline.cli import main as cli

    d, depth, vo = drive
    for extra, words in ((["--rotation-blend", "1.5"], "fallback.blend"), (["--rotation-blend", "nan"], "fallback.blend"),
                         (["--rotation-blend", "0.5", "--rotation-fallback", "none"], "--rotation-fallback classical"),
                         (["--length-blend", "-0.1"], "fallback.length_blend"),
                         (["--length-blend", "0.5", "--rotation-fallback", "none"], "--rotation-fallback classical"),
                         (["--set", "fallback.source=pnp"], "source"), (["--set", "fallback"], "KEY=VALUE")):
        capsys.readouterr()
        assert cli(["run", "--input", str(d / "world"), "--seq", "00", "--out", str(tmp_path / "bad"), "--depth-ckpt",
                    str(depth), "--vo-ckpt", str(vo), "--no-cloud", "--no-plot", *extra]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and words in err[0], (extra, err)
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

    def broken(images, K, conf, progress=True, cores_free=None):
        raise InputError("frame 3: the tracker's test failure")

    monkeypatch.setattr(odometry, "iter_steps", broken)
    capsys.readouterr()
    assert cli(args + ["--out", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "the tracker's test failure" in err[0]
    assert not (tmp_path / "a" / "trajectory.txt").exists()
    monkeypatch.undo()

    def endless(images, K, conf, progress=True, cores_free=None):  # a tracker that would read frames until told to stop
        import time

        while True:
            images[0]
            time.sleep(0.005)

    seen = []

    def failing_vo(self, *a, **k):
        seen.extend(t.name for t in threading.enumerate())
        raise InputError("vo: the test's failure")

    monkeypatch.setattr(odometry, "iter_steps", endless)
    monkeypatch.setattr(PosePredictor, "run_sequence", failing_vo)
    assert cli(args + ["--out", str(tmp_path / "b")]) == 2
    assert "advo-classical-tracking" in seen  # it ran beside the depth stage ...
    assert not any(t.name == "advo-classical-tracking" for t in threading.enumerate())  # ... and was stopped


def test_background_steps_are_the_trackers_own_and_stop_when_cancelled():
    """`BackgroundSteps` hands back exactly what its ``estimate`` returns for the same frames, raises the worker's
    error in the caller, and a cancelled worker ends at its next frame read."""
    import threading
    import time

    from advo.pipeline.classical.background import BackgroundSteps, CancellableFrames
    from advo.pipeline.classical.config import ClassicalVOConfig

    frames = [np.full((4, 4, 3), i, np.uint8) for i in range(6)]
    conf = ClassicalVOConfig()
    first_pixels = lambda images, K, conf, progress=True: [int(images[i][0, 0, 0]) for i in range(len(images))]
    assert BackgroundSteps(frames, np.eye(3), conf, estimate=first_pixels).steps() == [0, 1, 2, 3, 4, 5]

    def broken(images, K, conf, progress=True):
        raise ValueError("frame 2 is broken")

    with pytest.raises(ValueError, match="frame 2 is broken"):
        BackgroundSteps(frames, np.eye(3), conf, estimate=broken).steps()
    reads = []

    def endless(images, K, conf, progress=True):
        while True:
            reads.append(images[0])
            time.sleep(0.002)

    job = BackgroundSteps(frames, np.eye(3), conf, name="test-endless", estimate=endless)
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
    failed = BackgroundSteps(frames, np.eye(3), conf, estimate=broken)
    failed._thread.join()
    with pytest.raises(ValueError, match="frame 2 is broken"):
        failed.raise_if_failed()  # without waiting: the error is already there


def test_the_workers_then_reads_each_step_as_it_is_made():
    """``then`` runs in a thread of its own on the steps as the tracker yields them (the road beside the tracking, not
    after it): the tracker's second step waits here until ``then`` has read the first. Its result and its error reach
    the caller; an error in it stops the tracker."""
    import threading

    from advo.pipeline.classical.background import BackgroundSteps
    from advo.pipeline.classical.config import ClassicalVOConfig

    frames = [np.full((4, 4, 3), i, np.uint8) for i in range(4)]
    conf = ClassicalVOConfig()
    first_read = threading.Event()

    def tracker(images, K, conf, progress=True):
        yield 10
        assert first_read.wait(10), "then did not get the first step before the tracker went on"
        yield 11
        yield 12

    def then(images, steps):
        got = []
        for s in steps:
            got.append(s)
            first_read.set()
        return got

    job = BackgroundSteps(frames, np.eye(3), conf, estimate=tracker, then=then)
    assert job.steps() == [10, 11, 12] and job.then_result == [10, 11, 12]
    reads = []

    def long_tracker(images, K, conf, progress=True):
        import time

        for i in range(2_000):
            reads.append(images[i % 4])  # a stopped worker raises at its next frame read
            time.sleep(0.001)
            yield i

    def broken(images, steps):
        next(steps)
        raise ValueError("the road's test failure")

    with pytest.raises(ValueError, match="the road's test failure"):
        BackgroundSteps(frames, np.eye(3), conf, estimate=long_tracker, then=broken).steps()
    assert len(reads) < 2_000


class _Recorded:
    """A lazy list of ``n`` items ``make(i)`` that records in ``reads`` each index read."""

    def __init__(self, n: int, make):
        self.n, self.make, self.reads = n, make, []

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i):
        self.reads.append(i)
        return self.make(i)


def test_recent_frames_decode_each_frame_once_while_it_is_kept():
    """`RecentFrames`: frame i read again while among the last ``keep`` read comes from memory (the same read-only
    array), else is read again; readers in several threads get the frames the list itself holds."""
    from concurrent.futures import ThreadPoolExecutor

    from advo.pipeline.classical.background import RecentFrames

    frames = _Recorded(10, lambda i: np.full((2, 2, 3), i, np.uint8))
    reads = frames.reads
    recent = RecentFrames(frames, keep=3)
    assert len(recent) == 10
    a = recent[0]
    assert recent[0] is a and not a.flags.writeable and reads == [0]
    for i in (1, 2, 3):
        recent[i]
    assert recent[3] is recent[3] and reads == [0, 1, 2, 3]
    recent[0]  # pushed out by three later frames: read again
    assert reads == [0, 1, 2, 3, 0]
    with ThreadPoolExecutor(4) as pool:
        got = list(pool.map(lambda i: int(recent[i % 10][0, 0, 0]), range(200)))
    assert got == [i % 10 for i in range(200)]


def test_the_worker_starts_only_when_every_pair_is_tracked(monkeypatch):
    """The run starts the worker thread exactly when `spans_to_track` knows, before any depth, that every pair is
    tracked: a blend on; not in the fast mode, nor with the fallback off. The road is read in the worker too exactly
    when the length blend is on (the pairs it reads)."""
    from types import SimpleNamespace

    from advo.pipeline.classical import background
    from advo.pipeline.stages import run
    from advo.pipeline.stages.run import RunConfig

    started, roads = [], []
    monkeypatch.setattr(background, "BackgroundSteps", lambda frames, K, conf, then: started.append(conf)
                        or roads.append(then is not None) or SimpleNamespace(cancel=lambda: None))
    class FiveFrames:
        calib = SimpleNamespace(K=lambda cam: np.eye(3), T_cam_cam0=lambda cam: np.eye(4))

        def __len__(self):
            return 5

    seq = FiveFrames()
    cases = [({}, True), ({"blend": 0.0}, True), ({"length_blend": 0.0}, True), ({"blend": 0.0, "length_blend": 0.0}, False)]
    for fallback, wanted in cases:
        with run._background_tracking(RunConfig(input="x", fallback=RotationFallbackConfig(**fallback)), seq, 2) as tracking:
            assert (tracking is not None) == wanted, fallback
    with run._background_tracking(RunConfig(input="x", rotation_fallback="none"), seq, 2) as tracking:
        assert tracking is None
    assert started == [RotationFallbackConfig().tracker] * 3  # the one tracker config the fallback derives
    assert roads == [True, True, False]


def test_the_road_read_in_the_worker_is_the_road_read_after_it(drive, tmp_path, monkeypatch):
    """The run reads the road in the tracker's worker thread, beside the depth net; without that pass the fallback
    reads it itself, on the same steps: the same trajectory and the same report."""
    from advo.pipeline.classical import background

    beside, summary = _run(drive, tmp_path / "beside")
    made = background.BackgroundSteps
    monkeypatch.setattr(background, "BackgroundSteps", lambda *a, then=None, **kw: made(*a, **kw))
    after, again = _run(drive, tmp_path / "after")
    np.testing.assert_array_equal(beside, after)
    keys = ("road_seen_pairs", "ground_to_depth_scale_median", "camera_height_m", "length_blended_pairs")
    assert summary["road_seen_pairs"] > 0 and {k: summary[k] for k in keys} == {k: again[k] for k in keys}


def test_the_clouds_maps_take_each_frames_factor_lazily():
    """`run.ScaledMaps`: map i times factors[i] (the disparity a depth factor 1 / f gives), read only when asked, the
    map itself where the factor is 1; counts must agree."""
    from advo.pipeline.stages.run import ScaledMaps

    maps = _Recorded(3, lambda i: np.full((2, 2), 0.1 * (i + 1), dtype=np.float32))
    reads = maps.reads
    scaled = ScaledMaps(maps, 1.0 / np.array([2.0, 1.0, 0.5]))
    assert len(scaled) == 3 and reads == []
    np.testing.assert_allclose(scaled[0], 0.05, rtol=1e-6)
    np.testing.assert_allclose(scaled[2], 0.6, rtol=1e-6)
    middle = scaled[1]
    assert middle.dtype == np.float32 and middle[0, 0] == np.float32(0.2) and reads == [0, 2, 1]
    with pytest.raises(ValueError, match="3 maps and 2 factors"):
        ScaledMaps(maps, np.ones(2))
