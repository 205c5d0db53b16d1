"""`advo run` / `advo demo` end to end, on each input kind, with tiny untrained networks.

The networks are untrained, so these tests check plumbing and contracts (files, formats, shapes,
errors), not accuracy; accuracy lives in the benchmarks (BENCHMARKS.md).
"""
from __future__ import annotations

import json
import logging
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import yaml

from _ckpts import depth_checkpoint, vo_checkpoint
from advo.depth.engine.checkpoint import save_checkpoint
from advo.pipeline.cli import main as cli
from advo.vo.network import VONetConfig
from advo.vo.pose_io import read_kitti_poses

SIZE = (64, 32)


@pytest.fixture(scope="module")
def ckpts(tmp_path_factory):
    d = tmp_path_factory.mktemp("ckpts")
    depth = depth_checkpoint(d / "depth.pt", SIZE)
    vo = vo_checkpoint(d / "vo.pt", VONetConfig(input="disparity", attention=True, input_size=SIZE))
    return depth, vo


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """A short synthetic drive in KITTI's odometry layout (with ground truth)."""
    root = tmp_path_factory.mktemp("world")
    assert cli(["synth", "--out", str(root), "--seq", "00", "--procedural", "--frames", "8", "--size", "96x32", "--seed", "5"]) == 0
    return root


def _run(ckpts, *args) -> int:
    depth, vo = ckpts
    return cli(["run", "--depth-ckpt", str(depth), "--vo-ckpt", str(vo), "--set", "cloud.stride=2", *args])


def _check_outputs(out: Path, frames: int, with_metrics: bool) -> None:
    import open3d as o3d

    poses = read_kitti_poses(out / "trajectory.txt")
    assert poses.shape == (frames, 4, 4)
    np.testing.assert_allclose(poses[0], np.eye(4), atol=1e-12)  # Eq. 3 starts at the identity
    tum = np.loadtxt(out / "trajectory_tum.txt")
    assert tum.shape == (frames, 8)
    np.testing.assert_allclose(tum[:, 1:4], poses[:, :3, 3], atol=1e-6)
    assert cv2.imread(str(out / "trajectory.png")) is not None
    cloud = o3d.io.read_point_cloud(str(out / "cloud.ply"))
    assert len(cloud.points) > 0 and cloud.has_colors()
    picture = cv2.imread(str(out / "cloud.png"))
    assert picture is not None and picture.shape == (700, 1600, 3)
    assert (out / "metrics.json").exists() == with_metrics
    assert (out / "run_config.yaml").is_file()


def test_run_on_a_kitti_odometry_sequence_writes_every_output(ckpts, world, tmp_path):
    out = tmp_path / "run"
    assert _run(ckpts, "--input", str(world), "--seq", "00", "--out", str(out)) == 0
    _check_outputs(out, 8, with_metrics=True)
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics) == {"sequences", "avg", "std"}
    assert set(metrics["sequences"]["00"]) == {"segments", "t_err_pct", "r_err_deg_per_m", "r_err_deg_per_100m",
                                               "ate_m", "rpe_t_m", "rpe_r_deg"}
    # The cache is reused by a second run (same checkpoint -> same cache folder, nothing recomputed).
    cache_dirs = list((out / "cache").iterdir())
    stamp = (cache_dirs[0] / "00" / "manifest.json").stat().st_mtime_ns
    assert _run(ckpts, "--input", str(world), "--seq", "00", "--out", str(out), "--no-cloud", "--no-plot") == 0
    # the rerun's outputs replace the first run's: no cloud and no pictures are left from it
    assert not {"cloud.ply", "cloud.png", "trajectory.png"} & {p.name for p in out.iterdir()}
    assert list((out / "cache").iterdir()) == cache_dirs
    assert (cache_dirs[0] / "00" / "manifest.json").stat().st_mtime_ns == stamp


def test_run_draws_the_pictures_asked_for_beside_or_without_the_cloud(ckpts, world, tmp_path):
    """The pictures are drawn in their own thread once the cloud is built (or at once without a cloud): each one
    asked for is written and listed, none that was not."""
    no_plot, no_cloud = tmp_path / "no-plot", tmp_path / "no-cloud"
    assert _run(ckpts, "--input", str(world), "--seq", "00", "--out", str(no_plot), "--no-plot") == 0
    assert (no_plot / "cloud.ply").is_file() and not list(no_plot.glob("*.png"))
    assert _run(ckpts, "--input", str(world), "--seq", "00", "--out", str(no_cloud), "--no-cloud") == 0
    assert cv2.imread(str(no_cloud / "trajectory.png")) is not None
    assert not (no_cloud / "cloud.png").exists() and not (no_cloud / "cloud.ply").exists()
    for out in (no_plot, no_cloud):
        listed = {Path(p).name for p in json.loads((out / "summary.json").read_text())["outputs"]}
        assert listed == {p.name for p in out.iterdir() if p.is_file() and p.name not in ("summary.json", "run_config.yaml")}


def test_run_records_the_resolved_precision_and_fp32_gets_its_own_cache(ckpts, world, tmp_path):
    from advo.depth.engine.precision import resolve_precision

    out = tmp_path / "run"
    auto = resolve_precision("auto", "cpu", inference=True).name  # the depth net's (conftest: no int8 in-process)
    assert _run(ckpts, "--input", str(world), "--seq", "00", "--out", str(out), "--no-cloud") == 0
    assert json.loads((out / "summary.json").read_text())["precision"] == auto
    assert f"precision: {auto}" in (out / "run_config.yaml").read_text()
    # a net trained without time reversal reads pairs forwards unless told; the choice is saved resolved
    assert yaml.safe_load((out / "run_config.yaml").read_text())["vo_symmetric"] is False
    forwards = read_kitti_poses(out / "trajectory.txt")
    assert _run(ckpts, "--input", str(world), "--seq", "00", "--out", str(out), "--no-cloud", "--set", "vo_symmetric=true") == 0
    assert yaml.safe_load((out / "run_config.yaml").read_text())["vo_symmetric"] is True
    assert np.abs(read_kitti_poses(out / "trajectory.txt") - forwards).max() > 1e-6
    assert _run(ckpts, "--input", str(world), "--seq", "00", "--out", str(out), "--no-cloud", "--precision", "fp32") == 0
    assert json.loads((out / "summary.json").read_text())["precision"] == "fp32"
    names = sorted(p.name.rsplit("-", 1)[1] for p in (out / "cache").iterdir())
    assert names == sorted({auto, "fp32"})


def test_run_warns_when_the_vo_net_was_trained_on_other_disparities(ckpts, world, tmp_path, caplog):
    depth, vo = ckpts
    state = torch.load(vo, weights_only=True)
    # as `advo vo train` records it from its cache (pipeline.cache.provenance): post-processed disparities
    depth_model = torch.load(depth, weights_only=True)["config"]["model"]
    state["inputs"] = {"kind": "disparity-cache", "cache": "disp-x", "checkpoint_sha256": "0" * 64, "depth_model": depth_model,
                       "post_process": True, "output_size": list(SIZE), "precision": "bf16"}
    stamped = save_checkpoint(tmp_path / "vo-pp.pt", state)
    out = tmp_path / "run"
    for extra, expected in (([], []), (["--no-post-process"], ["drop --no-post-process"])):
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="advo.pipeline.stages.run"):
            assert cli(["run", "--depth-ckpt", str(depth), "--vo-ckpt", str(stamped), "--input", str(world), "--seq", "00",
                        "--out", str(out), "--no-cloud", "--no-plot", *extra]) == 0
        warned = [r.getMessage() for r in caplog.records if r.name == "advo.pipeline.stages.run" and r.levelno == logging.WARNING]
        assert len(warned) == len(expected) and all(e in w for e, w in zip(expected, warned)), warned
        recorded = json.loads((out / "summary.json").read_text())["vo_input_mismatches"]
        assert len(recorded) == len(expected) and all(e in r for e, r in zip(expected, recorded))


def test_run_on_a_raw_drive(ckpts, tmp_path):
    root = tmp_path / "raw"
    assert cli(["synth", "--out", str(root), "--seq", "1", "--procedural", "--frames", "6", "--size", "96x32",
                "--layout", "raw"]) == 0
    drive = next(root.glob("*/*_drive_*_sync"))
    out = tmp_path / "run"
    assert _run(ckpts, "--input", str(drive), "--out", str(out)) == 0
    _check_outputs(out, 6, with_metrics=True)


def test_run_on_an_image_folder_and_a_video(ckpts, world, tmp_path):
    images = tmp_path / "images"
    images.mkdir()
    src = sorted((world / "sequences" / "00" / "image_2").glob("*.png"))
    for i, p in enumerate(src):
        shutil.copy(p, images / f"frame_{i:03d}.png")
    intrinsics = ["--intrinsics", "50", "50", "48", "16", "--baseline", "0.54"]
    out = tmp_path / "run_images"
    assert _run(ckpts, "--input", str(images), "--out", str(out), *intrinsics) == 0
    _check_outputs(out, len(src), with_metrics=False)

    video = tmp_path / "drive.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (96, 32))
    for p in src:
        writer.write(cv2.imread(str(p)))
    writer.release()
    out = tmp_path / "run_video"
    assert _run(ckpts, "--input", str(video), "--out", str(out), *intrinsics) == 0
    _check_outputs(out, len(src), with_metrics=False)
    assert len(list((out / "frames").glob("*.png"))) == len(src)


def _image_folder(world, folder: Path) -> Path:
    folder.mkdir()
    for i, p in enumerate(sorted((world / "sequences" / "00" / "image_2").glob("*.png"))):
        shutil.copy(p, folder / f"frame_{i:03d}.png")
    return folder


def _rig_ckpt(ckpts, path: Path, baseline: float) -> Path:
    """The fixture's depth net with its training rig recorded in meta, as `advo depth train` writes it."""
    state = torch.load(ckpts[0], map_location="cpu", weights_only=False)
    return save_checkpoint(path, {**state, "meta": {"baseline_m": baseline, "fx_over_width": 0.52}})


def _cloud_points(out: Path) -> np.ndarray:
    import open3d as o3d

    xyz = np.asarray(o3d.io.read_point_cloud(str(out / "cloud.ply")).points)
    return xyz[np.lexsort(xyz.T[::-1])]


def test_run_on_an_image_folder_takes_the_baseline_from_the_checkpoint(ckpts, world, tmp_path):
    images = _image_folder(world, tmp_path / "images")
    depth = _rig_ckpt(ckpts, tmp_path / "rig.pt", 0.54)
    # frame 0 only (its pose is the identity, camera 2 at camera 0), no voxel averaging: points = depth x rays
    cloud = ["--set", "cloud.stride=100", "--set", "cloud.voxel_size=0", "--set", "cloud.max_depth=1000"]
    runs = {}
    for name, extra in [("meta", []), ("flag", ["--baseline", "0.54"]), ("double", ["--baseline", "1.08"])]:
        out = tmp_path / name
        assert cli(["run", "--depth-ckpt", str(depth), "--vo-ckpt", str(ckpts[1]), "--input", str(images), "--out", str(out),
                    "--intrinsics", "50", "50", "48", "16", *cloud, *extra]) == 0
        runs[name] = (read_kitti_poses(out / "trajectory.txt"), _cloud_points(out))
    # without --baseline the checkpoint's training rig (0.54 m) is used: the same run as with --baseline 0.54
    np.testing.assert_array_equal(runs["meta"][0], runs["flag"][0])
    np.testing.assert_array_equal(runs["meta"][1], runs["flag"][1])
    # a given flag wins over the checkpoint: twice the baseline, every point twice as far from the camera
    np.testing.assert_array_equal(runs["double"][0], runs["meta"][0])  # AD-VO reads disparity, not the baseline
    assert len(runs["double"][1]) == len(runs["meta"][1]) > 100
    np.testing.assert_allclose(runs["double"][1], 2 * runs["meta"][1], rtol=1e-5, atol=1e-6)
    cache = json.loads(next((tmp_path / "meta" / "cache").glob("disp-*/images/manifest.json")).read_text())
    assert cache["training_rig"] == {"baseline_m": 0.54, "fx_over_width": 0.52}


def test_run_without_any_baseline_is_one_line(ckpts, world, tmp_path, capsys):
    images = _image_folder(world, tmp_path / "images")  # the fixture's checkpoint has an empty meta
    assert _run(ckpts, "--input", str(images), "--out", str(tmp_path / "out"), "--intrinsics", "50", "50", "48", "16") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--baseline METRES" in err[0] and "training rig" in err[0], err


def test_run_recomputes_a_cache_of_another_input(ckpts, world, tmp_path):
    images = _image_folder(world, tmp_path / "images")
    out = tmp_path / "run"
    args = ["--input", str(images), "--out", str(out), "--intrinsics", "50", "50", "48", "16", "--baseline", "0.54", "--no-cloud"]
    assert _run(ckpts, *args) == 0
    manifest = next((out / "cache").glob("disp-*/images/manifest.json"))
    before = np.load(manifest.parent / "image_2.npy").copy()
    # the same folder name and frame count, one frame replaced by another picture
    frame = images / "frame_003.png"
    cv2.imwrite(str(frame), np.full((32, 96, 3), 200, np.uint8))
    assert _run(ckpts, *args) == 0
    after = np.load(manifest.parent / "image_2.npy")
    assert not np.array_equal(after[3], before[3])  # recomputed, not the stale frame
    np.testing.assert_array_equal(after[:3], before[:3])
    fresh = tmp_path / "fresh"
    assert _run(ckpts, *args[:2], "--out", str(fresh), *args[4:]) == 0
    np.testing.assert_array_equal(np.load(next((fresh / "cache").glob("disp-*/images/image_2.npy"))), after)


def test_run_on_real_kitti_frames_uses_the_grey_left_camera(ckpts, shared_dir, tmp_path):
    """The six real frames of sequence 00 have cameras 0/1 only: run falls back to camera 0."""
    real = shared_dir / "kitti" / "real"
    out = tmp_path / "run"
    assert _run(ckpts, "--input", str(real), "--seq", "00", "--out", str(out)) == 0
    _check_outputs(out, 6, with_metrics=True)
    import yaml

    assert yaml.safe_load((out / "run_config.yaml").read_text())["cam"] == 0


@pytest.mark.parametrize("make_input, extra, message", [
    (lambda d: d / "missing", [], "no such file or directory"),
    (lambda d: (d / "empty").mkdir() or d / "empty", [], "not a KITTI odometry or raw sequence"),
    (lambda d: _one_image_folder(d), [], "needs --intrinsics"),
    (lambda d: _one_image_folder(d) / "a.png", ["--intrinsics", "1", "1", "0", "0", "--baseline", "0.5"], "1 frame(s)"),
    (lambda d: _file(d / "x.mp4", b"not a video"), ["--intrinsics", "1", "1", "0", "0", "--baseline", "0.5"],
     "cannot open video"),
])
def test_bad_inputs_exit_2_with_one_line(ckpts, tmp_path, capsys, make_input, extra, message):
    out = tmp_path / "out"
    assert _run(ckpts, "--input", str(make_input(tmp_path)), "--out", str(out), *extra) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("advo: error:") and message in err[0], err
    assert not (out / "trajectory.txt").exists()


def _file(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


def _one_image_folder(d: Path) -> Path:
    folder = d / "imgs"
    folder.mkdir()
    cv2.imwrite(str(folder / "a.png"), np.zeros((8, 8, 3), np.uint8))
    return folder


def test_run_and_demo_help_do_not_import_torch():
    code = ("import sys; from advo.pipeline.cli import main\n"
            "for sub in ('run', 'demo'):\n"
            "    try: main([sub, '--help'])\n"
            "    except SystemExit: pass\n"
            "assert 'torch' not in sys.modules and 'open3d' not in sys.modules, sorted(m for m in sys.modules if 'torch' in m)[:3]\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert "example" in result.stdout


def test_a_rerun_replaces_the_outputs_together_and_a_failed_one_keeps_them(ckpts, world, tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "mesh.ply").write_text("the user's own mesh")  # a name advo could write, but no run here wrote it
    assert _run(ckpts, "--input", str(world), "--seq", "00", "--out", str(out)) == 0
    assert {"metrics.json", "cloud.ply", "trajectory.txt"} <= {p.name for p in out.iterdir()}
    assert (out / "mesh.ply").read_text() == "the user's own mesh"
    # Another input without ground truth and without a cloud: the earlier run's metrics and cloud must go.
    frames = tmp_path / "frames"
    frames.mkdir()
    for p in sorted((world / "sequences" / "00" / "image_2").glob("*.png"))[:5]:
        (frames / p.name).write_bytes(p.read_bytes())
    assert _run(ckpts, "--input", str(frames), "--intrinsics", "90", "90", "48", "16", "--baseline", "0.54",
                "--out", str(out), "--no-cloud") == 0
    names = {p.name for p in out.iterdir()}
    assert "metrics.json" not in names and "cloud.ply" not in names and not any(n.startswith(".run.") for n in names)
    assert len(read_kitti_poses(out / "trajectory.txt")) == 5
    snapshot = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    # A rerun that fails late (a stale staging folder of a killed run is cleared on the way) changes nothing.
    (out / ".run.999999999.tmp").mkdir()
    (frames / "000004.png").write_bytes(b"truncated")
    import shutil

    shutil.rmtree(out / "cache")  # recomputed, so the damaged frame is read
    capsys.readouterr()
    assert _run(ckpts, "--input", str(frames), "--intrinsics", "90", "90", "48", "16", "--baseline", "0.54",
                "--out", str(out), "--no-cloud") == 2
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == snapshot


def test_the_runs_cache_decodes_in_a_worker_only_where_a_core_is_free(monkeypatch):
    import os

    from advo.pipeline.stages import run

    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    assert run._decode_workers() == 0
    monkeypatch.setattr(os, "cpu_count", lambda: 8)
    assert run._decode_workers() == 1
    monkeypatch.setattr(os, "cpu_count", lambda: None)
    assert run._decode_workers() == 0
