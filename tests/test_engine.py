"""The shared training engine: configs, atomic writes, checkpoints, RNG state."""
from __future__ import annotations

import os
import random
import stat
from dataclasses import dataclass, field

import numpy as np
import pytest
import torch

from advo.depth.engine.atomic import atomic_open, atomic_write_text
from advo.depth.engine.checkpoint import load_checkpoint, rng_state, save_checkpoint, set_rng_state
from advo.depth.engine.config import parse_set_overrides, resolve_config, save_config, load_yaml
from advo.depth.errors import InputError


@dataclass(frozen=True)
class Optim:
    lr: float = 1e-4
    betas: tuple[float, float] = (0.9, 0.999)


@dataclass(frozen=True)
class Conf:
    epochs: int = 50
    name: str = "run"
    optim: Optim = field(default_factory=Optim)
    size: tuple[int, int] | None = None


def test_defaults_then_yaml_then_overrides(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("epochs: 3\noptim:\n  lr: 0.001\n")
    conf = resolve_config(Conf, path, {"optim.betas": [0.5, 0.6], "name": None, "size": [320, 96]})
    assert conf == Conf(epochs=3, name="run", optim=Optim(lr=1e-3, betas=(0.5, 0.6)), size=(320, 96))
    save_config(conf, tmp_path / "saved.yaml")
    assert resolve_config(Conf, tmp_path / "saved.yaml") == conf  # the saved config reproduces the run


@pytest.mark.parametrize("text, message", [
    ("epoch: 3\n", "unknown key 'epoch'"),
    ("optim:\n  learning_rate: 1\n", "unknown key 'learning_rate'"),
    ("epochs: [1\n", "not valid YAML"),
    ("- 1\n- 2\n", "top level must be a mapping"),
    ("epochs: many\n", "expected int"),
])
def test_bad_config_files_name_the_file_and_the_problem(tmp_path, text, message):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(InputError, match=message) as info:
        resolve_config(Conf, path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_set_overrides_parse_yaml_values(tmp_path):
    overrides = parse_set_overrides(["optim.lr=1e-3", "name=abc", "size=[1, 2]", "epochs=7"])
    assert overrides == {"optim.lr": "1e-3", "name": "abc", "size": [1, 2], "epochs": 7}
    # PyYAML reads 1e-3 as a string; float fields accept it, from --set and from files alike.
    assert resolve_config(Conf, None, overrides) == Conf(epochs=7, name="abc", optim=Optim(lr=1e-3), size=(1, 2))
    path = tmp_path / "c.yaml"
    path.write_text("optim:\n  lr: 1e-4\n")
    assert resolve_config(Conf, path).optim.lr == 1e-4
    with pytest.raises(InputError, match="expected float"):
        resolve_config(Conf, None, {"optim.lr": "fast"})
    with pytest.raises(InputError, match="expected KEY=VALUE"):
        parse_set_overrides(["novalue"])
    with pytest.raises(InputError, match="not valid YAML"):
        parse_set_overrides(["a=[1"])


def test_atomic_write_replaces_whole_or_not_at_all(tmp_path):
    path = tmp_path / "out.txt"
    atomic_write_text(path, "old")
    with pytest.raises(RuntimeError):
        with atomic_open(path, "w") as handle:
            handle.write("half")
            raise RuntimeError("killed mid-write")
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]  # no temp file left behind
    mask = os.umask(0o022)
    try:
        atomic_write_text(path, "new")
    finally:
        os.umask(mask)
    assert path.read_text() == "new" and stat.S_IMODE(path.stat().st_mode) == 0o644


def _dead_pid() -> int:
    import subprocess
    import sys

    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


@pytest.mark.parametrize("target", ["out.txt", "cloud.ply"])
def test_temporaries_of_killed_writers_are_removed_by_the_next_write(tmp_path, target):
    """A kill -9 mid-write leaves ``.<name>.<pid>.*.tmp*``; the next write of that file removes it,
    and keeps a live writer's temporary and other files' temporaries."""
    path = tmp_path / target
    stale = tmp_path / f".{target}.{_dead_pid()}.x1y2.tmp.ply"
    live = tmp_path / f".{target}.{os.getpid()}.a3b4.tmp"
    other = tmp_path / f".other.txt.{_dead_pid()}.c5d6.tmp"
    for f in (stale, live, other):
        f.write_text("partial")
    if target.endswith(".ply"):
        import numpy as np

        from advo.pipeline.cloud.build import _write_open3d, write_ply_xyzrgb

        _write_open3d(path, lambda name: write_ply_xyzrgb(name, np.zeros((1, 3)), np.ones((1, 3))))
    else:
        atomic_write_text(path, "whole")
    assert path.is_file() and not stale.exists() and live.exists() and other.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([target, live.name, other.name])


def test_staging_folders_of_killed_writers_are_removed_and_live_ones_kept(tmp_path):
    from advo.depth.engine.atomic import remove_stale_temps

    dead, live = tmp_path / f".run.{_dead_pid()}.tmp", tmp_path / f".run.{os.getpid()}.tmp"
    for folder in (dead, live):
        folder.mkdir()
        (folder / "trajectory.txt").write_text("partial")
    assert remove_stale_temps(tmp_path / "run") == [dead]
    assert not dead.exists() and (live / "trajectory.txt").is_file()


def test_checkpoint_round_trip_and_refusals(tmp_path):
    model = torch.nn.Linear(3, 2)
    path = save_checkpoint(tmp_path / "a.pt", {"kind": "depth", "model": model.state_dict(), "epoch": 4})
    state = load_checkpoint(path, kind="depth")
    assert state["epoch"] == 4 and torch.equal(state["model"]["weight"], model.weight.detach())
    with pytest.raises(InputError, match="expected 'vo'"):
        load_checkpoint(path, kind="vo")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match="not a loadable checkpoint"):
        load_checkpoint(junk)
    with pytest.raises(InputError, match="checkpoint not found"):
        load_checkpoint(tmp_path / "missing.pt")
    torch.save({"format": "something else"}, tmp_path / "foreign.pt")
    with pytest.raises(InputError, match="not an advo checkpoint"):
        load_checkpoint(tmp_path / "foreign.pt")


def test_rng_state_survives_a_weights_only_round_trip(tmp_path):
    torch.manual_seed(1), np.random.seed(2), random.seed(3)
    path = save_checkpoint(tmp_path / "rng.pt", {"kind": "x", "rng": rng_state()})
    expected = (torch.rand(3), np.random.rand(3), random.random())
    torch.manual_seed(9), np.random.seed(9), random.seed(9)
    set_rng_state(load_checkpoint(path)["rng"])
    got = (torch.rand(3), np.random.rand(3), random.random())
    assert torch.equal(expected[0], got[0]) and np.array_equal(expected[1], got[1]) and expected[2] == got[2]


def test_load_yaml_missing_file(tmp_path):
    with pytest.raises(InputError, match="config file not found"):
        load_yaml(tmp_path / "none.yaml")


def test_config_differences_name_dotted_keys_and_skip_the_allowed_ones():
    from advo.depth.engine.config import config_differences

    old = {"epochs": 3, "optim": {"lr": 1e-3, "gamma": 0.5}, "data": {"num_workers": 2}}
    new = {"epochs": 5, "optim": {"lr": 2e-3, "gamma": 0.5}, "data": {"num_workers": 0}, "seed": 1}
    assert config_differences(old, new) == ["data.num_workers", "epochs", "optim.lr", "seed"]
    assert config_differences(old, new, ("epochs", "data")) == ["optim.lr", "seed"]  # "data" covers data.*
    assert config_differences(old, old) == []


def test_training_checkpoint_is_one_rule_for_fresh_runs_and_resumes(tmp_path):
    from advo.depth.engine.checkpoint import training_checkpoint

    with pytest.raises(InputError, match="nothing to resume"):
        training_checkpoint(tmp_path / "run", resume=True)
    assert training_checkpoint(tmp_path / "run", resume=False) == tmp_path / "run" / "checkpoints" / "last.pt"
    (tmp_path / "run" / "checkpoints").mkdir(parents=True)
    (tmp_path / "run" / "checkpoints" / "last.pt").write_bytes(b"x")
    with pytest.raises(InputError, match="already holds a training run"):
        training_checkpoint(tmp_path / "run", resume=False)
    assert training_checkpoint(tmp_path / "run", resume=True).is_file()
