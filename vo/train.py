"""AD-VO training over a Dataset of triples (`advo.vo.dataset.TripleDataset`): the loop, checkpoints, resume.

    conf = resolve_config(VOTrainConfig, config_path("ad-vo"), {"optim.lr": 1e-4})
    model_pt = train(conf, ConcatDataset([...]), "runs/ad-vo", val_set=..., resume=False)

Paper defaults: loss alpha * L_R + L_T with alpha = 350 over the pairs 21, 32 (+ 31 with skip-ordering),
Adam lr 1e-5 halved every 5 epochs, 30 epochs. Options beyond the paper, off by default: ``normalise_targets``
(TartanVO-style: `VONetConfig.target_mean/std` from the training targets, so the heads regress unit-scale
values; the net still returns radians and metres, so the loss is the paper's), ``optim.optimizer: adamw``
and ``optim.schedule: cosine`` (warm-up + cosine, stepped every optimiser step), ``time_reversal`` (every
pair also trained backwards against the inverse motion; the net then reads pairs both ways at inference,
`advo.vo.inference`). The infrastructure is the depth stage's (`advo.depth.engine`):

- ``OUT/checkpoints/last.pt`` (every ``checkpoint_every`` steps and after every epoch; ``resume``
  reads it) is an atomic checkpoint of kind "vo" with the model, optimiser, scheduler, AMP scaler, RNG
  states, position (epoch, batch within the epoch, step) and the full config. ``OUT/model.pt`` (end of
  training) and ``OUT/checkpoints/best.pt`` (lowest validation loss, when there is a validation set)
  hold the net alone. All carry ``state["net"]``, from which inference rebuilds the net, and, when the
  caller describes them (``inputs=``), ``state["inputs"]``: how the frames were made (e.g. which depth
  net and settings produced the disparities), for whoever feeds the net later to compare.
  ``OUT/config.yaml`` is the resolved config (unless the caller saves its own), ``OUT/metrics.jsonl`` the log (a resumed run first drops
  the lines a killed run wrote after its last checkpoint, then appends).
- Exact resume: the batch order of epoch e is a permutation seeded by (seed, e), so a resumed run
  skips the batches already done and continues bit for bit (CPU, ``deterministic: true``).
- Precision (`advo.depth.engine.precision`): ``precision: auto`` is bf16 autocast on CPUs with AMX/AVX512-BF16,
  fp16 AMP (+ GradScaler) on CUDA, else fp32; saved resolved, so a resume keeps it. The loss, weights
  and optimiser state stay float32; channels_last (NHWC) unless the config turns it off.
- DDP under torchrun: every rank takes its slice of each global batch (batch_size per rank, the last
  incomplete global batch dropped so ranks stay in step); rank 0 validates and writes.
"""
from __future__ import annotations

import json
import logging
import math
import os
import re
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, default_collate

from advo.depth.engine.atomic import atomic_write_text
from advo.depth.engine.checkpoint import load_checkpoint, rng_state, save_checkpoint, set_rng_state, training_checkpoint
from advo.depth.engine.config import config_differences, save_config, to_dict
from advo.depth.engine.determinism import seed_everything, set_deterministic, worker_seed_fn
from advo.depth.engine.device import resolve_device, set_cpu_threads
from advo.depth.engine.precision import PRECISIONS, Precision, resolve_precision
from advo.depth.engine.ranges import check_ranges
from advo.depth.engine.schedules import LR_SCHEDULES, WarmupCosine
from advo.depth.engine.distributed import all_reduce_mean, barrier, init_distributed, unwrap, wrap_ddp
from advo.depth.errors import InputError
from advo.vo.bn_statistics import freeze_batchnorm, set_median_statistics
from advo.vo.geometry import invert_motion, mirror_motion
from advo.vo.loss import pose_loss
from advo.vo.mirror import check_axis, mirror_frames
from advo.vo.dataset import with_near_turns_repeated, with_turns_repeated
from advo.vo.network import VONet, VONetConfig, build_net
from advo.vo.targets import triple_pairs

log = logging.getLogger(__name__)

KITTI_TRAIN = ("00", "01", "02", "03", "04", "05", "06", "07")
KITTI_TEST = ("08", "09", "10")
CHECKPOINT_KIND = "vo"
OPTIMIZERS = ("adam", "adamw")
NORM_STATISTICS = ("median", "running")
MEDIAN_BATCHES = 200  # training batches the median BatchNorm statistics are taken over
# Keys that may differ between a checkpoint and the config that resumes it (they change neither the
# model nor the optimisation path).
RESUME_MAY_CHANGE = ("epochs", "log_every", "checkpoint_every", "device", "cpu_threads", "data.num_workers")


@dataclass(frozen=True)
class OptimConfig:
    lr: float = 1e-5
    lr_step_epochs: int = 5
    lr_gamma: float = 0.5
    weight_decay: float = 0.0
    grad_clip: float = 0.0  # max gradient norm; 0 = off
    optimizer: str = "adam"  # adam (the paper's) | adamw (decoupled weight decay)
    schedule: str = "step"  # step: x lr_gamma every lr_step_epochs (the paper's) | cosine: warm-up, cosine to 0, per step
    warmup_fraction: float = 0.05  # cosine only: fraction of all steps of linear warm-up from 0


def default_workers() -> int:
    """DataLoader workers by default: 2, or none on a machine of 2 cores or fewer, where the triples
    (slices of cached arrays) load in 3-4 ms a batch and worker processes only contend with the
    training threads (measured on 2 cores: 8.7-9.2 steps/s without workers, 7.9-8.8 with 2)."""
    return 2 if (os.cpu_count() or 1) > 2 else 0


@dataclass(frozen=True)
class DataConfig:
    train: tuple[str, ...] = KITTI_TRAIN
    test: tuple[str, ...] = KITTI_TEST  # not used in training: what `advo vo run` / the benchmark evaluate
    val: tuple[str, ...] = ()  # validation loss per epoch and checkpoints/best.pt (the paper has none)
    num_workers: int = field(default_factory=default_workers)  # saved resolved; may change on resume

    def __post_init__(self) -> None:
        check_ranges(self, {"num_workers": ">=0"}, "data.")
        # YAML reads an unquoted 00 as the number 0: give KITTI's two-digit names back.
        for key in ("train", "test", "val"):
            names = tuple(str(n).zfill(2) if str(n).isdigit() else str(n) for n in getattr(self, key))
            object.__setattr__(self, key, names)


@dataclass(frozen=True)
class VOTrainConfig:
    variant: str = "ad-vo"
    net: VONetConfig = field(default_factory=VONetConfig)
    skip_ordering: bool = True
    # TartanVO-style: set net.target_mean/target_std from the training targets before training (the net
    # then regresses unit-scale values and returns radians and metres; the loss is unchanged).
    normalise_targets: bool = False
    # Time reversal: every trained pair (i, j) is also read backwards, (j, i), with the inverse motion as its
    # target, at no extra encoding (the frames' codes are shared); the loss is the mean of both directions,
    # and the net is marked net.time_symmetric so inference averages both readings (siamese nets only).
    time_reversal: bool = False
    # Mirror augmentation: each training triple is flipped left-right with probability 1/2 (drawn per step
    # from the seed, so a resume repeats it), its targets mirrored (`advo.vo.geometry.mirror_motion`: yaw, roll
    # and sideways step reversed); the net is marked net.mirror_symmetric so inference also reads every
    # pair flipped and averages (siamese nets only). Target statistics then cover the mirrored targets too.
    mirror_augment: bool = False
    # The column the frames are mirrored about, as a fraction of the width: the training cameras' principal
    # point, (cx + 0.5) / W (`advo.vo.mirror`; KITTI's cameras 0.490-0.491, the image centre 0.5 is a plain flip).
    mirror_axis: float = 0.5
    # BatchNorm nets (net.norm=batch) only: the final fraction of all steps trained with BatchNorm in eval
    # mode (its statistics, settled by norm_statistics when the freeze begins, then frozen), so the weights
    # settle on the statistics inference normalises with instead of on each batch's own.
    norm_freeze_fraction: float = 0.0
    # BatchNorm nets only: the statistics inference normalises with, set once the weights are final (or when
    # the freeze above begins): median = per-channel medians of the batch statistics of MEDIAN_BATCHES training
    # batches (`advo.vo.bn_statistics`: robust to the rare batches a near object dominates) | running = PyTorch's
    # exponential average of them.
    norm_statistics: str = "median"
    # Oversampling of turns: the TURN_SHARE of training triples with the largest |yaw| appended this many more
    # times to the training set (`advo.vo.dataset.with_turns_repeated`; the epochs grow with it); 0 = off.
    turn_copies: int = 0
    # Oversampling of turns in front of a near surface (`advo.vo.dataset.with_near_turns_repeated`: the triples both
    # in the TURN_SHARE of largest |yaw| and in the NEAR_SHARE whose first disparity map is nearest at its centre)
    # appended this many more times; 0 = off. Applied after turn_copies, to the set it made.
    near_turn_copies: int = 0
    # Skip-ordering's (0, 2) pair moves twice as far as the consecutive ones, so its squared errors weigh about
    # four times as much in the paper's unweighted sum; this weight scales its terms (both directions with time
    # reversal). 1.0 = the paper's sum.
    skip_pair_weight: float = 1.0
    # Fine-tuning: a VO checkpoint (model.pt or an exported vo.pt) whose weights start the net instead of a fresh
    # initialisation; its net config (architecture, target statistics, time symmetry) is taken whole, so the net
    # config given here must describe the same architecture. "" = train from scratch.
    init: str = ""
    alpha: float = 350.0
    epochs: int = 30
    batch_size: int = 8  # triples per step (per rank under DDP)
    optim: OptimConfig = field(default_factory=OptimConfig)
    data: DataConfig = field(default_factory=DataConfig)
    seed: int = 0
    deterministic: bool = False
    device: str = "auto"
    precision: str = "auto"  # auto | fp32 | bf16 | fp16 (`advo.depth.engine.precision`); saved resolved
    channels_last: bool = True  # NHWC for the net and its inputs, every precision (`advo.depth.engine.precision`)
    cpu_threads: int = 0  # 0 = torch's default
    checkpoint_every: int = 0  # steps; 0 = after every epoch only
    log_every: int = 50

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1:
            raise InputError(f"epochs and batch_size must be >= 1, got {self.epochs} and {self.batch_size}")
        if self.optim.lr <= 0 or self.optim.lr_step_epochs < 1 or not 0 < self.optim.lr_gamma <= 1:
            raise InputError(f"optim: need lr > 0, lr_step_epochs >= 1, 0 < lr_gamma <= 1, got {self.optim}")
        if self.optim.optimizer not in OPTIMIZERS or self.optim.schedule not in LR_SCHEDULES or not 0 <= self.optim.warmup_fraction < 1:
            raise InputError(f"optim: optimizer one of {', '.join(OPTIMIZERS)}, schedule one of {', '.join(LR_SCHEDULES)}, "
                             f"0 <= warmup_fraction < 1; got {self.optim.optimizer!r}, {self.optim.schedule!r}, {self.optim.warmup_fraction}")
        if self.precision not in PRECISIONS:
            raise InputError(f"precision {self.precision!r}: choose one of {', '.join(PRECISIONS)}")
        check_ranges(self, {"checkpoint_every": ">=0", "log_every": ">=0", "cpu_threads": ">=0", "turn_copies": ">=0",
                           "near_turn_copies": ">=0", "skip_pair_weight": ">=0"})  # 0: off
        if not 0 <= self.norm_freeze_fraction < 1:
            raise InputError(f"norm_freeze_fraction: need 0 <= fraction < 1, got {self.norm_freeze_fraction}")
        if self.norm_freeze_fraction and self.net.norm != "batch":
            raise InputError(f"norm_freeze_fraction: freezes BatchNorm statistics; needs net.norm=batch, not {self.net.norm!r}")
        if self.norm_statistics not in NORM_STATISTICS:
            raise InputError(f"norm_statistics: {self.norm_statistics!r} is not one of {', '.join(NORM_STATISTICS)}")
        if self.time_reversal and not self.net.siamese:
            raise InputError(f"time_reversal: needs per-frame inputs (disparity, rgb), not {self.net.input}")
        if self.mirror_augment and not self.net.siamese:
            raise InputError(f"mirror_augment: needs per-frame inputs (disparity, rgb), not {self.net.input}")
        check_axis(self.mirror_axis, "mirror_axis")


@dataclass
class Position:
    """Where training stands: epochs finished, batches done in the current epoch, optimiser steps."""

    epoch: int = 0
    batch: int = 0
    step: int = 0


def build_optimizer(model: torch.nn.Module, conf: OptimConfig) -> torch.optim.Optimizer:
    kind = torch.optim.AdamW if conf.optimizer == "adamw" else torch.optim.Adam
    return kind(model.parameters(), lr=conf.lr, weight_decay=conf.weight_decay)


def build_scheduler(optimizer: torch.optim.Optimizer, conf: OptimConfig, total_steps: int = 1):
    """step: lr times lr_gamma every lr_step_epochs epochs (stepped once per epoch); cosine: linear
    warm-up over warmup_fraction of ``total_steps``, then cosine annealing to 0 (stepped once per step)."""
    if conf.schedule == "cosine":
        return torch.optim.lr_scheduler.LambdaLR(optimizer, WarmupCosine(int(conf.warmup_fraction * total_steps), total_steps))
    return torch.optim.lr_scheduler.StepLR(optimizer, step_size=conf.lr_step_epochs, gamma=conf.lr_gamma)


def epoch_batches(n: int, batch_size: int, seed: int, epoch: int, rank: int = 0, world: int = 1) -> list[list[int]]:
    """This rank's batches (dataset indices) of one epoch: a permutation seeded by (seed, epoch).

    Single process: every index once, the last batch possibly short. DDP: global batches of
    batch_size * world, rank r takes the r-th slice of each, an incomplete last global batch is dropped.
    """
    g = torch.Generator().manual_seed(seed * 1_000_003 + epoch)
    order = torch.randperm(n, generator=g).tolist()
    if world == 1:
        return [order[i : i + batch_size] for i in range(0, n, batch_size)]
    glob = batch_size * world
    if n < glob:
        raise InputError(f"training set of {n} triples is smaller than one global batch ({batch_size} x {world} ranks)")
    return [order[b * glob + rank * batch_size : b * glob + (rank + 1) * batch_size] for b in range(n // glob)]


def _check_dataset(dataset: Dataset, conf: VOTrainConfig, what: str) -> None:
    if len(dataset) == 0:
        raise InputError(f"{what} set is empty")
    item = dataset[0]
    pairs = triple_pairs(conf.skip_ordering)
    if tuple(item["euler"].shape) != (len(pairs), 3):
        raise ValueError(f"{what} set yields {tuple(item['euler'].shape)} targets; skip_ordering={conf.skip_ordering} trains {len(pairs)} pairs")
    x = item["x"]
    w, h = conf.net.input_size
    if x.ndim != 4 or x.shape[1] != conf.net.in_channels or tuple(x.shape[-2:]) != (h, w):
        raise ValueError(f"{what} set yields x {tuple(x.shape)}; net wants (K, {conf.net.in_channels}, {h}, {w}) {conf.net.input} inputs")


INIT_MAY_DIFFER = ("target_mean", "target_std", "time_symmetric", "mirror_symmetric")  # net keys an init checkpoint brings with it


def initial_weights(conf: VOTrainConfig) -> tuple[VOTrainConfig, dict | None]:
    """``conf.init`` read (weights only): ``conf`` with the checkpoint's net config and its weights, or
    ``(conf, None)`` without one. An init whose architecture differs from ``conf.net`` is an `InputError`
    naming the keys."""
    if not conf.init:
        return conf, None
    path = Path(conf.init)
    if not path.is_file():
        raise InputError(f"init {path}: no such checkpoint")
    state = load_checkpoint(path, kind=CHECKPOINT_KIND, map_location="cpu")
    from advo.depth.engine.config import from_dict

    if not isinstance(state.get("net"), dict) or "model" not in state:
        raise InputError(f"init {path}: holds no VO net (expected a model.pt or an exported vo.pt)")
    net = from_dict(VONetConfig, state["net"], f"{path}: net config")
    mine, theirs = to_dict(conf.net), to_dict(net)
    differ = config_differences(theirs, mine, INIT_MAY_DIFFER)  # (a net config is flat: its keys are top-level)
    if differ:
        raise InputError(f"init {path}: another architecture than net ({', '.join(f'{k} {theirs.get(k)!r} != {mine.get(k)!r}' for k in differ[:3])})")
    return replace(conf, net=net), state["model"]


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
    if conf.mirror_augment:  # half the triples are read mirrored
        mirrored_e, mirrored_t = mirror_motion(euler, trans)
        euler, trans = np.concatenate([euler, mirrored_e]), np.concatenate([trans, mirrored_t])
    if conf.time_reversal:  # the heads also regress the backward readings
        euler, trans = backward_targets(euler, trans)
    mean, std = target_statistics(euler, trans)
    log.info("target normalisation: mean %s, std %s", [round(v, 5) for v in mean], [round(v, 5) for v in std])
    return replace(conf, net=replace(conf.net, target_mean=mean, target_std=std))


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


def pair_weights(conf: VOTrainConfig) -> torch.Tensor | None:
    """(P,) loss weight of every trained slot (with time reversal the backward slots repeat the forward ones'),
    or None when every weight is 1: ``skip_pair_weight`` on skip-ordering's (0, 2) pair."""
    if conf.skip_pair_weight == 1.0 or not conf.skip_ordering:
        return None
    forward = torch.tensor([conf.skip_pair_weight if pair == (0, 2) else 1.0 for pair in triple_pairs(True)])
    return torch.cat([forward, forward]) if conf.time_reversal else forward


def pair_loss(pred_euler, pred_trans, euler, trans, conf: VOTrainConfig):
    """`advo.vo.loss.pose_loss` over the trained pairs; with time reversal the targets gain the backward pairs
    and the loss (and its parts) is the mean of both directions, so it stays on the forward-only scale."""
    weights = pair_weights(conf)
    if not conf.time_reversal:
        return pose_loss(pred_euler, pred_trans, euler, trans, conf.alpha, weights)
    euler, trans = backward_targets(euler, trans)
    loss, parts = pose_loss(pred_euler, pred_trans, euler, trans, conf.alpha, weights)
    return loss / 2, {k: v / 2 for k, v in parts.items()}


def mirror_draw(seed: int, step: int, rank: int, n: int) -> torch.Tensor:
    """(n,) bool: which of a step's n triples are mirrored; a function of (seed, step, rank) alone, so a
    resumed run draws what the uninterrupted one did."""
    generator = torch.Generator().manual_seed((seed * 1_000_003 + step) * 64 + rank)
    return torch.rand(n, generator=generator) < 0.5


def mirrored_batch(batch: dict, flip: torch.Tensor, axis: float = 0.5) -> dict:
    """``batch`` with the triples where ``flip`` (B,) is True mirrored left-right: their frames ``x``
    (B, 3, C, H, W) mirrored about the column at ``axis`` of the width (`advo.vo.mirror.mirror_frames`) and their
    targets ``euler``/``trans`` (B, P, 3) mirrored (`advo.vo.geometry.mirror_motion`)."""
    x, euler, trans = batch["x"], batch["euler"], batch["trans"]
    if flip.shape != (len(x),):
        raise ValueError(f"mirrored_batch: expected a ({len(x)},) mask, got {tuple(flip.shape)}")
    mirrored_e, mirrored_t = mirror_motion(euler, trans)
    pick = flip.view(-1, *([1] * (x.ndim - 1)))
    target_pick = flip.view(-1, *([1] * (euler.ndim - 1)))
    return {**batch, "x": torch.where(pick, mirror_frames(x, axis), x), "euler": torch.where(target_pick, mirrored_e, euler),
            "trans": torch.where(target_pick, mirrored_t, trans)}


def train_step(model, batch: dict, pairs, optimizer, scaler, conf: VOTrainConfig, device: torch.device,
               precision: Precision) -> dict[str, torch.Tensor]:
    """One optimiser step on one batch; returns the detached loss parts (the loss is float32)."""
    x = batch["x"].to(device, non_blocking=True)
    euler, trans = batch["euler"].to(device), batch["trans"].to(device)
    optimizer.zero_grad(set_to_none=True)
    with precision.autocast():
        pred_euler, pred_trans = model(x, pairs)
    loss, parts = pair_loss(pred_euler, pred_trans, euler, trans, conf)
    scaler.scale(loss).backward()
    if conf.optim.grad_clip > 0:
        scaler.unscale_(optimizer)
        torch.nn.utils.clip_grad_norm_(model.parameters(), conf.optim.grad_clip)
    scaler.step(optimizer)
    scaler.update()
    return {"loss": loss.detach(), **parts}


@torch.inference_mode()
def evaluate(model: VONet, dataset: Dataset, conf: VOTrainConfig, device: torch.device,
             precision: Precision | None = None) -> dict[str, float]:
    """Mean loss (and its parts) over ``dataset``, weighted by batch size (``precision``: the run's)."""
    precision = precision or resolve_precision(conf.precision, device, conf.channels_last)
    model.eval()
    pairs = model_pairs(conf.net, conf.skip_ordering, conf.time_reversal)
    loader = DataLoader(dataset, batch_size=conf.batch_size, shuffle=False, num_workers=conf.data.num_workers)
    sums = {"loss": 0.0, "rot": 0.0, "trans": 0.0}
    n = 0
    for batch in loader:
        with precision.autocast():
            pred_euler, pred_trans = model(batch["x"].to(device), pairs)
        loss, parts = pair_loss(pred_euler, pred_trans, batch["euler"].to(device), batch["trans"].to(device), conf)
        b = len(batch["x"])
        for key, value in (("loss", loss), *parts.items()):
            sums[key] += float(value) * b
        n += b
    model.train()
    return {key: value / max(n, 1) for key, value in sums.items()}


def _step_scheduler(scheduler) -> None:
    with warnings.catch_warnings():
        # Legitimate here: an epoch whose batches were all done before a resume, or AMP skipping steps.
        warnings.filterwarnings("ignore", message=re.escape("Detected call of `lr_scheduler.step()` before `optimizer.step()`"))
        scheduler.step()


def _check_finite(loss: float, pos: Position) -> None:
    # Checked where the loss reaches the host anyway (log lines, epoch ends): no sync per step.
    if not math.isfinite(loss):
        raise FloatingPointError(f"non-finite training loss {loss} at step {pos.step} (lower optim.lr or set optim.grad_clip)")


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


def model_state(model, conf: VOTrainConfig, pos: Position, metrics: dict, inputs: dict | None = None) -> dict:
    """The net alone with what rebuilds it (``model.pt``, ``checkpoints/best.pt``); ``inputs`` as given to `train`."""
    state = {"kind": CHECKPOINT_KIND, "config": to_dict(conf), "net": to_dict(conf.net),
             "model": unwrap(model).state_dict(), "epoch": pos.epoch, "step": pos.step, "metrics": metrics}
    if inputs is not None:
        state["inputs"] = dict(inputs)
    return state


def _settles_median(conf: VOTrainConfig) -> bool:
    return conf.net.norm == "batch" and conf.norm_statistics == "median"


def settle_norm_statistics(model, train_set: Dataset, conf: VOTrainConfig, pairs, device: torch.device,
                           precision: Precision) -> None:
    """``norm_statistics: median`` of a BatchNorm net: its inference statistics from the median of those of
    MEDIAN_BATCHES training batches (`advo.vo.bn_statistics`), in an order of their own (the permutation of the
    epoch after the last), the same on every rank; otherwise nothing."""
    if not _settles_median(conf):
        return
    order = epoch_batches(len(train_set), conf.batch_size, conf.seed, conf.epochs)[:MEDIAN_BATCHES]

    def forward(net, batch):
        with precision.autocast():
            net(batch["x"].to(device), pairs)

    started = time.perf_counter()
    n = set_median_statistics(unwrap(model), (default_collate([train_set[i] for i in b]) for b in order), forward)
    log.info("BatchNorm statistics: medians over %d training batches (%.1f s)", n, time.perf_counter() - started)


def settled_copy(model, train_set: Dataset, conf: VOTrainConfig, pairs, device: torch.device, precision: Precision):
    """``model`` itself, or for ``norm_statistics: median`` a copy with its statistics settled (the model
    keeps training on its own)."""
    if not _settles_median(conf):
        return model
    import copy

    judged = copy.deepcopy(unwrap(model))
    settle_norm_statistics(judged, train_set, conf, pairs, device, precision)
    return judged


def freeze_start(fraction: float, total_steps: int) -> int | None:
    """The step from which BatchNorm's statistics are frozen (`VOTrainConfig.norm_freeze_fraction`), or None."""
    return round((1 - fraction) * total_steps) if fraction else None


def check_resume_config(state: dict, conf: VOTrainConfig, path, total_steps: int | None = None) -> None:
    """A resumed run must train what the checkpoint trained: only `RESUME_MAY_CHANGE` keys may differ, and
    ``norm_freeze_fraction`` / ``norm_statistics`` while neither the old nor the new freeze has begun (the
    path up to the checkpoint is then the same, and the statistics are settled later: a run can be forked
    at a checkpoint into twins that freeze, or settle their statistics, differently)."""
    diff = config_differences(state["config"], to_dict(conf), RESUME_MAY_CHANGE)
    settled_later = [k for k in ("norm_freeze_fraction", "norm_statistics") if k in diff]
    if settled_later and total_steps is not None:
        starts = [freeze_start(f, total_steps) for f in (state["config"].get("norm_freeze_fraction") or 0.0, conf.norm_freeze_fraction)]
        if all(start is None or start >= state["step"] for start in starts):
            diff = [k for k in diff if k not in settled_later]
    if diff:
        old, new = state["config"], to_dict(conf)

        def value(d: dict, key: str):
            for part in key.split("."):
                d = d.get(part) if isinstance(d, dict) else None
            return d

        shown = ", ".join(f"{k}: {value(old, k)!r} in the checkpoint, {value(new, k)!r} now" for k in diff[:3])
        raise InputError(f"{path}: cannot resume with another config ({shown})")
    if conf.epochs <= state["epoch"] and state["batch_in_epoch"] == 0:
        log.info("%s already finished %d epochs (config asks for %d)", path, state["epoch"], conf.epochs)


def restore(state: dict, model, optimizer, scheduler, scaler) -> Position:
    unwrap(model).load_state_dict(state["model"])
    optimizer.load_state_dict(state["optimizer"])
    scheduler.load_state_dict(state["scheduler"])
    if state.get("scaler"):
        scaler.load_state_dict(state["scaler"])
    set_rng_state(state["rng"])
    return Position(int(state["epoch"]), int(state["batch_in_epoch"]), int(state["step"]))


class _MetricsLog:
    """Appends JSON lines to OUT/metrics.jsonl (main rank only)."""

    def __init__(self, path: Path, enabled: bool):
        self.path, self.enabled = path, enabled

    def rewind(self, pos: Position) -> None:
        """Drop the lines a killed run wrote after its last checkpoint (``pos``), so that a resumed run
        does not log them twice: step lines beyond ``pos.step``, epoch lines beyond ``pos.epoch``."""
        if not (self.enabled and self.path.is_file()):
            return
        lines = [line for line in self.path.read_text().splitlines() if line.strip()]
        keep = []
        for line in lines:
            try:
                record = json.loads(line)
            except json.JSONDecodeError:  # a line cut by the kill
                continue
            if ("step" in record and record["step"] <= pos.step) or ("step" not in record and record.get("epoch", 0) <= pos.epoch):
                keep.append(line)
        if len(keep) != len(lines):
            atomic_write_text(self.path, "".join(line + "\n" for line in keep))

    def write(self, **record) -> None:
        if self.enabled:
            with open(self.path, "a") as handle:
                handle.write(json.dumps({k: (round(v, 8) if isinstance(v, float) else v) for k, v in record.items()}) + "\n")


def _epoch_loader(train_set: Dataset, conf: VOTrainConfig, pos: Position, dist_info, device: torch.device) -> DataLoader:
    """The rest of epoch ``pos.epoch`` (its first ``pos.batch`` batches are done) for this rank."""
    batches = epoch_batches(len(train_set), conf.batch_size, conf.seed, pos.epoch, dist_info.rank, dist_info.world_size)
    return DataLoader(train_set, batch_sampler=batches[pos.batch :], num_workers=conf.data.num_workers,
                      worker_init_fn=worker_seed_fn(conf.seed + pos.epoch), pin_memory=device.type == "cuda")


def _reference_loss(train_set: Dataset, conf: VOTrainConfig) -> float | None:
    """`constant_loss` of the training targets, or None for a dataset that does not expose them."""
    from advo.vo.dataset import dataset_targets

    try:
        euler, trans = dataset_targets(train_set)
    except TypeError:
        return None
    return constant_loss(euler, trans, conf) if len(euler) else None


def _record_epoch(record: dict, metrics: dict, metrics_log: _MetricsLog, conf: VOTrainConfig) -> bool:
    """Log an epoch's summary into ``metrics`` and metrics.jsonl; True when the validation loss improved."""
    metrics["last"] = record
    improved = "val_loss" in record and record["val_loss"] < metrics.get("best_val_loss", math.inf)
    if improved:
        metrics["best_val_loss"] = record["val_loss"]
    metrics_log.write(**record)
    lr = f"{record['lr']:.3g}" + (f" -> {record['lr_end']:.3g}" if "lr_end" in record else "")
    log.info("vo epoch %d/%d: train loss %.5g%s (%.1f s, lr %s)", record["epoch"], conf.epochs, record.get("train_loss", math.nan),
             f", val loss {record['val_loss']:.5g}" if "val_loss" in record else "", record["seconds"], lr)
    return improved


def train(conf: VOTrainConfig, train_set: Dataset, out_dir, val_set: Dataset | None = None, resume: bool = False,
          max_steps: int | None = None, write_config: Callable[[VOTrainConfig], object] | None = None,
          inputs: dict | None = None) -> Path:
    """Train (or, with ``resume``, continue ``OUT/checkpoints/last.pt``); returns the path of ``OUT/model.pt``.

    train_set / val_set: datasets of triples (`advo.vo.dataset.TripleDataset` contract) at the net's input
    size with ``conf.skip_ordering``'s pairs. ``max_steps`` stops early, right after a checkpoint, once
    that many optimiser steps are done in total (an interruption on purpose, for tests and smoke runs);
    it then returns the path of ``checkpoints/last.pt``. ``write_config``: called with the resolved
    config (precision, target statistics) instead of saving it as ``OUT/config.yaml``, for a caller that
    saves it inside a config of its own (`advo vo train`'s stage config). ``inputs``: a JSON-able
    description of how the frames were made, stored in every checkpoint as ``state["inputs"]``.
    """
    from tqdm import tqdm

    out_dir = Path(out_dir)
    last = training_checkpoint(out_dir, resume)
    best, final = out_dir / "checkpoints" / "best.pt", out_dir / "model.pt"
    device = resolve_device(conf.device)
    precision = resolve_precision(conf.precision, device, conf.channels_last)
    conf = replace(conf, precision=precision.name)  # saved resolved: a resume must keep the precision
    dist_info = init_distributed(device)
    set_cpu_threads(conf.cpu_threads)
    if conf.deterministic:
        set_deterministic(True)
    seed_everything(conf.seed + dist_info.rank)
    _check_dataset(train_set, conf, "training")
    for copies, repeat, what in ((conf.turn_copies, with_turns_repeated, "turning"),
                                 (conf.near_turn_copies, with_near_turns_repeated, "near turning")):
        before = len(train_set)
        train_set = repeat(train_set, copies)
        if copies:
            log.info("%s triples x %d more: %d -> %d training triples", what, copies, before, len(train_set))
    conf, init_weights = initial_weights(conf)  # a fine-tune keeps the init's target statistics
    conf = with_target_statistics(conf, train_set)
    if conf.time_reversal:
        conf = replace(conf, net=replace(conf.net, time_symmetric=True))
    if conf.mirror_augment:
        conf = replace(conf, net=replace(conf.net, mirror_symmetric=True))
    reference_loss = _reference_loss(train_set, conf)
    if val_set is not None:
        _check_dataset(val_set, conf, "validation")

    model = build_net(conf.net)
    if init_weights is not None:
        model.load_state_dict(init_weights)  # (a float16 export is cast to the net's float32)
        log.info("fine-tuning from %s", conf.init)
    model = precision.to_memory_format(model.to(device))
    optimizer = build_optimizer(model, conf.optim)
    steps_per_epoch = len(epoch_batches(len(train_set), conf.batch_size, conf.seed, 0, dist_info.rank, dist_info.world_size))
    total_steps = steps_per_epoch * conf.epochs
    scheduler = build_scheduler(optimizer, conf.optim, total_steps)
    per_step = conf.optim.schedule == "cosine"
    freeze_step = freeze_start(conf.norm_freeze_fraction, total_steps)
    scaler = precision.grad_scaler()
    pos, metrics = Position(), {"best_val_loss": math.inf}
    if resume:
        state = load_checkpoint(last, kind=CHECKPOINT_KIND, map_location=device)
        check_resume_config(state, conf, last, total_steps)
        pos = restore(state, model, optimizer, scheduler, scaler)
        metrics = dict(state.get("metrics") or metrics)
        log.info("resumed %s at epoch %d, batch %d, step %d", last, pos.epoch, pos.batch, pos.step)
    ddp_model = wrap_ddp(model, device)
    pairs = model_pairs(conf.net, conf.skip_ordering, conf.time_reversal)
    metrics_log = _MetricsLog(out_dir / "metrics.jsonl", dist_info.is_main)
    if resume:
        metrics_log.rewind(pos)
    if dist_info.is_main:
        out_dir.mkdir(parents=True, exist_ok=True)
        if write_config is None:
            save_config(conf, out_dir / "config.yaml")
        else:
            write_config(conf)

    def save(path: Path, full: bool = True, net=None) -> None:
        if dist_info.is_main:
            state = (checkpoint_state(model, optimizer, scheduler, scaler, conf, pos, metrics, inputs) if full
                     else model_state(net or model, conf, pos, metrics, inputs))
            save_checkpoint(path, state)
        barrier()

    model.train()
    while pos.epoch < conf.epochs:
        loader = _epoch_loader(train_set, conf, pos, dist_info, device)
        lr = optimizer.param_groups[0]["lr"]
        # Running sums stay on the device: no host sync per step, one all-reduce per log line / epoch.
        sums = {k: torch.zeros((), device=device) for k in ("loss", "rot", "trans")}
        count, started = 0, time.perf_counter()
        bar = tqdm(loader, total=len(loader), desc=f"vo epoch {pos.epoch + 1}/{conf.epochs}",
                   disable=None if dist_info.is_main else True, leave=False)
        for batch in bar:
            if freeze_step is not None:  # per step: evaluate() and a resume put the net back in train mode
                if pos.step == freeze_step:
                    settle_norm_statistics(model, train_set, conf, pairs, device, precision)
                freeze_batchnorm(model, pos.step >= freeze_step)
            if conf.mirror_augment:
                batch = mirrored_batch(batch, mirror_draw(conf.seed, pos.step, dist_info.rank, len(batch["x"])), conf.mirror_axis)
            parts = train_step(ddp_model, batch, pairs, optimizer, scaler, conf, device, precision)
            if per_step:
                _step_scheduler(scheduler)
            pos.batch += 1
            pos.step += 1
            for key, value in parts.items():
                sums[key] += value.float()
            count += 1
            if conf.log_every and pos.step % conf.log_every == 0:
                values = {k: float(all_reduce_mean(v.float())) for k, v in parts.items()}
                _check_finite(values["loss"], pos)
                bar.set_postfix(loss=f"{values['loss']:.4g}")
                metrics_log.write(step=pos.step, epoch=pos.epoch, lr=optimizer.param_groups[0]["lr"], **values)
            stop = max_steps is not None and pos.step >= max_steps
            if stop or (conf.checkpoint_every and pos.step % conf.checkpoint_every == 0):
                _check_finite(float(all_reduce_mean(sums["loss"])), pos)  # never checkpoint NaN weights
                save(last)
            if stop:
                bar.close()
                log.info("stopped after %d steps (max_steps); resume from %s", pos.step, last)
                return last
        bar.close()
        if not per_step:
            _step_scheduler(scheduler)
        pos.epoch, pos.batch = pos.epoch + 1, 0
        # lr: the epoch's first step's; a per-step schedule also records where the epoch left it
        record = {"epoch": pos.epoch, "lr": lr, **({"lr_end": optimizer.param_groups[0]["lr"]} if per_step else {}),
                  "seconds": round(time.perf_counter() - started, 3),
                  **({f"train_{k}": float(all_reduce_mean(v)) / count for k, v in sums.items()} if count else {})}
        if count:
            _check_finite(record["train_loss"], pos)
        judged = model  # what validation scores and best.pt keeps: the net as inference will read it
        if val_set is not None and dist_info.is_main:
            if freeze_step is None or pos.step <= freeze_step:  # not yet settled: median statistics on a copy
                judged = settled_copy(model, train_set, conf, pairs, device, precision)
            record.update({f"val_{k}": v for k, v in evaluate(judged, val_set, conf, device, precision).items()})
        improved = _record_epoch(record, metrics, metrics_log, conf)
        # the first epoch's mean carries the start's high losses: judged from the second (or a run's only) one
        if reference_loss and pos.epoch >= min(2, conf.epochs) and record.get("train_loss", 0.0) > FLAT_LOSS_FRACTION * reference_loss:
            log.warning("vo epoch %d: training loss %.4g is %.0f %% of the loss of predicting each pair's mean motion "
                        "whatever the input (%.4g): the net is not reading its frames; retrain with another seed or with "
                        "BatchNorm in the conv blocks (net.norm=batch trained the collapsed runs of the mini benchmark, "
                        "a longer warm-up only moved the collapse to another seed: BENCHMARKS.md)", pos.epoch, record["train_loss"],
                        100 * record["train_loss"] / reference_loss, reference_loss)
        save(last)
        if improved:
            save(best, full=False, net=judged)
    if freeze_step is None:  # with a freeze, the statistics were settled when it began
        settle_norm_statistics(model, train_set, conf, pairs, device, precision)
    save(final, full=False)
    return final
