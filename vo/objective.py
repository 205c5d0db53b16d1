"""The training objective: the paper's loss over a triple's pairs, time reversal's backward pairs, the
target statistics of ``normalise_targets`` and the loss of a net that does not read its frames.

    pairs = model_pairs(conf.net, conf.skip_ordering, conf.time_reversal)   # VONet.forward's pairs
    loss, parts = pair_loss(pred_euler, pred_trans, euler, trans, conf)    # (B, P', 3) predictions, (B, P, 3) targets

Targets are (B, P, 3) Euler angles (rx, ry, rz) in radians and translations in metres of the P pairs of
`advo.vo.targets.triple_pairs`; with time reversal the net predicts 2P slots, the P pairs then their
reverses, and the targets gain the inverse motions (`backward_targets`).
"""
from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np
import torch
from torch.utils.data import Dataset

from advo.depth.errors import InputError
from advo.vo.geometry import invert_motion
from advo.vo.loss import pose_loss
from advo.vo.network import VONetConfig
from advo.vo.targets import triple_pairs
from advo.vo.train_config import VOTrainConfig

log = logging.getLogger(__name__)

# An epoch whose training loss stays above this fraction of `constant_loss` has not left the start.
FLAT_LOSS_FRACTION = 0.95


def model_pairs(net_conf: VONetConfig, skip_ordering: bool, time_reversal: bool = False):
    """The ``pairs`` argument of `VONet.forward`: frame index pairs for siamese nets (with time reversal,
    each pair (i, j) followed, after all of them, by (j, i)), None for flow nets."""
    if not net_conf.siamese:
        return None
    pairs = triple_pairs(skip_ordering)
    return pairs + tuple((j, i) for i, j in pairs) if time_reversal else pairs


def backward_targets(euler, trans):
    """Targets (..., P, 3) of pairs (i, j) -> (..., 2P, 3): them, then those of (j, i), the inverse motions
    (`advo.vo.geometry.invert_motion`, computed in float64); numpy or torch, dtype kept."""
    if isinstance(euler, torch.Tensor):
        back_e, back_t = invert_motion(euler.double(), trans.double())
        return torch.cat([euler, back_e.to(euler.dtype)], -2), torch.cat([trans, back_t.to(trans.dtype)], -2)
    back_e, back_t = invert_motion(euler.astype(np.float64), trans.astype(np.float64))
    return np.concatenate([euler, back_e.astype(euler.dtype)], -2), np.concatenate([trans, back_t.astype(trans.dtype)], -2)


def pair_loss(pred_euler, pred_trans, euler, trans, conf: VOTrainConfig):
    """`advo.vo.loss.pose_loss` over the trained pairs; with time reversal the targets gain the backward pairs
    and the loss (and its parts) is the mean of both directions, so it stays on the forward-only scale."""
    if not conf.time_reversal:
        return pose_loss(pred_euler, pred_trans, euler, trans, conf.alpha)
    euler, trans = backward_targets(euler, trans)
    loss, parts = pose_loss(pred_euler, pred_trans, euler, trans, conf.alpha)
    return loss / 2, {k: v / 2 for k, v in parts.items()}


def constant_loss(euler, trans, conf: VOTrainConfig) -> float:
    """The training loss of a net that ignores its input and predicts, for each pair slot (consecutive,
    skip, and with time reversal their backward readings), that slot's mean motion: the best a net that
    does not read its frames can do, so a run that does not learn stays there. euler, trans: (N, P, 3)."""
    euler, trans = torch.as_tensor(np.asarray(euler), dtype=torch.float64), torch.as_tensor(np.asarray(trans), dtype=torch.float64)
    # the slots the heads are trained on: with time reversal the backward readings too (`pair_loss` adds them)
    slot_e, slot_t = backward_targets(euler, trans) if conf.time_reversal else (euler, trans)
    mean_e, mean_t = slot_e.mean(0, keepdim=True).expand_as(slot_e), slot_t.mean(0, keepdim=True).expand_as(slot_t)
    loss, _ = pair_loss(mean_e, mean_t, euler, trans, conf)
    return float(loss)


def with_target_statistics(conf: VOTrainConfig, train_set: Dataset) -> VOTrainConfig:
    """``conf`` with net.target_mean/std of ``train_set``'s targets when ``normalise_targets`` asks for them
    (and the config does not fix them already); a resume recomputes the same values from the same data."""
    if not conf.normalise_targets or conf.net.target_std is not None:
        return conf
    from advo.vo.dataset import dataset_targets
    from advo.vo.targets import target_statistics

    try:
        euler, trans = dataset_targets(train_set)
    except TypeError as exc:
        raise InputError(f"normalise_targets: {exc}") from None
    if conf.time_reversal:  # the heads also regress the backward readings
        euler, trans = backward_targets(euler, trans)
    mean, std = target_statistics(euler, trans)
    log.info("target normalisation: mean %s, std %s", [round(v, 5) for v in mean], [round(v, 5) for v in std])
    return replace(conf, net=replace(conf.net, target_mean=mean, target_std=std))
