"""AD-VO training: a small model overfits a short rendered drive (beats constant velocity by far), exact resume,
batch order, and batched inference that matches pairwise prediction."""
import dataclasses
import json

import numpy as np
import pytest
import torch
from torch.utils.data import ConcatDataset

import _vo_world as world
from advo.depth.engine.checkpoint import load_checkpoint
from advo.depth.errors import InputError
from advo.vo.dataset import TripleDataset
from advo.vo.devkit import ate
from advo.vo.geometry import integrate_euler, matrix_to_euler, relative_poses
from advo.vo.inference import PosePredictor
from advo.vo.network import VONetConfig
from advo.vo.sources import ArraySequence
from advo.vo.train import epoch_batches, train
from advo.vo.train_config import DataConfig, OptimConfig, VOTrainConfig

from _paths import SHARED  # noqa: E402
SIZE = (64, 24)
SMALL_NET = VONetConfig(input="disparity", attention=True, input_size=SIZE, feature_channels=(8, 16, 32, 32),
                        attention_channels=(8, 8, 8), head_channels=32, head_hidden=64, head_pool=(1, 3))


@pytest.fixture
def deterministic():
    threads = torch.get_num_threads()
    yield
    # set_deterministic and cpu_threads are process-wide: leave them as found for the other tests.
    torch.use_deterministic_algorithms(False)
    torch.set_num_threads(threads)


def _conf(**kw) -> VOTrainConfig:
    base = dict(net=SMALL_NET, epochs=3, batch_size=4, optim=OptimConfig(lr=3e-3, lr_step_epochs=2, lr_gamma=0.5),
                data=DataConfig(num_workers=0), log_every=1, deterministic=True, cpu_threads=1)  # 1: no oversubscription on shared cores
    return VOTrainConfig(**{**base, **kw})


def constant_velocity(gt: np.ndarray) -> np.ndarray:
    """The best constant-motion guess: the mean frame-to-frame motion of the ground truth, repeated."""
    rel = relative_poses(gt, 1)
    n = len(rel)
    return integrate_euler(np.tile(matrix_to_euler(rel[:, :3, :3]).mean(0), (n, 1)), np.tile(rel[:, :3, 3].mean(0), (n, 1)))


@pytest.fixture(scope="module")
def rendered_drive(tmp_path_factory):
    """20 frames of the synthetic street world (`advo synth`, 128x40) along real KITTI 10 from frame 835:
    a turn with changing speed, where a constant-velocity guess is 0.57 m off (ATE)."""
    from advo.pipeline.synth import SynthConfig, main

    root = tmp_path_factory.mktemp("synth")
    main(SynthConfig(out=str(root), seq="10", trajectory=str(SHARED / "kitti" / "poses" / "10.txt"), start=835,
                     frames=20, size=(128, 40), rebase=True, workers=1))
    return root


def test_small_model_overfits_a_short_rendered_drive(rendered_drive, tmp_path, deterministic):
    from advo.pipeline.data.kitti import open_sequence
    from advo.pipeline.sources.oracle import OracleDisparity

    oracle = OracleDisparity(rendered_drive, size=SIZE).sequence("10")
    seq = ArraySequence(np.stack([oracle[i] for i in range(len(oracle))]))  # decoded once, not per step
    poses = open_sequence(rendered_drive, "10").poses
    triples = TripleDataset(seq, poses, skip_ordering=True, size=SIZE, name="10")
    # 10 passes over the 18 triples per epoch, 20 epochs: 900 steps of 4 triples; lr x0.1 for the last 5.
    # (12 epochs are not always enough: with some seeds the rotation block sits on a plateau for a while.)
    # fp32: bf16 autocast (what `auto` picks on AMX or AVX512-BF16 CPUs) rounds differently per ISA, and on an
    # AVX512-BF16 EPYC this seed sat on the constant-motion plateau for 11 of the 20 epochs; the test is about the net
    conf = _conf(epochs=20, optim=OptimConfig(lr=3e-3, lr_step_epochs=15, lr_gamma=0.1), log_every=0, precision="fp32")
    model = train(conf, ConcatDataset([triples] * 10), tmp_path / "run")
    assert model == tmp_path / "run" / "model.pt"
    est = PosePredictor.from_checkpoint(model, device="cpu").run_sequence(seq)
    gt = np.linalg.inv(poses[0]) @ poses
    net_err, cv_err = ate(gt, est), ate(gt, constant_velocity(gt))
    assert cv_err > 0.4  # the drive really turns and changes speed
    assert net_err < 0.2 * cv_err, (net_err, cv_err)
    np.testing.assert_allclose(est[0], np.eye(4), atol=1e-12)
    # What run() needs is in the checkpoint alone; model.pt carries no optimiser state.
    state = load_checkpoint(model, kind="vo")
    assert state["net"]["input"] == "disparity" and "optimizer" not in state
    log = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert log[-1]["epoch"] == 20 and log[-1]["train_loss"] < 0.1 * log[0]["train_loss"]


def _triples(n=12, skip_ordering=True):
    disparity, poses = world.sequence(n, SIZE, seed=3)
    return TripleDataset(ArraySequence(disparity), poses, skip_ordering, SIZE)


RECIPES = {
    "paper": {},
    "time-reversal": {"time_reversal": True},
    # BatchNorm's running statistics are model state that must resume exactly too
    "batch-norm": {"net": dataclasses.replace(SMALL_NET, norm="batch"), "time_reversal": True},
    # target normalisation + weight decay + a per-step warm-up/cosine schedule: the scheduler state moves every step
    "normalised-cosine": {"normalise_targets": True,
                          "optim": OptimConfig(lr=3e-3, weight_decay=1e-4, schedule="cosine", warmup_fraction=0.2)},
    # the options of vo/configs/shipped.yaml together
    "shipped": {"net": dataclasses.replace(SMALL_NET, norm="batch"), "time_reversal": True, "normalise_targets": True,
                "optim": OptimConfig(lr=1e-3, schedule="cosine")},
}


@pytest.mark.parametrize("recipe", sorted(RECIPES))
@pytest.mark.parametrize("stop_after", [5, 3])  # mid-epoch, and exactly at an epoch's end
def test_resume_equals_uninterrupted(tmp_path, deterministic, stop_after, recipe):
    data = _triples()  # 10 triples, batches of 4: 3 steps per epoch, 9 in all
    conf = _conf(**RECIPES[recipe])
    full = train(conf, data, tmp_path / "full")
    part = train(conf, data, tmp_path / "part", max_steps=stop_after)
    assert part == tmp_path / "part" / "checkpoints" / "last.pt"
    assert load_checkpoint(part, kind="vo")["step"] == stop_after
    torch.manual_seed(1234)  # disturb the global RNG: resume must restore it
    resumed = train(conf, data, tmp_path / "part", resume=True)
    a, b = load_checkpoint(full, kind="vo"), load_checkpoint(resumed, kind="vo")
    assert a["step"] == b["step"] == 9
    for key in a["model"]:
        assert torch.equal(a["model"][key], b["model"][key]), key
    last_a = load_checkpoint(tmp_path / "full" / "checkpoints" / "last.pt", kind="vo")
    last_b = load_checkpoint(tmp_path / "part" / "checkpoints" / "last.pt", kind="vo")
    assert last_a["scheduler"] == last_b["scheduler"]
    assert torch.equal(last_a["optimizer"]["state"][0]["exp_avg_sq"], last_b["optimizer"]["state"][0]["exp_avg_sq"])


def test_resume_refuses_another_config(tmp_path, deterministic):
    data = _triples()
    train(_conf(), data, tmp_path / "run", max_steps=2)
    with pytest.raises(InputError, match="alpha"):
        train(_conf(alpha=100.0), data, tmp_path / "run", resume=True)
    # More epochs is allowed (extending a run).
    train(_conf(epochs=4), data, tmp_path / "run", resume=True, max_steps=3)


def test_resume_reads_a_checkpoint_with_retired_keys_at_todays_behaviour_and_refuses_others(tmp_path, deterministic):
    """A last.pt written while since-removed options existed carries their keys: at the value of today's
    behaviour they are ignored and the resume ends where an uninterrupted run does; at another value the
    resume is refused, naming the key."""
    from advo.depth.engine.checkpoint import save_checkpoint

    data = _triples()
    conf = _conf(net=dataclasses.replace(SMALL_NET, norm="batch"))
    full = load_checkpoint(train(conf, data, tmp_path / "full"), kind="vo")
    last = train(conf, data, tmp_path / "part", max_steps=4)
    state = load_checkpoint(last, kind="vo")
    old = {"turn_copies": 0, "near_turn_copies": 0, "skip_pair_weight": 1.0, "norm_freeze_fraction": 0.0,
           "norm_statistics": "running", "mirror_augment": False, "mirror_axis": 0.5, "init": ""}
    state["config"] = {**state["config"], **old, "net": {**state["config"]["net"], "input_transform": "none", "mirror_symmetric": False}}
    state["net"] = {**state["net"], "input_transform": "none", "mirror_symmetric": False}
    save_checkpoint(last, state)
    resumed = load_checkpoint(train(conf, data, tmp_path / "part", resume=True), kind="vo")
    assert all(torch.equal(full["model"][k], resumed["model"][k]) for k in full["model"])
    assert "turn_copies" not in resumed["config"] and "input_transform" not in resumed["net"]
    for key, value in (("turn_copies", 3), ("norm_statistics", "median"), ("init", "other/model.pt")):
        train(conf, data, tmp_path / key, max_steps=2)
        state = load_checkpoint(tmp_path / key / "checkpoints" / "last.pt", kind="vo")
        save_checkpoint(tmp_path / key / "checkpoints" / "last.pt", {**state, "config": {**state["config"], key: value}})
        with pytest.raises(InputError, match=f"last.pt: config: {key}: .* no longer has"):
            train(conf, data, tmp_path / key, resume=True)


def test_training_set_must_match_skip_ordering(tmp_path):
    with pytest.raises(ValueError, match="skip_ordering=True trains 3 pairs"):
        train(_conf(), _triples(skip_ordering=False), tmp_path / "run")


def test_epoch_batches_are_seeded_permutations_and_shard_evenly():
    one = epoch_batches(10, 4, seed=0, epoch=0)
    assert [len(b) for b in one] == [4, 4, 2] and sorted(sum(one, [])) == list(range(10))
    assert one == epoch_batches(10, 4, seed=0, epoch=0) and one != epoch_batches(10, 4, seed=0, epoch=1)
    ranks = [epoch_batches(10, 2, seed=0, epoch=0, rank=r, world=2) for r in (0, 1)]
    assert [len(r) for r in ranks] == [2, 2]  # 2 full global batches of 4; the last 2 triples dropped
    flat = sum(ranks[0], []) + sum(ranks[1], [])
    assert len(set(flat)) == 8
    with pytest.raises(InputError, match="global batch"):
        epoch_batches(3, 2, seed=0, epoch=0, rank=0, world=2)


def test_batched_inference_matches_pairwise_prediction(deterministic):
    torch.manual_seed(0)
    from advo.vo.network import VONet

    predictor = PosePredictor(VONet(SMALL_NET), device="cpu")
    disparity, _ = world.sequence(7, (96, 36))  # not the net's size: frames are resized
    seq = ArraySequence(disparity)
    maps = []
    poses = {bs: predictor.run_sequence(seq, batch_size=bs, on_attention=lambda i, x, a: maps.append((i, a.shape))) for bs in (1, 3, 32)}
    for bs in (3, 32):
        np.testing.assert_allclose(poses[bs], poses[1], atol=1e-5)
    frames = torch.stack([torch.from_numpy(d)[None] for d in disparity])
    euler, trans = predictor.predict_pairs(frames[:-1], frames[1:])
    np.testing.assert_allclose(poses[1], integrate_euler(euler.double().numpy(), trans.double().numpy()), atol=1e-5)
    assert [i for i, _ in maps] == list(range(7)) * 3 and maps[0][1] == (1, 3, 8)


def test_validation_set_gives_best_checkpoint_and_val_loss(tmp_path, deterministic):
    data = _triples()
    train(_conf(epochs=2), data, tmp_path / "run", val_set=data)
    best = load_checkpoint(tmp_path / "run" / "checkpoints" / "best.pt", kind="vo")
    log = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines() if "epoch" in line]
    epochs = [x for x in log if "val_loss" in x]
    assert [x["epoch"] for x in epochs] == [1, 2]
    assert best["metrics"]["best_val_loss"] == pytest.approx(min(x["val_loss"] for x in epochs), rel=1e-6)  # log rounds


def test_a_batch_norm_net_is_validated_with_the_running_statistics_it_will_infer_with(tmp_path, deterministic):
    from advo.vo.network import build_net
    from advo.vo.train import evaluate

    data = _triples()
    conf = _conf(net=dataclasses.replace(SMALL_NET, norm="batch"), epochs=2, precision="fp32")
    train(conf, data, tmp_path / "run", val_set=data)
    best = load_checkpoint(tmp_path / "run" / "checkpoints" / "best.pt", kind="vo")
    assert int(best["model"]["features.1.num_batches_tracked"]) == 3 * best["epoch"]  # PyTorch's running statistics
    net = build_net(best["net"])
    net.load_state_dict(best["model"])
    assert evaluate(net, data, conf, torch.device("cpu"))["loss"] == pytest.approx(best["metrics"]["best_val_loss"], rel=1e-5)


def test_sequence_names_keep_kittis_two_digits():
    from advo.depth.engine.config import resolve_config

    conf = resolve_config(VOTrainConfig, None, {"data.train": [0, 7, "2011_09_26_drive_0001_sync"], "data.val": [9]})
    assert conf.data.train == ("00", "07", "2011_09_26_drive_0001_sync") and conf.data.val == ("09",)


def test_resume_drops_log_lines_written_after_the_last_checkpoint(tmp_path, deterministic):
    data = _triples()  # 3 steps per epoch, 9 in all
    conf = _conf(log_every=1)
    train(conf, data, tmp_path / "full")
    train(conf, data, tmp_path / "part", max_steps=5)
    log_path = tmp_path / "part" / "metrics.jsonl"
    # What a run killed after step 7 would have left: two step lines past the checkpoint, a cut line.
    with open(log_path, "a") as handle:
        handle.write('{"step": 6, "epoch": 1, "lr": 0.001, "loss": 9.0}\n{"step": 7, "epoch": 2, "lr": 0.001, "loss": 9.0}\n{"step": 8, "ep')
    train(conf, data, tmp_path / "part", resume=True)

    def lines(path):
        return [json.loads(line) for line in path.read_text().splitlines()]

    full, part = lines(tmp_path / "full" / "metrics.jsonl"), lines(log_path)
    assert [r.get("step") for r in part] == [r.get("step") for r in full]
    assert [r["epoch"] for r in part] == [r["epoch"] for r in full]
    for a, b in zip(full, part):
        if "step" in a:
            assert a["loss"] == pytest.approx(b["loss"], rel=1e-6)


def test_symmetric_reading_averages_forward_and_inverted_backward(deterministic):
    """A time-symmetric predictor returns (F(a, b) + F(b, a)^-1) / 2 of the plain one, pair by pair and
    along a sequence, and reads a pair backwards as nearly the inverse of reading it forwards."""
    from advo.vo.geometry import invert_motion
    from advo.vo.network import VONet

    torch.manual_seed(0)
    net = VONet(SMALL_NET)
    plain = PosePredictor(net, device="cpu", precision="fp32")
    symmetric = PosePredictor(net, device="cpu", precision="fp32", symmetric=True)
    assert not plain.symmetric and symmetric.symmetric
    assert PosePredictor(VONet(replace_net(time_symmetric=True)), device="cpu").symmetric  # from the net's config
    disparity, _ = world.sequence(6, SIZE, seed=2)
    frames = torch.stack([torch.from_numpy(d)[None] for d in disparity])
    a, b = frames[:-1], frames[1:]
    fe, ft = plain.predict_pairs(a, b)
    be, bt = plain.predict_pairs(b, a)
    ie, it = invert_motion(be.double(), bt.double())
    se, st = symmetric.predict_pairs(a, b)
    np.testing.assert_allclose(se.numpy(), ((fe.double() + ie) / 2).numpy(), atol=1e-6)
    np.testing.assert_allclose(st.numpy(), ((ft.double() + it) / 2).numpy(), atol=1e-6)
    assert (se - fe).abs().max() > 1e-4  # an untrained net does not read both ways alike
    poses = symmetric.run_sequence(ArraySequence(disparity), batch_size=4)
    np.testing.assert_allclose(poses, integrate_euler(se.double().numpy(), st.double().numpy()), atol=1e-5)
    re, rt = symmetric.predict_pairs(b, a)
    ire, irt = invert_motion(re.double(), rt.double())
    np.testing.assert_allclose(ire.numpy(), se.double().numpy(), atol=0.05 * float(se.abs().max()) + 1e-6)


def replace_net(**kw) -> VONetConfig:
    from dataclasses import replace

    return replace(SMALL_NET, **kw)


def test_time_reversal_training_marks_the_net_symmetric(tmp_path, deterministic):
    conf = _conf(time_reversal=True, normalise_targets=True, epochs=1)
    model = train(conf, _triples(), tmp_path / "run")
    state = load_checkpoint(model, kind="vo")
    assert state["net"]["time_symmetric"] and state["config"]["time_reversal"]
    # the statistics cover both directions: forward speed averages out
    assert abs(state["net"]["target_mean"][5]) < 0.05 * state["net"]["target_std"][5]
    assert PosePredictor.from_checkpoint(model, device="cpu").symmetric
    assert not PosePredictor.from_checkpoint(model, device="cpu", symmetric=False).symmetric


def test_data_workers_default_to_none_on_two_cores_and_two_beyond(monkeypatch):
    import os

    from advo.vo.train_config import DataConfig, default_workers

    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    assert default_workers() == 0 and DataConfig().num_workers == 0
    monkeypatch.setattr(os, "cpu_count", lambda: 16)
    assert default_workers() == 2 and DataConfig().num_workers == 2
    monkeypatch.setattr(os, "cpu_count", lambda: None)  # unknown: as few cores as can be
    assert DataConfig().num_workers == 0
    assert DataConfig(num_workers=3).num_workers == 3  # an explicit choice stays

