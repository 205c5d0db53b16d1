"""The recipe benchmarks' arm grammar: every token changes the one config field it names, the base stays
untouched, and a misspelt arm stops before any work."""
import importlib
import sys

import pytest

from _paths import REPO


@pytest.fixture
def tools_module():
    saved = list(sys.path)
    sys.path.insert(0, str(REPO / "tools"))
    loaded = []

    def load(name):
        loaded.append(name)
        return importlib.import_module(name)

    yield load
    sys.path[:] = saved
    for name in ["bench_depth_recipe", "bench_vo_recipe", *loaded]:
        sys.modules.pop(name, None)


def test_depth_arms_change_what_they_name(tools_module):
    from depth.networks import DepthNetConfig
    from depth.train import DepthTrainConfig

    bench = tools_module("bench_depth_recipe")
    base = DepthTrainConfig(model=DepthNetConfig(encoder="lite"), lr=1e-4)
    conf = bench.arm_config("resnet18+fullres+lr3e-4+cosine+init0.05+bs4", base)
    assert (conf.model.encoder, conf.model.init_disparity, conf.loss.full_resolution) == ("resnet18", 0.05, True)
    assert (conf.lr, conf.lr_schedule, conf.batch_size) == (3e-4, "cosine", 4)
    assert bench.arm_config("godard", base) == base  # the old names stay spellings of the new grammar
    assert bench.arm_config("resnet18-fullres", base) == bench.arm_config("resnet18+fullres", base)
    with pytest.raises(SystemExit, match="unknown change 'fulres'"):
        bench.arm_config("resnet18+fulres", base)


def test_vo_arms_change_what_they_name(tools_module):
    from vo.train import OptimConfig, VOTrainConfig

    bench = tools_module("bench_vo_recipe")
    base = VOTrainConfig(optim=OptimConfig(lr=5e-4))
    conf = bench.arm_config("norm+cosine+adamw+lr1e-3", base)
    assert conf.normalise_targets and (conf.optim.schedule, conf.optim.optimizer, conf.optim.lr) == ("cosine", "adamw", 1e-3)
    assert conf.optim.weight_decay == 1e-4
    assert bench.arm_config("mini", base) == base
    with pytest.raises(SystemExit, match="unknown change"):
        bench.arm_config("norm+bn", base)
