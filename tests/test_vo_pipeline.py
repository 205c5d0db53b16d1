"""AD-VO from files: oracle disparity, RGB/flow inputs, `advo vo train | run` end to end, bad input."""
import json
import logging
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import yaml

import _vo_world as world
from advo.depth.engine.checkpoint import save_checkpoint
from advo.pipeline.cli import main as advo
from advo.pipeline.data.kitti import open_sequence
from advo.pipeline.sources.oracle import OracleDisparity, resize_disparity
from advo.pipeline.sources.images import FlowPairs, RGBFrames
from advo.vo.pose_io import read_kitti_poses

TINY = {"net": {"input_size": [64, 24], "feature_channels": [4, 8, 8, 8], "attention_channels": [4, 4, 4],
                "head_channels": 8, "head_hidden": 16, "head_pool": [1, 3]},
        "batch_size": 4, "optim": {"lr": 1e-3}, "cpu_threads": 1, "log_every": 1,
        "data": {"train": ["09"], "num_workers": 0}}


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    """An analytic odometry layout (not the project's renderer): 8 frames of sequence 09 at 128x48 (and
    10 frames of 08 for the DDP check)."""
    r = tmp_path_factory.mktemp("vo_world")
    poses, depth = world.write_odometry(r, "09", 8, (128, 48))
    world.write_odometry(r, "08", 10, (128, 48), seed=1)
    return r, poses, depth


@pytest.fixture
def threads():
    n = torch.get_num_threads()
    yield
    torch.set_num_threads(n)  # cpu_threads in a config is process-wide


def _config(tmp_path, variant, **extra):
    base = yaml.safe_load((Path(__file__).resolve().parents[1] / "vo" / "configs" / f"{variant}.yaml").read_text())
    conf = {**base, **TINY, **extra, "net": {**base["net"], **TINY["net"]}}
    path = tmp_path / f"{variant}.yaml"
    path.write_text(yaml.safe_dump(conf))
    return str(path)


def test_oracle_disparity_is_exact_and_resizes_with_a_sky_mask(root):
    r, _, depth = root
    full = OracleDisparity(r).sequence("09")
    assert len(full) == 8 and full.shape == (48, 128)
    d0 = full[0]
    valid = depth[0] > 0
    expected = np.where(valid, world.FX_OVER_W * world.BASELINE / np.where(valid, depth[0], 1), 0)
    np.testing.assert_allclose(d0, expected, rtol=1e-5, atol=1e-9)
    assert (d0[~valid] == 0).all() and (~valid).any()  # the sky is there and stays 0
    half = OracleDisparity(r, size=(64, 24)).sequence("09")
    assert half.shape == (24, 64)
    h0 = half[0]
    # Factor 2: each output pixel is the mean of the valid disparities of its 2x2 block, 0 if < 2 valid.
    blocks = d0.reshape(24, 2, 64, 2).transpose(0, 2, 1, 3).reshape(24, 64, 4)
    count = (blocks > 0).sum(-1)
    ref = np.where(count >= 2, blocks.sum(-1) / np.maximum(count, 1), 0)
    np.testing.assert_allclose(h0, ref, rtol=1e-5, atol=1e-7)
    # No value at the skyline below the smallest valid neighbour: nothing is mixed with the sky's 0.
    assert h0[h0 > 0].min() >= blocks[blocks > 0].min() - 1e-7
    np.testing.assert_array_equal(resize_disparity(d0, (128, 48)), d0)


def test_oracle_needs_exact_depth(tmp_path):
    import shutil

    poses, _ = world.write_odometry(tmp_path, "09", 3, (32, 16))
    shutil.rmtree(tmp_path / "sequences" / "09" / "depth_2")
    from advo.depth.errors import InputError

    with pytest.raises(InputError, match="no exact depth"):
        OracleDisparity(tmp_path).sequence("09")


def test_rgb_frames_and_farneback_flow_of_a_known_shift():
    class Shifted:
        """Frame k is a smooth random texture moved k * 2 pixels to the right."""

        name = "shift"

        def __init__(self):
            rng = np.random.default_rng(0)
            base = cv2.GaussianBlur(rng.uniform(0, 255, (60, 200)).astype(np.float32), (0, 0), 2.0)
            self.frames = [np.repeat(np.clip(base[:, 40 - 2 * k : 200 - 2 * k], 0, 255).astype(np.uint8)[..., None], 3, -1) for k in range(3)]

        def __len__(self):
            return 3

        def image(self, i, cam=2):
            return self.frames[i]

    seq = Shifted()
    rgb = RGBFrames(seq, (160, 60))
    assert rgb.shape == (60, 160) and len(rgb) == 3
    f = rgb[1]
    assert f.shape == (3, 60, 160) and f.dtype == np.float32 and 0 <= f.min() and f.max() <= 1
    np.testing.assert_allclose(f[0] * 255, seq.frames[1][..., 0], atol=1e-3)
    flow = FlowPairs(seq, (160, 60))
    for (i, j), shift in (((0, 1), 2.0), ((0, 2), 4.0), ((1, 2), 2.0)):
        m = flow.pair(i, j)
        assert m.shape == (2, 60, 160) and m.dtype == np.float32
        inner = m[:, 10:-10, 20:-20]
        assert np.median(inner[0]) * 160 == pytest.approx(shift, abs=0.15)  # dx / W back in pixels
        assert abs(np.median(inner[1]) * 160) < 0.15


def test_vo_train_resume_and_run_end_to_end(root, tmp_path, capsys, threads):
    r, poses, _ = root
    run = tmp_path / "run"
    cfg = _config(tmp_path, "ad-vo", epochs=2)
    assert advo(["vo", "train", "--config", cfg, "--oracle", str(r), "--out", str(run), "--device", "cpu", "--max-steps", "1"]) == 0
    assert capsys.readouterr().out.strip().endswith("checkpoints/last.pt")
    saved = yaml.safe_load((run / "config.yaml").read_text())  # the stage config: training settings and inputs
    assert saved["inputs"]["oracle"] == str(Path(r).resolve()) and saved["out"] == str(run)
    assert saved["train"]["net"]["attention"] is True and saved["train"]["precision"] != "auto"  # saved resolved
    # --resume takes the run's config and inputs (nothing else given) and finishes both epochs.
    assert advo(["vo", "train", "--out", str(run), "--resume", "--device", "cpu"]) == 0
    assert capsys.readouterr().out.strip() == str(run / "model.pt")
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert [x["epoch"] for x in lines if "train_loss" in x] == [1, 2]
    # Training again into the same folder without --resume is refused.
    assert advo(["vo", "train", "--config", cfg, "--oracle", str(r), "--out", str(run)]) == 2
    assert "already holds a training run" in capsys.readouterr().err

    out, att = tmp_path / "poses", tmp_path / "att"
    assert advo(["vo", "run", "--ckpt", str(run / "model.pt"), "--oracle", str(r), "--seq", "09", "--out", str(out),
                 "--attention", str(att), "--batch-size", "3", "--device", "cpu"]) == 0
    est = read_kitti_poses(out / "09.txt")
    assert est.shape == (8, 4, 4)
    np.testing.assert_allclose(est[0], np.eye(4), atol=1e-12)
    assert len((out / "09.txt").read_text().splitlines()[0].split()) == 12
    tum = np.loadtxt(out / "09_tum.txt")
    assert tum.shape == (8, 8)
    np.testing.assert_allclose(tum[:, 0], np.arange(8) * 0.1, atol=1e-6)  # times.txt
    np.testing.assert_allclose(tum[:, 1:4], est[:, :3, 3], atol=1e-9)
    stats = json.loads((out / "09_run.json").read_text())
    assert stats["frames"] == 8 and stats["fps"] > 0 and stats["attention_maps"]
    saved = yaml.safe_load((out / "vo_run_config.yaml").read_text())  # the resolved config, precision included
    assert saved["seqs"] == ["09"] and saved["batch_size"] == 3 and saved["precision"] in ("fp32", "bf16")
    assert saved["inputs"]["oracle"] == str(r) and saved["attention"] == str(att)
    assert saved["symmetric"] is False  # resolved from the checkpoint (trained without time reversal)
    pngs = sorted((att / "09").glob("*.png"))
    assert [p.name for p in pngs] == [f"{k:06d}.png" for k in range(8)]
    assert cv2.imread(str(pngs[0])).shape == (24, 64, 3)
    # The devkit side accepts the file against the ground truth of the layout.
    assert advo(["eval", "--gt", str(r / "poses" / "09.txt"), "--pred", str(out / "09.txt")]) == 0


@pytest.mark.parametrize("variant", ["rgb-vo", "flow-vo", "d-vo-noso"])
def test_each_input_kind_trains_and_runs_from_files(root, tmp_path, capsys, threads, variant):
    r, _, _ = root
    run = tmp_path / "run"
    source = ["--oracle", str(r)] if variant.startswith("d-") else ["--data", str(r)]
    assert advo(["vo", "train", "--config", _config(tmp_path, variant, epochs=1), *source, "--out", str(run), "--device", "cpu"]) == 0
    capsys.readouterr()
    assert advo(["vo", "run", "--ckpt", str(run / "model.pt"), *source, "--seq", "09", "--out", str(tmp_path / "p"), "--device", "cpu"]) == 0
    assert read_kitti_poses(tmp_path / "p" / "09.txt").shape == (8, 4, 4)
    if variant == "flow-vo":  # a flow map has one direction: reading it both ways is refused, one line
        err = _error(capsys, ["vo", "run", "--ckpt", str(run / "model.pt"), *source, "--seq", "09", "--out",
                              str(tmp_path / "m"), "--device", "cpu", "--symmetric"])
        assert "symmetric reading needs a per-frame" in err and "model.pt" in err
        assert not (tmp_path / "m").exists()


def _error(capsys, argv):
    assert advo(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("advo: error: ") and "\n" not in err, err
    return err


def test_bad_inputs_exit_2_with_one_line(root, tmp_path, capsys, threads):
    r, _, _ = root
    out = tmp_path / "out"
    # A trained AD-VO net to run with bad inputs.
    run = tmp_path / "run"
    assert advo(["vo", "train", "--config", _config(tmp_path, "ad-vo", epochs=1), "--oracle", str(r), "--out", str(run),
                 "--device", "cpu", "--max-steps", "1"]) == 0
    ckpt = str(run / "checkpoints" / "last.pt")
    assert "missing: disparity cache not found" in _error(capsys, ["vo", "run", "--ckpt", ckpt, "--cache", str(tmp_path / "missing"), "--seq", "09", "--out", str(out)])
    assert "--cache" in _error(capsys, ["vo", "run", "--ckpt", ckpt, "--seq", "09", "--out", str(out)])
    depth_ckpt = tmp_path / "depth.pt"
    save_checkpoint(depth_ckpt, {"kind": "depth", "model": {}})
    assert "'depth' checkpoint, expected 'vo'" in _error(capsys, ["vo", "run", "--ckpt", str(depth_ckpt), "--oracle", str(r), "--seq", "09", "--out", str(out)])
    (tmp_path / "junk.pt").write_text("not a checkpoint")
    assert "junk.pt" in _error(capsys, ["vo", "run", "--ckpt", str(tmp_path / "junk.pt"), "--oracle", str(r), "--seq", "09", "--out", str(out)])
    assert "no such sequence" in _error(capsys, ["vo", "run", "--ckpt", ckpt, "--oracle", str(r), "--seq", "07", "--out", str(out)])
    assert not out.exists()  # nothing written on bad input
    assert "unknown key" in _error(capsys, ["vo", "train", "--config", "ad-vo", "--set", "optim.lrr=1", "--oracle", str(r), "--out", str(tmp_path / "r2")])
    assert "shipped variant" in _error(capsys, ["vo", "train", "--config", "ad-v0", "--oracle", str(r), "--out", str(tmp_path / "r2")])
    assert "nothing to resume" in _error(capsys, ["vo", "train", "--out", str(tmp_path / "r3"), "--resume", "--oracle", str(r)])
    no_att = tmp_path / "noatt"
    assert advo(["vo", "train", "--config", _config(tmp_path, "d-vo-so", epochs=1), "--oracle", str(r), "--out", str(no_att),
                 "--device", "cpu", "--max-steps", "1"]) == 0
    capsys.readouterr()
    assert "no attention block" in _error(capsys, ["vo", "run", "--ckpt", str(no_att / "checkpoints" / "last.pt"), "--oracle", str(r),
                                                   "--seq", "09", "--out", str(out), "--attention", str(tmp_path / "a")])
    assert "--data" in _error(capsys, ["vo", "train", "--config", "rgb-vo", "--oracle", str(r), "--out", str(tmp_path / "r4")])


def test_runs_on_a_disparity_cache_written_by_advo_cache(root, tmp_path, capsys, caplog, threads):
    from test_cache_cli import tiny_checkpoint  # an untrained depth net in the depth stage's format

    r, _, _ = root
    depth = tiny_checkpoint(tmp_path / "depth.pt")
    cache, raw_cache = tmp_path / "cache", tmp_path / "raw-cache"
    for out, pp in ((cache, "--post-process"), (raw_cache, "--no-post-process")):
        assert advo(["cache", "--ckpt", str(depth), "--data", str(r), "--seqs", "09", pp,
                     "--out", str(out), "--device", "cpu", "--workers", "0"]) == 0
    run = tmp_path / "run"
    assert advo(["vo", "train", "--config", _config(tmp_path, "ad-vo", epochs=1), "--cache", str(cache), "--data", str(r),
                 "--out", str(run), "--device", "cpu"]) == 0
    capsys.readouterr()
    # The checkpoint says how its disparities were made: this cache's folder, post-processing, depth net.
    inputs = torch.load(run / "model.pt", weights_only=True)["inputs"]
    identity = json.loads(next(cache.glob("disp-*/cache.json")).read_text())
    assert inputs["kind"] == "disparity-cache" and inputs["post_process"] is True
    assert inputs["cache"] == next(cache.glob("disp-*")).name and inputs["checkpoint_sha256"] == identity["checkpoint_sha256"]
    assert inputs["depth_model"] == identity["depth_config"]["model"]
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="advo.pipeline.stages.vo_run"):
        assert advo(["vo", "run", "--ckpt", str(run / "model.pt"), "--cache", str(cache), "--seq", "09", "--out", str(tmp_path / "p"),
                     "--device", "cpu"]) == 0
    assert not [rec for rec in caplog.records if rec.name == "advo.pipeline.stages.vo_run" and rec.levelno >= logging.WARNING]  # same making: quiet
    assert read_kitti_poses(tmp_path / "p" / "09.txt").shape == (8, 4, 4)
    tum = np.loadtxt(tmp_path / "p" / "09_tum.txt")
    np.testing.assert_allclose(tum[:, 0], np.arange(8) * 0.1, atol=1e-9)  # no root given: 10 Hz
    # Disparities without Godard's post-processing: the run goes on and says what differs.
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="advo.pipeline.stages.vo_run"):
        assert advo(["vo", "run", "--ckpt", str(run / "model.pt"), "--cache", str(raw_cache), "--seq", "09",
                     "--out", str(tmp_path / "p2"), "--device", "cpu"]) == 0
    warned = [rec.getMessage() for rec in caplog.records if rec.name == "advo.pipeline.stages.vo_run" and rec.levelno == logging.WARNING]
    assert len(warned) == 1 and "trained on post-processed disparities" in warned[0] and "drop --no-post-process" in warned[0]


def test_torchrun_two_cpu_ranks_equal_one_process_with_the_global_batch(root, tmp_path, threads):
    """DDP (gloo): 2 ranks x batch 2 average their gradients = 1 process with batch 4, step for step."""
    import os
    import subprocess
    import sys

    from advo.depth.engine.checkpoint import load_checkpoint

    r, _, _ = root
    def argv(out, batch):
        cfg = _config(tmp_path, "ad-vo", epochs=2, batch_size=batch, deterministic=True, data={"train": ["08"], "num_workers": 0})
        # fp32: DDP's arithmetic, not bf16's batch-size-dependent rounding, is under test
        return ["vo", "train", "--config", cfg, "--oracle", str(r), "--out", str(out), "--device", "cpu", "--precision", "fp32"]
    assert advo(argv(tmp_path / "one", 4)) == 0  # 8 triples: 2 steps per epoch either way
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
                           "-m", "advo.pipeline.cli", *argv(tmp_path / "two", 2)], env=env, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr[-2000:]
    a = load_checkpoint(tmp_path / "one" / "model.pt", kind="vo")
    b = load_checkpoint(tmp_path / "two" / "model.pt", kind="vo")
    assert a["step"] == b["step"] == 4
    for key in a["model"]:
        torch.testing.assert_close(a["model"][key], b["model"][key], rtol=1e-4, atol=1e-6)


def test_saved_run_config_reads_both_run_layouts(tmp_path):
    """A run of this release keeps training config and inputs in one config.yaml; one of earlier releases
    kept the training config alone beside inputs.json. A resume reads either."""
    from advo.depth.engine.config import save_config
    from advo.depth.errors import InputError
    from advo.pipeline.sources.vo_inputs import VOInputs
    from advo.pipeline.stages.vo_train import VOTrainStageConfig, saved_run_config
    from advo.vo.train_config import VOTrainConfig

    train = VOTrainConfig(epochs=3, batch_size=4)
    inputs = VOInputs(oracle="/data/world", cam=3)
    new, old = tmp_path / "new", tmp_path / "old"
    save_config(VOTrainStageConfig(train=train, inputs=inputs, out=str(new)), new / "config.yaml")
    save_config(train, old / "config.yaml")
    (old / "inputs.json").write_text(json.dumps({"oracle": "/data/world", "cam": 3}))
    assert saved_run_config(new) == (train, inputs) == saved_run_config(old)
    assert saved_run_config(tmp_path / "none") is None
    (old / "inputs.json").write_text("{oops")
    with pytest.raises(InputError, match="inputs.json: not valid JSON"):
        saved_run_config(old)


def test_saved_run_config_of_a_run_with_retired_keys_resumes_at_todays_behaviour_only(tmp_path):
    """A run started while since-removed options existed saved their keys in config.yaml: off (or without
    effect: norm_statistics on a net without BatchNorm) they are dropped; on, the resume is refused."""
    from advo.depth.engine.config import save_config, to_dict
    from advo.depth.errors import InputError
    from advo.pipeline.sources.vo_inputs import VOInputs
    from advo.pipeline.stages.vo_train import VOTrainStageConfig, saved_run_config
    from advo.vo.train_config import VOTrainConfig

    train = VOTrainConfig(epochs=3, batch_size=4)
    inputs = VOInputs(oracle="/data/world")
    stage = to_dict(VOTrainStageConfig(train=train, inputs=inputs, out=str(tmp_path / "run")))
    stage["train"].update(turn_copies=0, norm_statistics="median", mirror_augment=False, mirror_axis=0.49)
    stage["train"]["net"]["input_transform"] = "none"
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "config.yaml").write_text(yaml.safe_dump(stage))
    assert saved_run_config(tmp_path / "run") == (train, inputs)
    stage["train"]["turn_copies"] = 2
    (tmp_path / "run" / "config.yaml").write_text(yaml.safe_dump(stage))
    with pytest.raises(InputError, match=r"config.yaml: train: turn_copies: 2 is an option advo no longer has \(only 0"):
        saved_run_config(tmp_path / "run")
    save_config(train, tmp_path / "legacy" / "config.yaml")  # the earlier layout, training config alone
    legacy = {**to_dict(train), "skip_pair_weight": 0.25}
    (tmp_path / "legacy" / "config.yaml").write_text(yaml.safe_dump(legacy))
    with pytest.raises(InputError, match="skip_pair_weight"):
        saved_run_config(tmp_path / "legacy")
