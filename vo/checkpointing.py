"""What a VO training run saves and how a resume reads it back.

- ``OUT/checkpoints/last.pt`` (`checkpoint_state`): an atomic checkpoint of kind "vo" with the model,
  optimiser, scheduler, AMP scaler, RNG states, position (epoch, batch within the epoch, step) and the
  full config; what ``resume`` continues from.
- ``OUT/model.pt`` and ``OUT/checkpoints/best.pt`` (`model_state`): the net alone.

All carry ``state["net"]``, from which inference rebuilds the net (`advo.vo.network.build_net`), and, when
the caller describes them, ``state["inputs"]``: how the frames were made (e.g. which depth net and settings
produced the disparities), for whoever feeds the net later to compare.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

from advo.depth.engine.checkpoint import rng_state, set_rng_state
from advo.depth.engine.config import config_differences, to_dict
from advo.depth.engine.distributed import unwrap
from advo.depth.errors import InputError
from advo.vo.retired import train_without_retired
from advo.vo.train_config import CHECKPOINT_KIND, VOTrainConfig

log = logging.getLogger(__name__)

# Keys that may differ between a checkpoint and the config that resumes it (they change neither the
# model nor the optimisation path).
RESUME_MAY_CHANGE = ("epochs", "log_every", "checkpoint_every", "device", "cpu_threads", "data.num_workers")


@dataclass
class Position:
    """Where training stands: epochs finished, batches done in the current epoch, optimiser steps."""

    epoch: int = 0
    batch: int = 0
    step: int = 0


def model_state(model, conf: VOTrainConfig, pos: Position, metrics: dict, inputs: dict | None = None) -> dict:
    """The net alone with what rebuilds it (``model.pt``, ``checkpoints/best.pt``); ``inputs`` as given to `train`."""
    state = {"kind": CHECKPOINT_KIND, "config": to_dict(conf), "net": to_dict(conf.net),
             "model": unwrap(model).state_dict(), "epoch": pos.epoch, "step": pos.step, "metrics": metrics}
    if inputs is not None:
        state["inputs"] = dict(inputs)
    return state


def checkpoint_state(model, optimizer, scheduler, scaler, conf: VOTrainConfig, pos: Position, metrics: dict,
                     inputs: dict | None = None) -> dict:
    """Full training state (``checkpoints/last.pt``)."""
    return {
        **model_state(model, conf, pos, metrics, inputs),
        "optimizer": optimizer.state_dict(),
        "scheduler": scheduler.state_dict(),
        "scaler": scaler.state_dict(),
        "batch_in_epoch": pos.batch,
        "rng": rng_state(),
    }


def _value(d: dict, dotted: str):
    for part in dotted.split("."):
        d = d.get(part) if isinstance(d, dict) else None
    return d


def check_resume_config(state: dict, conf: VOTrainConfig, path) -> None:
    """A resumed run must train what the checkpoint trained: only `RESUME_MAY_CHANGE` keys may differ
    (retired keys of the checkpoint's config at today's behaviour are ignored, `advo.vo.retired`)."""
    old, new = train_without_retired(state["config"], f"{path}: config"), to_dict(conf)
    diff = config_differences(old, new, RESUME_MAY_CHANGE)
    if diff:
        shown = ", ".join(f"{k}: {_value(old, k)!r} in the checkpoint, {_value(new, k)!r} now" for k in diff[:3])
        raise InputError(f"{path}: cannot resume with another config ({shown})")
    if conf.epochs <= state["epoch"] and state["batch_in_epoch"] == 0:
        log.info("%s already finished %d epochs (config asks for %d)", path, state["epoch"], conf.epochs)


def restore(state: dict, model, optimizer, scheduler, scaler) -> Position:
    """Load a `checkpoint_state` into the run's objects (RNG states included); returns its position."""
    unwrap(model).load_state_dict(state["model"])
    optimizer.load_state_dict(state["optimizer"])
    scheduler.load_state_dict(state["scheduler"])
    if state.get("scaler"):
        scaler.load_state_dict(state["scaler"])
    set_rng_state(state["rng"])
    return Position(int(state["epoch"]), int(state["batch_in_epoch"]), int(state["step"]))
