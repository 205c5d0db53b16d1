"""Classical monocular baseline on a rendered textured street (tests/_corridor.py): GT-range scale,
metric scale from exact depth, held motion on failed frames, camera-2 extrinsic, files and CLI."""
from __future__ import annotations

import json

import numpy as np
import pytest

import _corridor as C
from advo.pipeline.classical.config import ClassicalVOConfig
from advo.pipeline.classical.odometry import classical_vo
from advo.pipeline.classical.scale import gt_range_scale
from advo.depth.errors import InputError
from advo.vo.geometry import matrix_to_euler

K = C.intrinsics(320, 96)
N = 12
HEIGHT_M = C.HEIGHT  # the corridor's camera over its road


def _render(poses):
    frames = [C.render(T, K, ss=2) for T in poses]
    return [f[0] for f in frames], [f[1] for f in frames]


@pytest.fixture(scope="module")
def steady():
    """Constant speed (1 m/frame), gentle weaving."""
    poses = C.drive(N)
    return (poses, *_render(poses))


@pytest.fixture(scope="module")
def varying():
    """Speed 0.45..1.35 m/frame."""
    poses = C.drive(N, speed=lambda k: 0.9 + 0.45 * np.sin(0.5 * k))
    return (poses, *_render(poses))


def steps(poses):
    return np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)


def yaw_error_deg(a, b):
    return np.degrees(np.abs(matrix_to_euler(a[:, :3, :3])[:, 1] - matrix_to_euler(b[:, :3, :3])[:, 1])).max()


def test_gt_range_scale_hand_worked():
    est = np.array([[0, 0, 0], [0, 0, 1], [0, 0, 2.0]])
    gt = np.array([[0, 0, 0], [0.3, 0, 1.5], [0, 0, 4.0]])
    # bounding-box diagonals: |(0.3, 0, 4)| / |(0, 0, 2)|
    assert gt_range_scale(est, gt) == pytest.approx(np.hypot(0.3, 4.0) / 2.0)


def test_sample_depth_is_exact_on_a_plane_and_refuses_depth_edges():
    from advo.pipeline.classical.scale import sample_depth

    W, H = 64, 32
    v, u = np.mgrid[0:H, 0:W].astype(float)
    road = np.where(v > 10.5, 20.0 * 1.65 / np.maximum(v - 10.0, 1e-9), 0).astype(np.float32)  # f = 20, cy = 10
    px = np.array([[20.3, 15.7], [40.0, 25.25], [5.5, 5.0]])
    got = sample_depth(road, px, (W, H))
    np.testing.assert_allclose(got[:2], 20.0 * 1.65 / (px[:2, 1] - 10.0), rtol=1e-5)  # nearest: 3 % off
    assert got[2] == 0  # sky
    # half the map as large: same answer (pixel-centre scaling)
    half = 20.0 * 1.65 / np.maximum((np.mgrid[0:H // 2, 0:W // 2][0] + 0.5) * 2 - 0.5 - 10.0, 1e-9)
    half = np.where(half > 0, half, 0).astype(np.float32)
    np.testing.assert_allclose(sample_depth(half, px[:2], (W, H)), got[:2], rtol=1e-4)
    step = np.where(u < 30, 5.0, 20.0).astype(np.float32)  # an object's outline
    assert sample_depth(step, np.array([[29.5, 10.0]]), (W, H), max_spread=0.05)[0] == 0
    assert sample_depth(step, np.array([[29.5, 10.0]]), (W, H))[0] > 0


def test_refine_forward_recovers_a_known_motion_from_a_sideways_start():
    """Tracks (0.05 px noise) of a known turn; started from a wrong, sideways heading with extra yaw,
    the refinement (prior at the previous step's heading, here the true one) returns the true motion."""
    import cv2

    from advo.pipeline.classical.two_view import heading_angles, refine_forward
    from advo.vo.geometry import euler_to_matrix

    rng = np.random.default_rng(0)
    X = np.column_stack([rng.uniform(-8, 8, 300), rng.uniform(-2, 1.6, 300), rng.uniform(4, 40, 300)])
    R_ji = euler_to_matrix(np.array([0.002, 0.02, -0.001]))
    T_ji = np.array([0.01, -0.015, 1.0])
    T_ji /= np.linalg.norm(T_ji)
    R, t = R_ji.T, -R_ji.T @ T_ji  # frame i -> frame i+1
    proj = lambda P: (P @ K.T)[:, :2] / P[:, 2:]
    p0, p1 = proj(X), proj(X @ R.T + t) + rng.normal(0, 0.05, (300, 2))
    R_bad = euler_to_matrix(np.array([0.0, 0.05, 0.0])).T  # 2.9 deg of extra yaw
    t_bad = -R_bad @ np.array([-0.6, 0.0, 0.8])  # and a sideways heading
    R2, t2 = refine_forward(p0, p1, K, R_bad, t_bad.reshape(3, 1), huber_px=0.5, prior_deg=1.0,
                            prior_heading=heading_angles(T_ji))
    angle = np.degrees(np.linalg.norm(cv2.Rodrigues(R2 @ R.T)[0]))
    heading = -R2.T @ t2.ravel()
    assert angle < 0.01 and np.degrees(np.arccos(np.clip(heading @ T_ji, -1, 1))) < 0.1


def _swinging_turn(yaw_deg: float, swing: float, rng):
    """Exact tracks (p0, p1) of 300 points of one step that yaws ``yaw_deg`` and heads ``swing`` times that sideways
    (a camera ahead of the rear axle), with its (R_ji, T_ji)."""
    from advo.vo.geometry import euler_to_matrix

    X = np.column_stack([rng.uniform(-8, 8, 300), rng.uniform(-2, 1.6, 300), rng.uniform(4, 40, 300)])
    yaw = np.radians(yaw_deg)
    R_ji = euler_to_matrix(np.array([0.0, yaw, 0.0]))
    T_ji = np.array([np.sin(swing * yaw), 0.0, np.cos(swing * yaw)])
    R, t = R_ji.T, -R_ji.T @ T_ji  # frame i -> frame i+1
    proj = lambda P: (P @ K.T)[:, :2] / P[:, 2:]
    return proj(X), proj(X @ R.T + t), R_ji, T_ji


def test_a_coupled_heading_prior_follows_the_sideways_swing_of_a_turn():
    """Exact tracks of a turn's onset: the previous step went straight (yaw 0, heading 0), this one yaws 1.5 deg and,
    as a camera ahead of the rear axle does, heads 2 x 1.5 deg sideways. The prior at the previous heading pulls the
    heading back and the rotation-translation ambiguity turns that into extra yaw; coupled with k = 2 the prior's
    centre is the true heading, and the refinement, started from a wrong sideways motion, returns the true one."""
    import cv2

    from advo.pipeline.classical.two_view import refine_forward, yaw_angle
    from advo.vo.geometry import euler_to_matrix

    p0, p1, R_ji, T_ji = _swinging_turn(1.5, 2.0, np.random.default_rng(1))
    assert yaw_angle(R_ji) == pytest.approx(np.radians(1.5), abs=1e-9)  # a pure yaw: the rotation vector's y entry
    R_bad = euler_to_matrix(np.array([0.0, np.radians(2.5), 0.0])).T  # a degree of extra yaw
    t_bad = -R_bad @ np.array([0.1, 0.0, 0.995])  # and more sideways heading
    errors = {}
    for k in (0.0, 2.0):
        R2, _ = refine_forward(p0, p1, K, R_bad, t_bad.reshape(3, 1), huber_px=0.5, prior_deg=1.0,
                               prior_heading=(0.0, 0.0), coupling=k, prior_yaw=0.0)
        errors[k] = np.degrees(np.linalg.norm(cv2.Rodrigues(R2 @ R_ji)[0]))  # R2 = R_ji^T when right
    assert errors[2.0] < 1e-4 and errors[0.0] > 1e-2


def test_the_tracker_couples_each_step_to_the_previous_steps_yaw(monkeypatch):
    """Two steps of a swinging turn (yaw 1 then 2 deg, heading twice the yaw) through `estimate_steps` with exact
    tracks: with k = 2 the second step's prior centre, the previous heading plus 2 x the change of yaw, is its true
    heading, so both steps come back exact (a sign slip in the previous yaw would centre it at 8 deg)."""
    import dataclasses

    import advo.pipeline.classical.odometry as odometry
    from advo.pipeline.classical.two_view import yaw_angle

    rng = np.random.default_rng(2)
    pairs = [_swinging_turn(1.0, 2.0, rng), _swinging_turn(2.0, 2.0, rng)]
    monkeypatch.setattr(odometry, "tracked_pairs", lambda images, K_, conf, progress, desc:
                        [(i + 1, p0, p1, K, (320, 96), (320, 96)) for i, (p0, p1, _, _) in enumerate(pairs)])
    conf = dataclasses.replace(ClassicalVOConfig(), heading_coupling=2.0)
    steps = odometry.estimate_steps([None] * 3, K, conf, progress=False)
    for step, (_, _, R_ji, T_ji) in zip(steps, pairs):
        assert step.status == "ok"
        assert abs(yaw_angle(step.R) - yaw_angle(R_ji)) < 1e-6 and np.allclose(step.t, T_ji, atol=1e-5)
    uncoupled = odometry.estimate_steps([None] * 3, K, ClassicalVOConfig(), progress=False)
    assert abs(yaw_angle(uncoupled[0].R) - yaw_angle(pairs[0][2])) > 1e-4  # the previous heading's pull


def test_gt_scale_trajectory_error_is_small(steady):
    poses, images, _ = steady
    est, stats = classical_vo(images, K, ClassicalVOConfig(scale="gt"), gt_poses=poses, progress=False)
    assert est.shape == (N, 4, 4) and stats["failed"] == 0 and stats["ok"] == N - 1
    np.testing.assert_allclose(est[0], np.eye(4), atol=1e-12)
    path = steps(poses).sum()
    assert np.linalg.norm(est[:, :3, 3] - poses[:, :3, 3], axis=1).max() < 0.02 * path
    assert yaw_error_deg(est, poses) < 0.5
    # the factor undoes unit steps: 1 m per frame here
    assert stats["scale_factor"] == pytest.approx(1.0, rel=0.02)


def test_disparity_scale_from_exact_depth_recovers_metric_steps(varying):
    poses, images, depths = varying
    conf = ClassicalVOConfig(scale="disparity", oracle=True)
    est, stats = classical_vo(images, K, conf, depths=depths, progress=False)  # no ground truth given
    assert stats["failed"] == 0 and stats["scale_held"] == 0
    ratio = steps(est) / steps(poses)
    assert abs(ratio.sum() / len(ratio) - 1) < 0.03 and np.abs(ratio - 1).max() < 0.08
    assert yaw_error_deg(est, poses) < 0.5
    # the GT-range factor cannot follow the speed changes: its steps are all equal
    est_gt, _ = classical_vo(images, K, ClassicalVOConfig(scale="gt"), gt_poses=poses, progress=False)
    assert np.abs(steps(est_gt) / steps(poses) - 1).max() > 0.3


def test_synthetic_world_gt_and_exact_depth_scale(tmp_path_factory):
    """12 rendered frames of the synthetic world along KITTI 04 (camera 2, real trajectory)."""
    from _synth_short import synth_short

    from advo.pipeline.data.kitti import open_sequence

    s = open_sequence(synth_short(tmp_path_factory), "04")
    images, depths = [s.image(i) for i in range(len(s))], [s.depth(i) for i in range(len(s))]
    K2, T = s.calib.K(2), s.calib.T_cam_cam0(2)
    est, stats = classical_vo(images, K2, ClassicalVOConfig(scale="gt"), T_cam_cam0=T, gt_poses=s.poses, progress=False)
    assert stats["failed"] == 0
    assert np.linalg.norm(est[:, :3, 3] - s.poses[:, :3, 3], axis=1).max() < 0.03 * steps(s.poses).sum()
    assert yaw_error_deg(est, s.poses) < 0.5
    est, stats = classical_vo(images, K2, ClassicalVOConfig(scale="disparity", oracle=True), T_cam_cam0=T, depths=depths,
                              progress=False)
    ratio = steps(est) / steps(s.poses)
    assert stats["scale_held"] == 0 and abs(ratio.mean() - 1) < 0.04


def test_ground_scale_from_the_road_recovers_metric_steps(steady):
    """The corridor's road lies 1.65 m below the camera: with that height and no ground truth or depth, each step's
    length comes from the road plane (the corridor's fine texture aliases at 320x96, so a few per cent per pair: the
    root mean square over the pairs, as a lone pair's error moves with the tracker's settings)."""
    import dataclasses

    poses, images, _ = steady
    conf = ClassicalVOConfig(scale="ground")
    conf = dataclasses.replace(conf, ground=dataclasses.replace(conf.ground, camera_height=HEIGHT_M, window=1))
    est, stats = classical_vo(images, K, conf, progress=False)
    ratio = steps(est) / steps(poses)
    assert stats["road_seen"] == N - 1 and stats["camera_height_m"] == HEIGHT_M
    assert abs(ratio.mean() - 1) < 0.05 and np.sqrt(np.mean((ratio - 1) ** 2)) < 0.05 and np.abs(ratio - 1).max() < 0.12
    # twice the height, twice the steps
    double = dataclasses.replace(conf, ground=dataclasses.replace(conf.ground, camera_height=2 * HEIGHT_M))
    np.testing.assert_allclose(steps(classical_vo(images, K, double, progress=False)[0]), 2 * steps(est), rtol=1e-9)
    with pytest.raises(InputError, match="camera's height"):  # the pure core is given no height
        classical_vo(images[:3], K, ClassicalVOConfig(scale="ground"), progress=False)


def test_failed_and_static_frames_keep_one_row_per_frame(steady):
    poses, images, depths = steady
    blank = np.full_like(images[0], 128)  # nothing to track: the pair into and out of it fails
    imgs = images[:5] + [blank] + images[5:8] + [images[7]]  # and a repeated frame: standing still
    est, stats = classical_vo(imgs, K, ClassicalVOConfig(scale="gt"), gt_poses=poses[:10], progress=False)
    assert est.shape == (10, 4, 4)
    assert stats["failed"] >= 1 and stats["static"] == 1
    rel = np.linalg.inv(est[:-1]) @ est[1:]
    np.testing.assert_allclose(rel[4], rel[3], atol=1e-9)  # frame 4 -> blank: the last motion, held
    np.testing.assert_allclose(rel[-1], np.eye(4), atol=1e-12)  # the repeated frame: no motion


def test_camera_two_motion_becomes_camera_zero_poses(steady):
    poses, _, _ = steady
    T_c2c0 = np.eye(4)
    T_c2c0[0, 3] = 0.06
    images = [C.render(T @ np.linalg.inv(T_c2c0), K, ss=2)[0] for T in poses[:6]]
    est, _ = classical_vo(images, K, ClassicalVOConfig(scale="gt"), T_cam_cam0=T_c2c0, gt_poses=poses[:6], progress=False)
    assert np.linalg.norm(est[:, :3, 3] - poses[:6, :3, 3], axis=1).max() < 0.1
    np.testing.assert_allclose(est[0], np.eye(4), atol=1e-12)


@pytest.mark.parametrize(
    "conf, kw, message",
    [
        (ClassicalVOConfig(scale="gt"), {}, "needs ground-truth poses"),
        (ClassicalVOConfig(scale="disparity"), {}, "exactly one of --cache DIR or --oracle"),
        (ClassicalVOConfig(scale="disparity", oracle=True), {}, "one depth map per frame"),
        (ClassicalVOConfig(scale="metric"), {}, "scale must be"),
        (ClassicalVOConfig(scale="gt"), dict(gt_poses=np.tile(np.eye(4), (3, 1, 1))), "3 poses for 4 frames"),
    ],
)
def test_bad_inputs_are_one_line_input_errors(steady, conf, kw, message):
    _, images, _ = steady
    with pytest.raises(InputError, match=message) as info:
        classical_vo(images[:4], K, conf, progress=False, **kw)
    assert "\n" not in str(info.value)


# ------------------------------------------------------------------------------ files and the CLI
def write_sequence(root, poses, images, depths=None, gt=True):
    """KITTI odometry layout: image_2 rendered at camera-2 poses, calib.txt as KITTI (P2 = +6 cm)."""
    import cv2

    from advo.vo.pose_io import write_kitti_poses

    seq = root / "sequences" / "00"
    (seq / "image_2").mkdir(parents=True)
    for i, img in enumerate(images):
        cv2.imwrite(str(seq / "image_2" / f"{i:06d}.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    if depths is not None:
        (seq / "depth_2").mkdir()
        for i, d in enumerate(depths):
            cv2.imwrite(str(seq / "depth_2" / f"{i:06d}.png"), np.clip(np.round(d * 256), 0, 65535).astype(np.uint16))
    lines = []
    for c, tx in enumerate((0.0, -0.54, 0.06, -0.48)):
        P = np.hstack([K, np.zeros((3, 1))])
        P[0, 3] = K[0, 0] * tx
        lines.append(f"P{c}: " + " ".join(f"{v:.12e}" for v in P.ravel()))
    (seq / "calib.txt").write_text("\n".join(lines) + "\n")
    (seq / "times.txt").write_text("".join(f"{0.1 * i:.6e}\n" for i in range(len(images))))
    if gt:
        write_kitti_poses(root / "poses" / "00.txt", poses)
    return root


def advo(*args):
    from advo.pipeline.cli import main

    return main(["-q", *args])


def test_cli_writes_kitti_and_tum_one_row_per_frame(tmp_path, varying, capsys):
    from advo.vo.pose_io import read_kitti_poses

    poses, images, depths = varying
    # camera-2 images of the camera-0 poses (render moves 6 cm right); depth of camera 2
    T_c2c0 = np.eye(4)
    T_c2c0[0, 3] = 0.06
    frames = [C.render(T @ np.linalg.inv(T_c2c0), K, ss=2) for T in poses[:8]]
    data = write_sequence(tmp_path / "kitti", poses[:8], [f[0] for f in frames], [f[1] for f in frames])
    out = tmp_path / "out"
    assert advo("baseline", "--data", str(data), "--seq", "00", "--out", str(out), "--scale", "disparity", "--oracle") == 0
    assert capsys.readouterr().out.strip() == str(out / "00.txt")
    est = read_kitti_poses(out / "00.txt")
    assert est.shape == (8, 4, 4)
    assert np.abs(steps(est) / steps(poses[:8]) - 1).max() < 0.08
    tum = np.loadtxt(out / "00_tum.txt")
    assert tum.shape == (8, 8)
    np.testing.assert_allclose(tum[:, 1:4], est[:, :3, 3], atol=1e-9)
    assert json.loads((out / "00_baseline.json").read_text())["frames"] == 8
    assert (out / "00_baseline.yaml").is_file()


def test_cli_cache_scale_matches_the_same_depth_in_memory(tmp_path, steady):
    """--cache converts disparity (fraction of width) to metres with fx/W and the calibration's baseline."""
    from advo.pipeline.cache import CacheConfig
    from advo.pipeline.cache import main as fill_cache
    from advo.vo.pose_io import read_kitti_poses

    poses, images, _ = steady
    data = write_sequence(tmp_path / "kitti", poses[:6], images[:6])

    class Constant:  # stand-in depth network: 0.05 of the width everywhere
        input_size, post_process = (64, 32), False

        def predict(self, x):
            return x.new_full((x.shape[0], 1, 32, 64), 0.05)

    (tmp_path / "fake.pt").write_bytes(b"fake")
    cache = fill_cache(CacheConfig(ckpt=str(tmp_path / "fake.pt"), data=str(data), out=str(tmp_path / "cache"),
                                   workers=0, batch_size=3), predictor=Constant())
    assert advo("baseline", "--data", str(data), "--seq", "00", "--out", str(tmp_path / "o"), "--scale", "disparity",
                "--cache", str(cache)) == 0
    depth = np.full((32, 64), (K[0, 0] / 320) * 0.54 / float(np.float16(0.05)), np.float32)  # the cache is float16
    T_c2c0 = np.eye(4)
    T_c2c0[0, 3] = 0.06
    want, _ = classical_vo(images[:6], K, ClassicalVOConfig(scale="disparity", oracle=True), T_cam_cam0=T_c2c0,
                           depths=[depth] * 6, progress=False)
    np.testing.assert_allclose(read_kitti_poses(tmp_path / "o" / "00.txt"), want, atol=1e-6)


@pytest.mark.parametrize(
    "extra, gt, message",
    [
        (["--scale", "disparity"], True, "exactly one of --cache DIR or --oracle"),
        (["--scale", "gt"], False, "no ground-truth poses"),
        (["--scale", "disparity", "--oracle"], True, "no exact depth"),
        (["--scale", "gt", "--oracle"], True, "only apply to --scale disparity"),
        (["--scale", "ground", "--oracle"], True, "only apply to --scale disparity"),
    ],
)
def test_cli_bad_inputs_exit_2_with_one_line(tmp_path, steady, capsys, extra, gt, message):
    poses, images, _ = steady
    data = write_sequence(tmp_path / "kitti", poses[:3], images[:3], gt=gt)
    assert advo("baseline", "--data", str(data), "--seq", "00", "--out", str(tmp_path / "out"), *extra) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("advo: error:") and message in err and "\n" not in err
    assert not (tmp_path / "out").exists()


def test_cli_ground_scale_records_the_camera_height_and_its_source(tmp_path, steady, capsys):
    import yaml

    poses, images, _ = steady
    data = write_sequence(tmp_path / "kitti", poses[:5], images[:5])
    seq_dir = data / "sequences" / "00"
    out = tmp_path / "out"
    for extra, height, source in ((["--camera-height", "1.7"], 1.7, "--camera-height"),
                                  ([], 1.65, "KITTI rig default")):
        assert advo("baseline", "--data", str(data), "--seq", "00", "--out", str(out), "--scale", "ground", *extra) == 0
        saved = yaml.safe_load((out / "00_baseline.yaml").read_text())["ground"]
        counts = json.loads((out / "00_baseline.json").read_text())
        assert (saved["camera_height"], saved["camera_height_source"]) == (height, source)
        assert (counts["camera_height_m"], counts["camera_height_source"]) == (height, source)
    (seq_dir / "synth_config.yaml").write_text("seed: 0\ncamera_height_m: 1.8\n")  # the synthetic world's own
    assert advo("baseline", "--data", str(data), "--seq", "00", "--out", str(out), "--scale", "ground") == 0
    saved = yaml.safe_load((out / "00_baseline.yaml").read_text())["ground"]
    assert saved["camera_height"] == 1.8 and saved["camera_height_source"].endswith("synth_config.yaml camera_height_m")
    capsys.readouterr()
    (seq_dir / "synth_config.yaml").write_text("camera_height_m: -1\n")
    assert advo("baseline", "--data", str(data), "--seq", "00", "--out", str(tmp_path / "o2"), "--scale", "ground") == 2
    err = capsys.readouterr().err.strip()
    assert "synth_config.yaml" in err and "camera height" in err and "\n" not in err


@pytest.mark.parametrize("bad", ["0", "-1.65", "nan", "inf"])
def test_cli_bad_camera_height_is_a_usage_error(tmp_path, steady, capsys, bad):
    poses, images, _ = steady
    data = write_sequence(tmp_path / "kitti", poses[:3], images[:3])
    out = tmp_path / "out"
    assert advo("baseline", "--data", str(data), "--seq", "00", "--out", str(out), "--scale", "ground",
                f"--camera-height={bad}") == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("advo: error:") and "camera height" in err and "\n" not in err
    assert not out.exists()


def test_help_is_instant_and_has_examples(capsys):
    import subprocess
    import sys

    code = ("import sys, advo.pipeline.commands.baseline_cmd, advo.pipeline.commands.export_ply_cmd\n"
            "heavy = [m for m in ('cv2', 'open3d', 'torch', 'numpy') if m in sys.modules]\n"
            "print(','.join(heavy))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == ""
    for name in ("baseline", "export-ply"):
        with pytest.raises(SystemExit):
            advo(name, "--help")
        assert "example" in capsys.readouterr().out
