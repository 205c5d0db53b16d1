"""Stage one end to end: stereo data from the KITTI layout, overfitting an exact world, `advo depth
train | predict | eval` (incl. real KITTI frames at full resolution), ground truth, bad inputs."""
import json
import subprocess
import sys

import numpy as np
import pytest
import torch
import yaml

import _depth_world as world
from advo.depth.augment import AugmentConfig
from advo.depth.inference import DisparityPredictor
from advo.depth.metrics import evaluate_depth
from advo.depth.networks import DepthNetConfig, build_model
from advo.depth.train import DepthTrainConfig, train
from advo.pipeline.cli import main as advo
from advo.pipeline.data.stereo_pairs import StereoDataConfig, StereoPairDataset, open_sequences, rig_meta
from advo.pipeline.data.depth_gt import kitti2015_depth, project_velodyne
from advo.depth.errors import InputError
from advo.pipeline.data.calib import read_raw_calib
from advo.pipeline.data.kitti import open_sequence


@pytest.fixture(scope="module")
def world_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("depth_world")
    world.write_sequence(root, "00", frames=4)
    world.write_sequence(root, "01", frames=2, seed=5)
    return root


@pytest.fixture(scope="module")
def tiny_run(world_root, tmp_path_factory):
    """A lite model trained for a few steps through the CLI (shared by the predict/eval tests)."""
    out = tmp_path_factory.mktemp("depth_run") / "run"
    rc = advo(["-q", "depth", "train", "--data", str(world_root), "--encoder", "lite", "--size", "64", "32",
               "--epochs", "1", "--batch-size", "2", "--workers", "0", "--device", "cpu", "--out", str(out),
               "--lr-schedule", "cosine", "--full-resolution-loss"])
    assert rc == 0
    return out


def test_stereo_pairs_from_the_odometry_layout(world_root):
    sequences = open_sequences(StereoDataConfig(root=str(world_root)))
    assert [s.name for s in sequences] == ["00", "01"]
    data = StereoPairDataset(sequences, (64, 32), stride=2)
    assert len(data) == 3  # frames 0, 2 of 00 and 0 of 01
    sample = data[0]
    assert sample["left"].shape == sample["right"].shape == (3, 32, 64) and sample["left"].dtype == torch.float32
    assert 0 <= float(sample["left"].min()) and float(sample["left"].max()) <= 1
    assert not torch.equal(sample["left"], sample["right"])
    meta = rig_meta(sequences)
    assert meta["baseline_m"] == pytest.approx(0.54) and meta["fx_over_width"] == pytest.approx(world.FX_OVER_W)
    with pytest.raises(InputError, match="camera 0"):
        open_sequences(StereoDataConfig(root=str(world_root), sequences=("00",), cams=(0, 1)))
    with pytest.raises(InputError, match="no such sequence"):
        open_sequences(StereoDataConfig(root=str(world_root), sequences=("07",)))


def test_a_tiny_model_overfits_a_short_exact_sequence(world_root, tmp_path):
    data = StereoPairDataset(open_sequences(StereoDataConfig(root=str(world_root), sequences=("00",))), (64, 32))
    frames = [data[i] for i in range(len(data))]

    class Repeated(torch.utils.data.Dataset):  # 4 frames x 8 = 32 pairs per epoch, loaded once
        def __len__(self):
            return 8 * len(frames)

        def __getitem__(self, i):
            return frames[i % len(frames)]

    conf = DepthTrainConfig(model=DepthNetConfig(encoder="lite"), width=64, height=32, epochs=3, batch_size=4, lr=1e-3,
                            num_workers=0, device="cpu", deterministic=True, augment=AugmentConfig(flip_p=0, photometric_p=0))
    model = train(conf, Repeated(), tmp_path / "run")
    history = torch.load(model, weights_only=True)["history"]
    assert history[-1]["appearance"] < 0.5 * history[0]["appearance"]
    predictor = DisparityPredictor.from_checkpoint(model, device="cpu", post_process=False)
    disp = predictor.predict(torch.stack([f["left"] for f in frames]))[:, 0].numpy()
    gt = world.depth_map(64, 32)
    untrained = evaluate_depth(gt, np.full_like(gt, world.FX_OVER_W * world.BASELINE / 0.03))["abs_rel"]
    abs_rel = np.mean([evaluate_depth(gt, world.FX_OVER_W * world.BASELINE / d)["abs_rel"] for d in disp])
    assert abs_rel < 0.3 and abs_rel < 0.4 * untrained  # 0.22 here after 96 steps; 0.73 at the start


def test_predict_on_real_kitti_frames_at_full_resolution(tiny_run, shared_dir, tmp_path, capsys):
    seq_dir = shared_dir / "kitti" / "real" / "sequences" / "00"
    out = tmp_path / "pred"
    assert advo(["-q", "depth", "predict", "--ckpt", str(tiny_run / "model.pt"), "--input", str(seq_dir),
                 "--out", str(out), "--device", "cpu", "--max-frames", "2"]) == 0
    disp = np.load(out / "disparity" / "000000.npy")
    assert disp.shape == (376, 1241) and disp.dtype == np.float32  # input resolution, pixels
    assert np.isfinite(disp).all() and disp.min() > 0 and disp.max() < 0.3 * 1241
    depth = np.load(out / "depth" / "000001.npy")
    summary = json.loads((out / "summary.json").read_text())
    # grey camera 0 (the only one there); depth = fx * baseline / disparity with the training rig's baseline
    assert summary["depth"]["baseline_m"] == pytest.approx(0.54) and summary["input"].startswith("sequence 00 camera 0")
    np.testing.assert_allclose(depth * np.load(out / "disparity" / "000001.npy"), 718.856 * 0.54, rtol=1e-4)
    assert (out / "preview" / "000000.png").stat().st_size > 1000 and (out / "config.yaml").exists()


def test_predict_reads_every_input_advo_run_reads_and_one_image(tiny_run, world_root, tmp_path):
    """One resolver (`advo.pipeline.data.inputs.open_input`): one image, a folder of images with or without
    --calib, and a video (decoded into OUT/frames/); depth only where a calibration is known."""
    import shutil

    import cv2

    seq = world_root / "sequences" / "00"
    images = tmp_path / "images"
    images.mkdir()
    src = sorted((seq / "image_2").glob("*.png"))
    for i, p in enumerate(src):
        shutil.copy(p, images / f"f{i}.png")
    video = tmp_path / "drive.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (128, 64))
    for p in src:
        writer.write(cv2.imread(str(p)))
    writer.release()

    def predict(name, source, *extra):
        out = tmp_path / name
        assert advo(["-q", "depth", "predict", "--ckpt", str(tiny_run / "model.pt"), "--input", str(source), "--out", str(out),
                     "--device", "cpu", *extra]) == 0
        return out, json.loads((out / "summary.json").read_text())

    out, summary = predict("one", images / "f1.png")
    assert [p.name for p in (out / "disparity").iterdir()] == ["f1.npy"] and not (out / "depth").exists()
    assert summary["frames"] == 1 and summary["depth"] is None and summary["input"] == f"1 image(s) in {images / 'f1.png'}"
    out, summary = predict("folder", images, "--calib", str(seq / "calib.txt"))
    assert sorted(p.name for p in (out / "depth").iterdir()) == [f"f{i}.npy" for i in range(len(src))]
    assert summary["depth"]["fx_over_width"] == pytest.approx(world.FX_OVER_W)
    out, summary = predict("video", video, "--max-frames", "3")
    assert len(list((out / "frames").glob("*.png"))) == 3 and len(list((out / "disparity").iterdir())) == 3
    assert not (out / "depth").exists()


def test_eval_on_the_exact_world_reports_metrics(tiny_run, world_root, tmp_path, capsys):
    assert advo(["depth", "eval", "--ckpt", str(tiny_run / "model.pt"), "--data", str(world_root), "--sequences", "00",
                 "--device", "cpu", "--garg-crop", "--out", str(tmp_path / "ev")]) == 0
    printed = capsys.readouterr().out
    assert "abs_rel" in printed and "NOT comparable" in printed
    report = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    assert set(report["caps"]) == {"80", "50"} and report["frames"] == {"80": 4, "50": 4}
    assert report["ground_truth"] == ["synthetic"] and report["median_scaling"] is False
    assert 0 < report["caps"]["80"]["abs_rel"] and 0 <= report["caps"]["80"]["a1"] <= 1


def test_eval_stage_main_returns_the_metrics_file(tiny_run, world_root, tmp_path):
    from dataclasses import replace

    from advo.pipeline.stages.depth_eval import DepthEvalConfig, evaluate, main

    conf = DepthEvalConfig(ckpt=str(tiny_run / "model.pt"), data=str(world_root), sequences=("00",), device="cpu")
    with pytest.raises(InputError, match="no output folder"):
        main(conf)
    path = main(replace(conf, out=str(tmp_path / "ev")))
    assert path == tmp_path / "ev" / "metrics.json" and (tmp_path / "ev" / "config.yaml").is_file()
    assert json.loads(path.read_text()) == evaluate(conf)  # the report in memory is the file's


def test_cli_resume_reads_the_runs_own_config(tiny_run, capsys):
    # The saved config.yaml round-trips to the checkpoint's config; the finished run has nothing left to do.
    saved = yaml.safe_load((tiny_run / "config.yaml").read_text())
    assert saved["train"]["lr_schedule"] == "cosine" and saved["train"]["loss"]["full_resolution"] is True  # the flags
    before = torch.load(tiny_run / "model.pt", weights_only=True)["model"]
    assert advo(["-q", "depth", "train", "--out", str(tiny_run), "--resume"]) == 0
    after = torch.load(tiny_run / "model.pt", weights_only=True)["model"]
    assert all(torch.equal(before[k], after[k]) for k in before)
    assert advo(["-q", "depth", "train", "--out", str(tiny_run), "--resume", "--lr", "0.1"]) == 2
    assert "another config" in capsys.readouterr().err
    assert advo(["-q", "depth", "train", "--out", str(tiny_run), "--resume"]) == 0  # config.yaml was left alone


def test_bad_inputs_exit_2_with_one_line(tiny_run, tmp_path, capsys):
    junk = tmp_path / "junk.pt"
    junk.write_text("not a checkpoint")
    cases = [
        ["depth", "predict", "--ckpt", str(junk), "--input", str(tmp_path), "--out", str(tmp_path / "o1")],
        ["depth", "predict", "--ckpt", str(tiny_run / "model.pt"), "--input", str(tmp_path / "missing"), "--out", str(tmp_path / "o2")],
        ["depth", "eval", "--ckpt", str(tiny_run / "model.pt"), "--data", str(tmp_path / "missing")],
        ["depth", "train", "--data", str(tmp_path / "missing"), "--out", str(tmp_path / "o3")],
        ["depth", "train", "--out", str(tiny_run)],  # would overwrite a run
        ["depth", "train", "--out", str(tmp_path / "o4"), "--set", "train.nonsense=1"],
    ]
    for argv in cases:
        capsys.readouterr()
        assert advo(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith("advo: error: ") and err.count("\n") == 1, err
    assert not (tmp_path / "o1").exists() and not (tmp_path / "o2").exists()


def test_velodyne_projection_follows_godards_protocol(shared_dir):
    calib = read_raw_calib(shared_dir / "kitti" / "raw_calib" / "2011_09_26")
    P, T = calib.P[2], calib.T_cam0_velo
    # Two points on one ray of camera 2 (at ~10 m and ~20 m), and one behind the velodyne.
    K = P[:, :3]
    centre = -np.linalg.solve(K, P[:, 3])  # camera 2's centre in rectified camera-0 coordinates
    ray = np.linalg.solve(K, np.array([400.0, 250.0, 1.0]))
    to_velo = np.linalg.inv(T)
    points = np.array([(to_velo @ np.append(centre + s * ray, 1.0))[:3] for s in (10.0, 20.0)] + [[-5.0, 0.0, 0.0]])
    depth = project_velodyne(points, P, T, (375, 1242))
    cam = P @ T @ np.append(points[0], 1.0)
    u, v = int(np.round(cam[0] / cam[2]) - 1), int(np.round(cam[1] / cam[2]) - 1)
    assert (u, v) == (399, 249)  # Godard's round(x) - 1
    assert np.count_nonzero(depth) == 1
    assert depth[v, u] == pytest.approx(cam[2], rel=1e-6) and 9.9 < cam[2] < 10.1  # the nearer point wins its pixel


def test_kitti2015_disparity_png_to_depth(tmp_path):
    import cv2

    disp = np.zeros((375, 1242), np.uint16)
    disp[100, 200] = 50 * 256  # 50 px
    cv2.imwrite(str(tmp_path / "d.png"), disp)
    depth, fx_w = kitti2015_depth(tmp_path / "d.png")
    assert depth[100, 200] == pytest.approx(721.5377 * 0.54 / 50) and np.count_nonzero(depth) == 1
    assert fx_w == pytest.approx(721.5377 / 1242)


def test_ddp_on_two_cpu_processes_matches_one_process_with_the_double_batch(world_root, tmp_path):
    common = ["depth", "train", "--data", str(world_root), "--sequences", "00", "--encoder", "lite", "--size", "64", "32",
              "--epochs", "1", "--workers", "0", "--device", "cpu", "--deterministic", "--set", "train.augment.flip_p=0",
              "--set", "train.augment.photometric_p=0",
              "--precision", "fp32"]  # DDP's arithmetic, not bf16's batch-size-dependent rounding, is under test
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", "-m", "advo.pipeline.cli", "-q",
           *common, "--batch-size", "1", "--out", str(tmp_path / "ddp")]
    env = {**__import__("os").environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=240, env=env)
    assert done.returncode == 0, done.stderr[-2000:]
    assert advo(["-q", *common, "--batch-size", "2", "--out", str(tmp_path / "single")]) == 0
    a = torch.load(tmp_path / "ddp" / "model.pt", weights_only=True)
    b = torch.load(tmp_path / "single" / "model.pt", weights_only=True)
    assert a["step"] == b["step"] == 2  # 4 frames: 2 steps of 2 x 1 pairs vs 2 steps of 2 pairs
    for key, value in a["model"].items():
        torch.testing.assert_close(value, b["model"][key], rtol=1e-4, atol=1e-5, msg=key)
    torch.manual_seed(0)  # the trainer's seed: the weights both runs started from
    start = build_model(DepthNetConfig(encoder="lite")).state_dict()
    assert not torch.allclose(start["decoder.disp_heads.0.weight"], a["model"]["decoder.disp_heads.0.weight"])


def test_synthetic_world_pairs_agree_with_the_warp_convention(tmp_path_factory):
    """The rendered world (pipeline.synth) and this stage's warp agree: its exact depth, turned into
    disparity, reconstructs the left view from the right one far better than any constant disparity."""
    from _synth_short import SEQ, synth_short

    from advo.depth.losses import appearance_loss
    from advo.depth.warp import reconstruct_left

    root = synth_short(tmp_path_factory)
    seq = open_sequence(root, SEQ)
    data = StereoPairDataset([seq], (320, 96), max_frames=3)
    fx_over_w = seq.calib.K(2)[0, 0] / seq.calib.image_size(2)[0]
    for i in range(len(data)):
        depth = seq.depth(i, 2)
        assert depth.shape == (96, 320)
        disp = np.where(depth > 0, fx_over_w * seq.calib.baseline(2, 3) / np.maximum(depth, 1e-3), 0.0)  # sky: 0
        left, right = data[i]["left"][None], data[i]["right"][None]
        exact = float(appearance_loss(reconstruct_left(right, torch.from_numpy(disp).float()[None, None]), left))
        for constant in (0.0, 0.01, 0.03):
            assert exact < 0.5 * float(appearance_loss(reconstruct_left(right, torch.full((1, 1, 96, 320), constant)), left))


def _write_png(path, rgb):
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), rgb)


def test_eval_against_velodyne_scans_of_a_raw_drive(tiny_run, shared_dir, tmp_path):
    import shutil

    date = tmp_path / "raw" / "2011_09_26"
    drive = date / "2011_09_26_drive_0001_sync"
    for name in ("calib_cam_to_cam.txt", "calib_velo_to_cam.txt", "calib_imu_to_velo.txt"):
        date.mkdir(parents=True, exist_ok=True)
        shutil.copy(shared_dir / "kitti" / "raw_calib" / "2011_09_26" / name, date / name)
    rng = np.random.default_rng(0)
    _write_png(drive / "image_02" / "data" / "0000000000.png", rng.integers(0, 255, (375, 1242, 3), dtype=np.uint8))
    # a wall of velodyne points 12 m ahead
    ys, zs = np.meshgrid(np.linspace(-4, 4, 40), np.linspace(-1.5, 1.0, 12))
    scan = np.stack([np.full(ys.size, 12.0), ys.ravel(), zs.ravel(), np.ones(ys.size)], 1).astype(np.float32)
    (drive / "velodyne_points" / "data").mkdir(parents=True)
    scan.tofile(drive / "velodyne_points" / "data" / "0000000000.bin")
    out = tmp_path / "ev"
    assert advo(["-q", "depth", "eval", "--ckpt", str(tiny_run / "model.pt"), "--data", str(tmp_path / "raw"),
                 "--sequences", "2011_09_26_drive_0001_sync", "--device", "cpu", "--out", str(out)]) == 0
    report = json.loads((out / "metrics.json").read_text())
    assert report["ground_truth"] == ["velodyne"] and report["frames"]["80"] == 1
    assert np.isfinite(list(report["caps"]["80"].values())).all()


def test_eval_against_kitti2015_disparities(tiny_run, tmp_path):
    import cv2

    base = tmp_path / "data_scene_flow" / "training"
    _write_png(base / "image_2" / "000000_10.png", np.full((375, 1242, 3), 128, np.uint8))
    disp = np.zeros((375, 1242), np.uint16)
    disp[200:300, 100:1100] = 30 * 256  # 30 px = 13 m
    (base / "disp_occ_0").mkdir(parents=True)
    cv2.imwrite(str(base / "disp_occ_0" / "000000_10.png"), disp)
    out = tmp_path / "ev"
    assert advo(["-q", "depth", "eval", "--ckpt", str(tiny_run / "model.pt"), "--data", str(tmp_path / "data_scene_flow"),
                 "--device", "cpu", "--median-scaling", "--out", str(out)]) == 0
    report = json.loads((out / "metrics.json").read_text())
    assert report["ground_truth"] == ["kitti2015"] and report["median_scaling"] is True
    assert 0 <= report["caps"]["80"]["abs_rel"] < 1 and report["frames"] == {"80": 1, "50": 1}
