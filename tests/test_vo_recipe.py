"""AD-VO recipe options: target normalisation (statistics, the de-normalising net, training), AdamW and
the per-step warm-up + cosine schedule."""
import json

import numpy as np
import pytest
import torch
from torch.utils.data import ConcatDataset, Subset

import _vo_world as world
from advo.depth.engine.checkpoint import load_checkpoint
from advo.depth.engine.schedules import WarmupCosine
from advo.depth.errors import InputError
from advo.vo.dataset import TripleDataset, dataset_targets
from advo.vo.network import VONet, VONetConfig
from advo.vo.sources import ArraySequence
from advo.vo.targets import target_statistics
from advo.vo.train import train
from advo.vo.train_config import DataConfig, OptimConfig, VOTrainConfig

SIZE = (64, 24)
SMALL_NET = VONetConfig(input="disparity", attention=True, input_size=SIZE, feature_channels=(8, 16, 32, 32),
                        attention_channels=(8, 8, 8), head_channels=32, head_hidden=64, head_pool=(1, 3))


def _triples(n=12, seed=3):
    disparity, poses = world.sequence(n, SIZE, seed=seed)
    return TripleDataset(ArraySequence(disparity), poses, True, SIZE)


def test_target_statistics_pool_pairs_per_component_and_leave_constant_ones_unscaled():
    euler = np.array([[[0.0, 0.1, 0.0], [0.0, 0.3, 0.0]]])  # (N=1, P=2, 3): yaw 0.1 and 0.3, no roll/pitch
    trans = np.array([[[0.0, 0.0, 1.0], [0.0, 0.0, 3.0]]])
    mean, std = target_statistics(euler, trans)
    assert mean == pytest.approx((0.0, 0.2, 0.0, 0.0, 0.0, 2.0))
    assert std == pytest.approx((1.0, 0.1, 1.0, 1.0, 1.0, 1.0))  # population std; 0 -> 1


def test_dataset_targets_follow_concat_and_subset_order():
    a, b = _triples(8, seed=1), _triples(9, seed=2)
    euler, trans = dataset_targets(ConcatDataset([a, Subset(b, [4, 0])]))
    np.testing.assert_array_equal(euler, np.concatenate([a.euler, b.euler[[4, 0]]]))
    np.testing.assert_array_equal(trans, np.concatenate([a.trans, b.trans[[4, 0]]]))
    with pytest.raises(TypeError, match="list"):
        dataset_targets([1, 2])


def test_normalised_net_returns_raw_outputs_times_std_plus_mean_and_loads_old_state_dicts():
    torch.manual_seed(0)
    mean, std = (0.0, 0.01, 0.0, 0.0, 0.0, 0.9), (0.001, 0.02, 0.001, 0.05, 0.02, 0.3)
    plain = VONet(SMALL_NET).eval()
    scaled = VONet(VONetConfig(**{**SMALL_NET.__dict__, "target_mean": mean, "target_std": std})).eval()
    scaled.load_state_dict(plain.state_dict())  # strict: the statistics are config, not state
    assert set(scaled.state_dict()) == set(plain.state_dict())
    x = torch.rand(2, 3, 1, SIZE[1], SIZE[0]) * 0.1
    with torch.no_grad():
        e0, t0 = plain(x, [(0, 1), (1, 2)])
        e1, t1 = scaled(x, [(0, 1), (1, 2)])
    torch.testing.assert_close(e1, e0 * torch.tensor(std[:3]) + torch.tensor(mean[:3]))
    torch.testing.assert_close(t1, t0 * torch.tensor(std[3:]) + torch.tensor(mean[3:]))
    with pytest.raises(InputError, match="together"):
        VONetConfig(target_mean=mean)
    with pytest.raises(InputError, match="6 values"):
        VONetConfig(target_mean=mean, target_std=(1.0,) * 5 + (0.0,))


def test_training_with_normalised_targets_records_the_training_statistics(tmp_path):
    data = _triples()
    conf = VOTrainConfig(net=SMALL_NET, epochs=1, batch_size=4, normalise_targets=True, data=DataConfig(num_workers=0),
                         optim=OptimConfig(lr=1e-3), cpu_threads=1, log_every=1)
    state = load_checkpoint(train(conf, data, tmp_path / "run"), kind="vo")
    mean, std = target_statistics(data.euler, data.trans)
    assert state["net"]["target_mean"] == pytest.approx(list(mean))
    assert state["net"]["target_std"] == pytest.approx(list(std))
    assert "target_std: null" not in (tmp_path / "run" / "config.yaml").read_text()  # saved resolved


def test_cosine_schedule_moves_every_step(tmp_path):
    data = _triples()  # 10 triples, batches of 4: 3 steps per epoch
    optim = OptimConfig(lr=1e-3, schedule="cosine", warmup_fraction=0.25)
    conf = VOTrainConfig(net=SMALL_NET, epochs=2, batch_size=4, data=DataConfig(num_workers=0), optim=optim,
                         cpu_threads=1, log_every=1)
    train(conf, data, tmp_path / "run")
    lines = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    logged = [r["lr"] for r in lines if "step" in r]
    factor = WarmupCosine(int(0.25 * 6), 6)  # after step k the scheduler has stepped k times
    assert logged == pytest.approx([1e-3 * factor(k) for k in range(1, 7)], abs=1e-8)  # the log keeps 8 decimals
    # each epoch's record: the lr of its first step and the lr it leaves to the next
    epochs = [r for r in lines if "seconds" in r]
    assert [r["lr"] for r in epochs] == pytest.approx([1e-3 * factor(k) for k in (0, 3)], abs=1e-8)
    assert [r["lr_end"] for r in epochs] == pytest.approx([1e-3 * factor(k) for k in (3, 6)], abs=1e-8)
    with pytest.raises(InputError, match="schedule"):
        VOTrainConfig(optim=OptimConfig(schedule="linear"))


def test_constant_loss_is_the_loss_of_predicting_each_pair_slot_mean():
    from advo.vo.loss import pose_loss
    from advo.vo.objective import backward_targets, constant_loss

    euler = np.array([[[0.01, 0.0, 0.0], [0.03, 0.0, 0.0]], [[0.03, 0.0, 0.0], [0.05, 0.0, 0.0]]])
    trans = np.array([[[0.0, 0.0, 1.0], [0.0, 0.0, 2.0]], [[0.0, 0.0, 3.0], [0.0, 0.0, 4.0]]])
    # slot means: euler x 0.02 / 0.04, forward 2 / 3; every deviation is +-0.01 rad and +-1 m
    conf = VOTrainConfig(alpha=100.0)
    assert constant_loss(euler, trans, conf) == pytest.approx(100 * (1e-4 + 1e-4) + (1 + 1))
    rev = VOTrainConfig(alpha=100.0, time_reversal=True)
    be, bt = backward_targets(torch.tensor(euler), torch.tensor(trans))
    mean_e, mean_t = be.mean(0, keepdim=True).expand_as(be), bt.mean(0, keepdim=True).expand_as(bt)
    assert constant_loss(euler, trans, rev) == pytest.approx(float(pose_loss(mean_e, mean_t, be, bt, 100.0)[0]) / 2)


def test_a_run_that_does_not_learn_is_warned_about(tmp_path, caplog):
    """lr 1e-9: the net stays at its start (normalised outputs near 0 = the targets' mean), so from the
    second epoch its loss sits at the constant predictor's and the trainer says so."""
    data = _triples()
    conf = VOTrainConfig(net=SMALL_NET, epochs=2, batch_size=4, data=DataConfig(num_workers=0), normalise_targets=True,
                         optim=OptimConfig(lr=1e-9), cpu_threads=1)
    with caplog.at_level("WARNING", logger="advo.vo.train"):
        train(conf, data, tmp_path / "run")
    flat = [r.getMessage() for r in caplog.records if "not reading its frames" in r.getMessage()]
    assert len(flat) == 1 and flat[0].startswith("vo epoch 2:"), flat
