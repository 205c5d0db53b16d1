"""The depth trainer: Godard's schedule, checkpoints, exact resume, the dataset contract."""
import dataclasses

import pytest
import torch

from advo.depth.engine.checkpoint import load_checkpoint
from advo.depth.errors import InputError
from advo.depth.networks import DepthNetConfig
from advo.depth.train import DepthTrainConfig, make_scheduler, step_generator, train
from _stereo import ShiftedTextures


def tiny_conf(**kw):
    base = dict(model=DepthNetConfig(encoder="lite"), width=64, height=32, epochs=2, batch_size=2, num_workers=0,
                deterministic=True, device="cpu", seed=3)
    return DepthTrainConfig(**{**base, **kw})


def test_godard_schedule_halves_at_three_and_four_fifths():
    assert (DepthTrainConfig().lr, DepthTrainConfig().batch_size, DepthTrainConfig().epochs) == (1e-4, 8, 50)
    opt = torch.optim.Adam([torch.zeros(1, requires_grad=True)], lr=1e-4)
    sched = make_scheduler(opt, 10, DepthTrainConfig())
    lrs = []
    for _ in range(10):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    assert lrs == pytest.approx([1e-4] * 6 + [5e-5] * 2 + [2.5e-5] * 2)


def test_cosine_schedule_warms_up_then_anneals_to_zero():
    opt = torch.optim.Adam([torch.zeros(1, requires_grad=True)], lr=1e-4)
    sched = make_scheduler(opt, 10, DepthTrainConfig(lr_schedule="cosine", warmup_fraction=0.2))
    lrs = []
    for _ in range(10):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    # warm-up over 2 steps (1/2, 2/2), then 0.5 * (1 + cos(pi * k / 8)) for k = 0..7: cos(pi/2) = 0 at k = 4,
    # cos(7 pi / 8) = -0.92388 at k = 7
    assert lrs[:3] == pytest.approx([0.5e-4, 1e-4, 1e-4])
    assert lrs[6] == pytest.approx(0.5e-4)
    assert lrs[9] == pytest.approx(1e-4 * 0.5 * (1 - 0.9238795))
    assert all(a >= b for a, b in zip(lrs[1:], lrs[2:]))
    resumed_opt = torch.optim.Adam([torch.zeros(1, requires_grad=True)], lr=1e-4)
    resumed = make_scheduler(resumed_opt, 10, DepthTrainConfig(lr_schedule="cosine", warmup_fraction=0.2))
    resumed.load_state_dict(sched.state_dict())  # a resume rebuilds the schedule from the config, then its state
    assert resumed.get_last_lr() == sched.get_last_lr()
    with pytest.raises(InputError, match="lr_schedule"):
        DepthTrainConfig(lr_schedule="linear")


def test_augmentation_rng_is_a_function_of_seed_epoch_step_rank():
    a = torch.rand(4, generator=step_generator(0, 1, 2, 0))
    assert torch.equal(a, torch.rand(4, generator=step_generator(0, 1, 2, 0)))
    assert not torch.equal(a, torch.rand(4, generator=step_generator(0, 1, 2, 1)))


def test_interrupted_and_resumed_run_ends_with_identical_weights(tmp_path):
    data = ShiftedTextures()
    conf = tiny_conf()
    straight = train(conf, data, tmp_path / "a")

    def interrupt(epoch, record):
        if epoch == 0:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(conf, data, tmp_path / "b", on_epoch_end=interrupt)
    half = load_checkpoint(tmp_path / "b" / "checkpoints" / "last.pt", kind="depth")
    assert half["epoch"] == 1 and half["step"] == 2 and not (tmp_path / "b" / "model.pt").exists()
    assert {"model", "optimizer", "scheduler", "rng", "model_config", "input_size", "config"} <= set(half)
    resumed = train(conf, data, tmp_path / "b", resume=True)
    a, b = load_checkpoint(straight, kind="depth"), load_checkpoint(resumed, kind="depth")
    assert a["step"] == b["step"] == 4
    for key, value in a["model"].items():
        assert torch.equal(value, b["model"][key]), key
    assert [r["total"] for r in a["history"]] == [r["total"] for r in b["history"]]
    assert (tmp_path / "b" / "history.jsonl").read_text().count("\n") == 2
    # the weights moved at all (so equality is not trivial)
    assert not torch.equal(half["model"]["decoder.disp_heads.0.weight"], b["model"]["decoder.disp_heads.0.weight"])


def test_resume_refuses_another_config_and_missing_checkpoint(tmp_path):
    data = ShiftedTextures(n=2)
    train(tiny_conf(epochs=1, tensorboard=True), data, tmp_path / "run")  # TensorBoard: used if installed, else skipped
    assert (tmp_path / "run" / "model.pt").exists()
    with pytest.raises(InputError, match="another config"):
        train(tiny_conf(epochs=1, tensorboard=True, lr=1e-3), data, tmp_path / "run", resume=True)
    with pytest.raises(InputError, match="no checkpoint"):
        train(tiny_conf(), data, tmp_path / "empty", resume=True)


def test_dataset_contract_is_checked(tmp_path):
    with pytest.raises(InputError, match=r"expected a tensor of shape \(3, 64, 128\)"):
        train(tiny_conf(width=128, height=64), ShiftedTextures(n=2), tmp_path / "run")
    with pytest.raises(InputError, match="train.epochs"):
        dataclasses.replace(tiny_conf(), epochs=0)


@pytest.mark.parametrize("key", ["flip_p", "photometric_p"])
def test_an_augmentation_probability_outside_0_1_is_one_line(key):
    from advo.depth.augment import AugmentConfig

    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(InputError, match=f"augment.{key} must lie in"):
            AugmentConfig(**{key: bad})


def test_a_run_starts_from_the_weights_it_is_given_and_refuses_another_network(tmp_path):
    data = ShiftedTextures(n=2)
    first = train(tiny_conf(epochs=1), data, tmp_path / "a")
    given = load_checkpoint(first, kind="depth")["model"]
    # another seed and a rate that barely moves the weights: fresh, the run keeps its own draw; with init_weights, the given net
    fresh = load_checkpoint(train(tiny_conf(epochs=1, seed=4, lr=1e-12), data, tmp_path / "b"), kind="depth")["model"]
    tuned = train(tiny_conf(epochs=1, seed=4, lr=1e-12, init_weights=str(first)), data, tmp_path / "c")
    tuned = load_checkpoint(tuned, kind="depth")["model"]
    for key in (next(iter(given)), "decoder.disp_heads.0.weight"):  # the encoder's first weight, a head's
        assert torch.allclose(tuned[key], given[key], atol=1e-6), key
        assert not torch.allclose(fresh[key], given[key], atol=1e-3), key
    with pytest.raises(InputError, match="does not match train.model"):
        train(tiny_conf(epochs=1, model=DepthNetConfig(encoder="resnet18"), init_weights=str(first)), data, tmp_path / "d")
    with pytest.raises(InputError, match="missing.pt"):
        train(tiny_conf(epochs=1, init_weights=str(tmp_path / "missing.pt")), data, tmp_path / "e")
