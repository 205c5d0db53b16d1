"""Config keys of options that were tried and removed, and the value each may still hold on load.

Checkpoints and run configs written while such an option existed still carry its key. A key at the value
that gives today's behaviour (the option was off, or had no effect) is dropped when the file is read, so
those files load and behave as before; any other value names a behaviour that no longer exists, which is
an `InputError` naming the file and the key. What each option was: docs/experiments.md.

    without_retired({"input": "disparity", "input_transform": "none"}, RETIRED_NET, "vo.pt")
        -> {"input": "disparity"}
"""
from __future__ import annotations

from advo.depth.errors import InputError

# Each table: key -> the value that gives today's behaviour, or a rule (value, the whole config dict) -> bool.
Rule = object

RETIRED_NET: dict[str, Rule] = {
    "input_transform": "none",
    "mirror_symmetric": False,
}


def _norm_statistics(value, conf: dict) -> bool:
    # running statistics are what inference reads; the key did nothing for nets without BatchNorm
    return value == "running" or (conf.get("net") or {}).get("norm", "none") != "batch"


def _mirror_axis(value, conf: dict) -> bool:
    return not conf.get("mirror_augment")  # the axis mattered only with mirror augmentation


RETIRED_TRAIN: dict[str, Rule] = {
    "mirror_augment": False,
    "mirror_axis": _mirror_axis,
    "norm_freeze_fraction": 0.0,
    "norm_statistics": _norm_statistics,
    "turn_copies": 0,
    "near_turn_copies": 0,
    "skip_pair_weight": lambda value, conf: value == 1.0 or not conf.get("skip_ordering", True),  # unused without it
    "init": "",
}

RETIRED_OPTIM: dict[str, Rule] = {
    "optimizer": "adam",
}


def _allowed(rule: Rule, value, conf: dict) -> bool:
    return rule(value, conf) if callable(rule) else value == rule


def without_retired(conf: dict, retired: dict[str, Rule], source: str) -> dict:
    """``conf`` (a config's dict form) without its keys of ``retired``; a key at another value than its rule
    allows raises `InputError` naming ``source``. Other keys are left for the config's own checks."""
    for key, rule in retired.items():
        if key in conf and not _allowed(rule, conf[key], conf):
            keep = "" if callable(rule) else f" (only {rule!r} is left)"
            raise InputError(f"{source}: {key}: {conf[key]!r} is an option advo no longer has{keep}")
    return {k: v for k, v in conf.items() if k not in retired}


def train_without_retired(conf: dict, source: str) -> dict:
    """A `VOTrainConfig` dict (e.g. a checkpoint's ``state["config"]``) without the retired keys of its
    own level, of its ``net`` and of its ``optim``."""
    out = without_retired(conf, RETIRED_TRAIN, source)
    for key, retired in (("net", RETIRED_NET), ("optim", RETIRED_OPTIM)):
        if isinstance(out.get(key), dict):
            out[key] = without_retired(out[key], retired, f"{source}: {key}")
    return out
