"""The shipped weights and their recipes: `pipeline/weights/vo.pt` loads (its configs carry keys of since-removed
options, at today's behaviour) and reads pairs as it did when it was trained into; `vo/configs/shipped.yaml` and
`depth/configs/shipped.yaml` resolve to the configs the shipped checkpoints were trained with."""
import numpy as np
import pytest
import torch

from _paths import REPO
from _tools import tools_module  # noqa: F401  (the fixture)
from advo.depth.engine.checkpoint import load_checkpoint
from advo.depth.engine.config import config_differences, from_dict, resolve_config, to_dict
from advo.depth.train import SHIPPED_CONFIG, DepthTrainConfig
from advo.vo.inference import PosePredictor
from advo.depth.errors import InputError
from advo.vo.retired import RETIRED_NET, RETIRED_TRAIN, train_without_retired
from advo.vo.train_config import VOTrainConfig
from advo.vo.variants import SHIPPED, config_path

WEIGHTS = REPO / "pipeline" / "weights"


@pytest.fixture(scope="module")
def vo_state():
    return load_checkpoint(WEIGHTS / "vo.pt", kind="vo")


def test_the_shipped_vo_checkpoint_carries_retired_keys_and_loads(vo_state):
    assert vo_state["net"]["input_transform"] == "none" and "input_transform" in RETIRED_NET
    assert {k for k in vo_state["config"] if k in RETIRED_TRAIN} == {"norm_freeze_fraction", "norm_statistics", "turn_copies"}
    assert vo_state["config"]["optim"]["optimizer"] == "adam"  # retired with AdamW: Adam is all that is left
    conf = from_dict(VOTrainConfig, train_without_retired(vo_state["config"], "vo.pt"), "vo.pt")
    assert conf.net.norm == "batch" and conf.time_reversal and conf.net.time_symmetric
    predictor = PosePredictor.from_checkpoint(WEIGHTS / "vo.pt", device="cpu", precision="fp32")
    assert predictor.symmetric and predictor.input_size == (320, 96)


def test_a_config_that_trained_with_adamw_is_refused_in_one_line(vo_state):
    conf = {**vo_state["config"], "optim": {**vo_state["config"]["optim"], "optimizer": "adamw"}}
    with pytest.raises(InputError, match=r"old\.pt: config: optim: optimizer: 'adamw' is an option advo no longer has"):
        train_without_retired(conf, "old.pt: config")


def test_the_shipped_vo_net_reads_seeded_frames_as_before():
    """Motions of three seeded random disparity maps, fp32, as the shipped net gave them before its trainer's
    options were removed (the time-symmetric reading; BatchNorm with its running statistics)."""
    torch.manual_seed(0)
    frames = torch.rand(3, 1, 96, 320) * 0.3
    predictor = PosePredictor.from_checkpoint(WEIGHTS / "vo.pt", device="cpu", precision="fp32")
    euler, trans = predictor.relative_motions([f[0].numpy() for f in frames])
    np.testing.assert_allclose(euler, [[-2.9664248e-04, 4.8950250e-04, -4.9408445e-05],
                                       [2.7170972e-04, -6.2289962e-04, 3.8925402e-05]], atol=2e-7)
    np.testing.assert_allclose(trans, [[-0.0031333508, -0.0167378262, 0.7747520208],
                                       [0.0086422032, 0.0153897051, -0.7087931037]], atol=2e-6)


def test_the_vo_recipe_resolves_to_the_shipped_checkpoints_config(vo_state):
    shipped = train_without_retired(vo_state["config"], "vo.pt")
    conf = resolve_config(VOTrainConfig, config_path(SHIPPED), {"data.train": shipped["data"]["train"]})
    # resolved by training: precision (auto), the target statistics and the symmetric mark; lr_step_epochs is
    # not read by the cosine schedule
    assert config_differences(shipped, to_dict(conf), ("precision", "data.num_workers")) == [
        "net.target_mean", "net.target_std", "net.time_symmetric", "optim.lr_step_epochs"]
    assert conf.optim.schedule == "cosine" and conf.normalise_targets and conf.time_reversal and conf.net.norm == "batch"


def test_the_depth_recipe_resolves_to_the_shipped_checkpoints_config():
    shipped = load_checkpoint(WEIGHTS / "depth.pt", kind="depth")["config"]
    conf = resolve_config(DepthTrainConfig, SHIPPED_CONFIG)
    assert config_differences(shipped, to_dict(conf)) == ["precision"]  # saved resolved (auto -> bf16)
    assert (conf.model.encoder, conf.lr_schedule, conf.loss.full_resolution) == ("resnet18", "cosine", True)


def test_train_demo_weights_reads_the_recipes_under_its_flags_then_the_set_overrides(tools_module):
    from dataclasses import replace

    script = tools_module("train_demo_weights")
    args = script.parse_args([])
    assert script.depth_recipe(args, None) == resolve_config(DepthTrainConfig, SHIPPED_CONFIG)
    assert script.vo_recipe(args, None, ["00", "01"]) == resolve_config(VOTrainConfig, config_path(SHIPPED), {"data.train": ["00", "01"]})
    args = script.parse_args(["--vo-epochs", "2", "--vo-lr", "5e-4", "--vo-set", "optim.lr=2e-4", "--depth-steps", "0",
                              "--depth-epochs", "3", "--depth-set", "epochs=4", "--depth-set", "model.encoder=lite"])
    vo = script.vo_recipe(args, (64, 32), ["00"])
    assert (vo.epochs, vo.optim.lr, vo.net.input_size, vo.data.train) == (2, 2e-4, (64, 32), ("00",))  # --vo-set last
    recipe = resolve_config(DepthTrainConfig, SHIPPED_CONFIG)
    assert script.depth_recipe(args, (64, 32)) == replace(recipe, epochs=4, width=64, height=32, max_steps_per_epoch=None,
                                                          model=replace(recipe.model, encoder="lite"))
