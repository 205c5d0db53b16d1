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
from advo.vo.train import DataConfig, OptimConfig, VOTrainConfig, epoch_batches, train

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
    # target normalisation + AdamW + a per-step warm-up/cosine schedule: the scheduler state moves every step
    "time-reversal": {"time_reversal": True},
    # BatchNorm's running statistics are model state that must resume exactly too
    "batch-norm": {"net": dataclasses.replace(SMALL_NET, norm="batch"), "time_reversal": True},
    # the statistics freeze from step 6 of 9: a resume at step 3 or 5 must freeze at the same step
    "batch-norm-frozen": {"net": dataclasses.replace(SMALL_NET, norm="batch"), "norm_freeze_fraction": 1 / 3},
    # the draws of which triples are flipped must repeat after a resume
    "mirror-augment": {"mirror_augment": True, "time_reversal": True},
    "normalised-cosine": {"normalise_targets": True,
                          "optim": OptimConfig(lr=3e-3, optimizer="adamw", weight_decay=1e-4, schedule="cosine", warmup_fraction=0.2)},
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


def test_norm_freeze_keeps_the_running_statistics_of_its_step_and_trains_on(tmp_path, deterministic):
    data = _triples()  # 3 steps per epoch, 9 in all; a fraction of 1/3 freezes from step 6
    conf = _conf(net=dataclasses.replace(SMALL_NET, norm="batch"), norm_freeze_fraction=1 / 3, norm_statistics="running")
    at_freeze = load_checkpoint(train(conf, data, tmp_path / "run", max_steps=6), kind="vo")["model"]
    final = load_checkpoint(train(conf, data, tmp_path / "run", resume=True), kind="vo")["model"]
    stats = [k for k in final if k.endswith(("running_mean", "running_var", "num_batches_tracked"))]
    assert stats and all(torch.equal(at_freeze[k], final[k]) for k in stats)
    assert int(final["features.1.num_batches_tracked"]) == 6
    # the weights (BatchNorm's affine ones included) still learned in the frozen steps
    assert not torch.equal(at_freeze["features.0.weight"], final["features.0.weight"])
    assert not torch.equal(at_freeze["features.1.weight"], final["features.1.weight"])
    # unfrozen, the statistics keep moving to the end
    free = load_checkpoint(train(_conf(net=conf.net, norm_statistics="running"), data, tmp_path / "free"), kind="vo")["model"]
    assert int(free["features.1.num_batches_tracked"]) == 9
    # median statistics: settled when the freeze begins (after step 6), then frozen with the weights training on
    median = load_checkpoint(train(dataclasses.replace(conf, norm_statistics="median"), data, tmp_path / "median"), kind="vo")["model"]
    assert not torch.equal(median["features.1.running_var"], final["features.1.running_var"])
    assert int(median["features.1.num_batches_tracked"]) == 6


def test_median_statistics_are_settled_on_the_final_weights_from_training_batches(tmp_path, deterministic):
    from torch.utils.data import default_collate

    from advo.vo.bn_statistics import set_median_statistics
    from advo.vo.network import build_net
    from advo.vo.train import MEDIAN_BATCHES, model_pairs

    data = _triples()
    net_conf = dataclasses.replace(SMALL_NET, norm="batch")
    out = train(_conf(net=net_conf, precision="fp32"), data, tmp_path / "run")  # norm_statistics: median, the default
    model, last = load_checkpoint(out, kind="vo"), load_checkpoint(tmp_path / "run" / "checkpoints" / "last.pt", kind="vo")
    weights = [k for k in model["model"] if not k.endswith(("running_mean", "running_var"))]
    assert all(torch.equal(model["model"][k], last["model"][k]) for k in weights)  # only the statistics differ
    assert not torch.equal(model["model"]["features.1.running_var"], last["model"]["features.1.running_var"])
    # independently: the final weights (last.pt, exponential-average statistics), the batches of the epoch after the last
    net = build_net(model["net"])
    net.load_state_dict(last["model"])
    order = epoch_batches(len(data), 4, 0, 3)[:MEDIAN_BATCHES]
    pairs = model_pairs(net.config, True)
    set_median_statistics(net, (default_collate([data[i] for i in b]) for b in order), lambda n, b: n(b["x"], pairs))
    for key, value in net.state_dict().items():
        torch.testing.assert_close(value, model["model"][key], rtol=1e-4, atol=1e-5, msg=lambda m, key=key: f"{key}: {m}")
    # running: the model is the last training state's
    run = load_checkpoint(train(_conf(net=net_conf, norm_statistics="running", precision="fp32"), data, tmp_path / "ema"), kind="vo")
    assert torch.equal(run["model"]["features.1.running_var"], last["model"]["features.1.running_var"])


def test_norm_statistics_may_change_on_resume_until_a_freeze_has_begun(tmp_path, deterministic):
    data = _triples()
    net = dataclasses.replace(SMALL_NET, norm="batch")
    train(_conf(net=net, norm_statistics="running"), data, tmp_path / "a", max_steps=5)
    train(_conf(net=net), data, tmp_path / "a", resume=True)  # settled at the end: nothing settled yet at step 5
    train(_conf(net=net, norm_freeze_fraction=1 / 3, norm_statistics="running"), data, tmp_path / "b", max_steps=7)
    with pytest.raises(InputError, match="norm_statistics"):  # frozen (with the running ones) since step 6
        train(_conf(net=net, norm_freeze_fraction=1 / 3), data, tmp_path / "b", resume=True)


def test_a_run_forks_into_a_frozen_statistics_twin_before_it_would_have_frozen(tmp_path, deterministic):
    data = _triples()  # 9 steps: a fraction of 1/3 freezes from step 6, 2/3 from step 3
    net = dataclasses.replace(SMALL_NET, norm="batch")
    train(_conf(net=net), data, tmp_path / "fork", max_steps=6)  # trained without any freeze so far
    with pytest.raises(InputError, match="norm_freeze_fraction"):  # would have frozen from step 3: another path
        train(_conf(net=net, norm_freeze_fraction=2 / 3), data, tmp_path / "fork", resume=True)
    forked = train(_conf(net=net, norm_freeze_fraction=1 / 3), data, tmp_path / "fork", resume=True)
    straight = train(_conf(net=net, norm_freeze_fraction=1 / 3), data, tmp_path / "straight")
    a, b = load_checkpoint(forked, kind="vo")["model"], load_checkpoint(straight, kind="vo")["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_turn_copies_train_on_the_turning_triples_again(tmp_path, deterministic):
    data = _triples()  # 10 triples: 3 steps of 4 per epoch; 3 copies of the top 2 make 16 triples, 4 steps
    assert load_checkpoint(train(_conf(), data, tmp_path / "plain"), kind="vo")["step"] == 9
    assert load_checkpoint(train(_conf(turn_copies=3), data, tmp_path / "turns"), kind="vo")["step"] == 12
    with pytest.raises(InputError, match="turn_copies"):
        _conf(turn_copies=-1)


def test_near_turn_copies_train_on_the_near_turning_triples_again(tmp_path, deterministic):
    from advo.vo.dataset import with_near_turns_repeated

    disparity, poses = world.sequence(12, SIZE, seed=3)
    data = TripleDataset(ArraySequence(disparity), poses, True, SIZE)  # 10 triples, 3 steps of 4 per epoch
    sharpest = int(np.abs(data.euler[:, :, 1]).max(1).argmax())
    disparity[sharpest] *= 10  # the sharpest turn now faces the nearest surface: the one near turn
    assert len(with_near_turns_repeated(data, 1)) == len(data) + 1
    steps = 3 * -(-(len(data) + 4) // 4)  # 4 copies: 14 triples, 4 steps an epoch
    assert load_checkpoint(train(_conf(near_turn_copies=4), data, tmp_path / "near"), kind="vo")["step"] == steps
    with pytest.raises(InputError, match="near_turn_copies"):
        _conf(near_turn_copies=-1)


def test_norm_freeze_needs_batch_norm_and_a_fraction_below_one():
    with pytest.raises(InputError, match="net.norm=batch"):
        _conf(norm_freeze_fraction=0.2)
    with pytest.raises(InputError, match="norm_freeze_fraction"):
        _conf(net=dataclasses.replace(SMALL_NET, norm="batch"), norm_freeze_fraction=1.0)
    with pytest.raises(InputError, match="norm_statistics"):
        _conf(norm_statistics="mean")


def test_resume_refuses_another_config(tmp_path, deterministic):
    data = _triples()
    train(_conf(), data, tmp_path / "run", max_steps=2)
    with pytest.raises(InputError, match="alpha"):
        train(_conf(alpha=100.0), data, tmp_path / "run", resume=True)
    # More epochs is allowed (extending a run).
    train(_conf(epochs=4), data, tmp_path / "run", resume=True, max_steps=3)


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


def test_a_batch_norm_net_is_validated_and_kept_best_with_the_statistics_it_will_infer_with(tmp_path, deterministic):
    from advo.vo.network import build_net
    from advo.vo.train import evaluate

    data = _triples()
    conf = _conf(net=dataclasses.replace(SMALL_NET, norm="batch"), epochs=2, precision="fp32")
    train(conf, data, tmp_path / "run", val_set=data)
    best = load_checkpoint(tmp_path / "run" / "checkpoints" / "best.pt", kind="vo")
    last = load_checkpoint(tmp_path / "run" / "checkpoints" / "last.pt", kind="vo")
    assert not torch.equal(best["model"]["features.1.running_var"], last["model"]["features.1.running_var"])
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


def test_mirror_reading_averages_with_the_flipped_frames_mirrored_reading(deterministic):
    """A mirror predictor returns (F(a, b) + mirror(F(flip a, flip b))) / 2 of the plain one, pair by pair
    and along a sequence whose batches split pairs, with time-symmetric reading too; its reading of the
    flipped frames is exactly the mirror image of its reading of the frames; a flow net is refused."""
    from advo.vo.geometry import mirror_motion
    from advo.vo.network import VONet

    torch.manual_seed(0)
    net = VONet(SMALL_NET)
    disparity, _ = world.sequence(6, SIZE, seed=2)
    frames = torch.stack([torch.from_numpy(d)[None] for d in disparity])
    a, b = frames[:-1], frames[1:]
    for symmetric in (False, True):
        plain = PosePredictor(net, device="cpu", precision="fp32", symmetric=symmetric)
        mirror = PosePredictor(net, device="cpu", precision="fp32", symmetric=symmetric, mirror=True)
        assert mirror.mirror and not plain.mirror
        fe, ft = plain.predict_pairs(a, b)
        me, mt = mirror_motion(*plain.predict_pairs(a.flip(-1), b.flip(-1)))
        se, st = mirror.predict_pairs(a, b)
        tol_e, tol_t = 1e-4 * float(fe.abs().max()), 1e-4 * float(ft.abs().max())  # an untrained net's outputs are small
        np.testing.assert_allclose(se.numpy(), ((fe.double() + me.double()) / 2).numpy(), atol=tol_e)
        np.testing.assert_allclose(st.numpy(), ((ft.double() + mt.double()) / 2).numpy(), atol=tol_t)
        assert (se - fe).abs().max() > 100 * tol_e  # an untrained net does not read the mirrored world alike
        ee, et = mirror_motion(*mirror.predict_pairs(a.flip(-1), b.flip(-1)))
        np.testing.assert_allclose(ee.numpy(), se.numpy(), atol=tol_e)
        np.testing.assert_allclose(et.numpy(), st.numpy(), atol=tol_t)
        ue, ut = mirror.relative_motions(ArraySequence(disparity), batch_size=4)  # pairs across batches
        np.testing.assert_allclose(ue, se.double().numpy(), atol=tol_e)
        np.testing.assert_allclose(ut, st.double().numpy(), atol=tol_t)
    with pytest.raises(ValueError, match="mirror reading needs a per-frame"):
        PosePredictor(VONet(replace_net(input="flow")), device="cpu", mirror=True)
    # about an off-centre principal point: the flipped reading is of the frames mirrored about it
    from advo.vo.mirror import mirror_frames
    off = PosePredictor(net, device="cpu", precision="fp32", mirror=True, mirror_axis=0.47)
    plain = PosePredictor(net, device="cpu", precision="fp32")
    fe, ft = plain.predict_pairs(a, b)
    me, mt = mirror_motion(*plain.predict_pairs(mirror_frames(a, 0.47), mirror_frames(b, 0.47)))
    oe, ot = off.predict_pairs(a, b)
    np.testing.assert_allclose(oe.numpy(), ((fe.double() + me.double()) / 2).numpy(), atol=1e-4 * float(fe.abs().max()))
    np.testing.assert_allclose(ot.numpy(), ((ft.double() + mt.double()) / 2).numpy(), atol=1e-4 * float(ft.abs().max()))
    with pytest.raises(InputError, match="middle half"):
        PosePredictor(net, device="cpu", mirror=True, mirror_axis=0.9)
    assert not PosePredictor(net, device="cpu", mirror_axis=0.9).mirror  # unused without a mirror reading: not checked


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


def test_mirrored_batch_flips_the_chosen_triples_and_mirrors_their_targets():
    from advo.vo.train import mirror_draw, mirrored_batch

    x = torch.arange(2 * 3 * 1 * 2 * 3, dtype=torch.float32).view(2, 3, 1, 2, 3)  # (B, 3 frames, C, H, W)
    euler = torch.tensor([[[0.1, 0.2, 0.3]] * 3, [[0.4, 0.5, 0.6]] * 3])  # (B, P, 3)
    trans = torch.tensor([[[1.0, 2.0, 3.0]] * 3, [[4.0, 5.0, 6.0]] * 3])
    out = mirrored_batch({"x": x, "euler": euler, "trans": trans, "name": "kept"}, torch.tensor([True, False]))
    assert out["name"] == "kept"
    assert out["x"][0, 1, 0, 0].tolist() == [8.0, 7.0, 6.0]  # triple 0, frame 1 (values 6..11), row 0 right to left
    assert torch.equal(out["x"][1], x[1])
    assert out["euler"][0, 2].tolist() == pytest.approx([0.1, -0.2, -0.3]) and torch.equal(out["euler"][1], euler[1])
    assert out["trans"][0, 0].tolist() == [-1.0, 2.0, 3.0] and torch.equal(out["trans"][1], trans[1])
    with pytest.raises(ValueError, match="mask"):
        mirrored_batch({"x": x, "euler": euler, "trans": trans}, torch.tensor([True]))
    # about a principal point at pixel 0.75 of 3 (axis 1.25 / 3): columns 0, 1, 2 read 1.5, 0.5, -0.5 (the edge, 0)
    off = mirrored_batch({"x": x, "euler": euler, "trans": trans}, torch.tensor([True, False]), 1.25 / 3)
    assert off["x"][0, 1, 0, 0].tolist() == pytest.approx([7.5, 6.5, 6.0]) and torch.equal(off["x"][1], x[1])
    draws = torch.stack([mirror_draw(0, step, 0, 8) for step in range(200)])
    assert torch.equal(draws[7], mirror_draw(0, 7, 0, 8))  # a function of (seed, step, rank)
    assert not torch.equal(draws, torch.stack([mirror_draw(1, step, 0, 8) for step in range(200)]))  # and of the seed
    assert 0.45 < draws.float().mean() < 0.55


def test_mirror_augmentation_marks_the_net_mirror_symmetric_and_centres_the_turns(tmp_path, deterministic):
    conf = _conf(mirror_augment=True, normalise_targets=True, epochs=1)
    model = train(conf, _triples(), tmp_path / "run")
    state = load_checkpoint(model, kind="vo")
    assert state["net"]["mirror_symmetric"] and state["config"]["mirror_augment"]
    mean, std = state["net"]["target_mean"], state["net"]["target_std"]
    assert all(abs(mean[k]) < 1e-9 * (1 + std[k]) for k in (1, 2, 3))  # yaw, roll, sideways: mirrored half the time
    assert PosePredictor.from_checkpoint(model, device="cpu").mirror
    assert not PosePredictor.from_checkpoint(model, device="cpu", mirror=False).mirror
    with pytest.raises(InputError, match="mirror_augment"):
        _conf(mirror_augment=True, net=dataclasses.replace(SMALL_NET, input="flow"))
    with pytest.raises(InputError, match="mirror_axis"):
        _conf(mirror_augment=True, mirror_axis=0.9)


def test_data_workers_default_to_none_on_two_cores_and_two_beyond(monkeypatch):
    import os

    from advo.vo.train import DataConfig, default_workers

    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    assert default_workers() == 0 and DataConfig().num_workers == 0
    monkeypatch.setattr(os, "cpu_count", lambda: 16)
    assert default_workers() == 2 and DataConfig().num_workers == 2
    monkeypatch.setattr(os, "cpu_count", lambda: None)  # unknown: as few cores as can be
    assert DataConfig().num_workers == 0
    assert DataConfig(num_workers=3).num_workers == 3  # an explicit choice stays


def test_a_fine_tune_starts_from_the_init_weights_and_keeps_their_target_statistics(tmp_path, deterministic):
    """``init``: training starts from the checkpoint's weights (an epoch at a negligible rate stays on them, a
    fresh start does not); the init's target statistics are kept, not recomputed from the new data; an init of
    another architecture, or none at the path, is refused."""
    from advo.vo.train import with_target_statistics

    conf = _conf(normalise_targets=True, time_reversal=True, epochs=1)
    first = train(conf, _triples(), tmp_path / "first")
    start = load_checkpoint(first, kind="vo")
    slow = dataclasses.replace(conf, optim=OptimConfig(lr=1e-9), init=str(first))
    tuned = load_checkpoint(train(slow, _triples(), tmp_path / "tuned"), kind="vo")
    fresh = load_checkpoint(train(dataclasses.replace(slow, init=""), _triples(), tmp_path / "fresh"), kind="vo")
    weights = [k for k, v in start["model"].items() if v.is_floating_point() and "running" not in k]
    for key in weights:
        torch.testing.assert_close(tuned["model"][key], start["model"][key], atol=1e-6, rtol=0)
    assert any(not torch.allclose(fresh["model"][k], start["model"][k], atol=1e-3) for k in weights)
    disparity, poses = world.sequence(12, SIZE, seed=5)
    other = TripleDataset(ArraySequence(disparity), poses, True, SIZE)
    own = with_target_statistics(dataclasses.replace(conf, time_reversal=False), other).net.target_std
    assert tuple(own) != tuple(start["net"]["target_std"])  # the new data alone would give other statistics
    on_other = load_checkpoint(train(slow, other, tmp_path / "other"), kind="vo")
    assert on_other["net"]["target_std"] == start["net"]["target_std"] and on_other["net"]["time_symmetric"]
    wider = dataclasses.replace(conf, net=dataclasses.replace(SMALL_NET, head_channels=16), init=str(first))
    with pytest.raises(InputError, match="another architecture.*head_channels"):
        train(wider, _triples(), tmp_path / "wider")
    with pytest.raises(InputError, match="no such checkpoint"):
        train(dataclasses.replace(conf, init=str(tmp_path / "missing.pt")), _triples(), tmp_path / "missing")
