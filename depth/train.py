"""Training loop of the disparity network (Godard et al. 2017), as small functions over a Dataset.

Dataset contract: ``len(ds)`` samples; ``ds[i] -> {"left": (3, H, W), "right": (3, H, W)}`` float32
RGB in [0, 1] of a rectified stereo pair, already at the training size (``conf.height``,
``conf.width``). `advo.pipeline.data.stereo_pairs.StereoPairDataset` is the implementation over KITTI layouts
and the synthetic world; any other object honouring the contract works.

`train(conf, dataset, out_dir)` writes::

    out_dir/checkpoints/last.pt   full state after every epoch (atomic; --resume reads it)
    out_dir/model.pt              the final network alone (what inference loads; same "depth" kind)
    out_dir/history.jsonl         one JSON line of mean loss terms per epoch
    out_dir/tensorboard/          when conf.tensorboard and tensorboard is installed

Exact resume: the sampler order is a function of (seed, epoch), the augmentation draws of
(seed, epoch, step, rank), and the model, optimiser, scheduler, grad-scaler and RNG states are in the
checkpoint, so on CPU with ``deterministic: true`` an interrupted run resumed with ``resume=True``
ends bit-identical to an uninterrupted one. Multi-GPU (or multi-process CPU) through torchrun: each
rank gets a `DistributedSampler` shard; gradients are averaged by DDP; rank 0 writes the files.

Precision (`advo.depth.engine.precision`): ``conf.precision`` is resolved once (``auto``: bf16 autocast on
CPUs with AMX/AVX512-BF16, fp16 AMP on CUDA, else fp32) and the resolved name is what the checkpoint
and config record, so a resume that would run another precision is refused. Weights, optimiser state
and the loss stay float32.
"""
from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, DistributedSampler
from tqdm import tqdm

from advo.depth.augment import AugmentConfig, augment_pair
from advo.depth.engine import distributed as dist
from advo.depth.engine.atomic import atomic_write_text
from advo.depth.engine.checkpoint import load_checkpoint, rng_state, save_checkpoint, set_rng_state, training_checkpoint
from advo.depth.engine.config import config_differences, to_dict
from advo.depth.engine.determinism import seed_everything, set_deterministic, worker_seed_fn
from advo.depth.engine.device import resolve_device, set_cpu_threads
from advo.depth.engine.precision import PRECISIONS, Precision, resolve_precision
from advo.depth.engine.schedules import LR_SCHEDULES, WarmupCosine
from advo.depth.errors import InputError
from advo.depth.losses.total import LossConfig, monodepth_loss
from advo.depth.networks.model import DepthNetConfig, build_model

log = logging.getLogger(__name__)


CHECKPOINT_KIND = "depth"
# The recipe of the shipped depth weights (package data): a `DepthTrainConfig` YAML for `resolve_config`.
SHIPPED_CONFIG = Path(__file__).resolve().parent / "configs" / "shipped.yaml"


@dataclass(frozen=True)
class DepthTrainConfig:
    """Everything the trainer needs; defaults are Godard's (VGG, 512x256, Adam 1e-4, batch 8, 50 epochs)."""

    model: DepthNetConfig = field(default_factory=DepthNetConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    width: int = 512  # training (and inference) input size
    height: int = 256
    epochs: int = 50
    batch_size: int = 8  # per process
    lr: float = 1e-4
    lr_decay_at: tuple[float, ...] = (0.6, 0.8)  # fractions of all steps where lr is multiplied by lr_decay
    lr_decay: float = 0.5
    lr_schedule: str = "step"  # step: Godard's decays at lr_decay_at | cosine: linear warm-up, then cosine to 0
    warmup_fraction: float = 0.05  # cosine only: fraction of all steps of linear warm-up from 0
    max_steps_per_epoch: int | None = None  # cap for quick runs (None: the whole dataset each epoch)
    init_weights: str | None = None  # a trained depth checkpoint whose network this run starts from (fine-tuning)
    seed: int = 0
    deterministic: bool = False  # deterministic kernels (exact resume on CPU)
    device: str = "auto"  # auto | cpu | cuda | cuda:N
    precision: str = "auto"  # auto | fp32 | bf16 | fp16 (`advo.depth.engine.precision`); saved resolved
    channels_last: bool = True  # NHWC for the net and its inputs, every precision (`advo.depth.engine.precision`)
    num_workers: int = 2
    cpu_threads: int = 0  # 0: torch's default
    tensorboard: bool = False
    log_every: int = 50  # steps between TensorBoard scalars

    def __post_init__(self) -> None:
        checks = [("width", self.width >= 8), ("height", self.height >= 8), ("epochs", self.epochs >= 1),
                  ("batch_size", self.batch_size >= 1), ("lr", self.lr > 0), ("lr_decay", self.lr_decay > 0),
                  ("lr_decay_at", all(0 < f < 1 for f in self.lr_decay_at)), ("num_workers", self.num_workers >= 0),
                  ("max_steps_per_epoch", self.max_steps_per_epoch is None or self.max_steps_per_epoch >= 1),
                  ("log_every", self.log_every >= 1), ("precision", self.precision in PRECISIONS),
                  ("lr_schedule", self.lr_schedule in LR_SCHEDULES), ("warmup_fraction", 0 <= self.warmup_fraction < 1)]
        for name, ok in checks:
            if not ok:
                raise InputError(f"train.{name}: invalid value {getattr(self, name)!r}")


def make_optimizer(model: torch.nn.Module, conf: DepthTrainConfig) -> torch.optim.Optimizer:
    return torch.optim.Adam(model.parameters(), lr=conf.lr)


def make_scheduler(optimizer: torch.optim.Optimizer, total_steps: int, conf: DepthTrainConfig) -> torch.optim.lr_scheduler.LRScheduler:
    """Stepped every iteration. step (Godard's): lr * lr_decay at each fraction of ``total_steps``;
    cosine: linear warm-up over ``warmup_fraction`` of the steps, then cosine annealing to 0 at the end
    (a short budget spends more of its steps at a high rate than with late step decays)."""
    if conf.lr_schedule == "cosine":
        return torch.optim.lr_scheduler.LambdaLR(optimizer, WarmupCosine(int(conf.warmup_fraction * total_steps), total_steps))
    milestones = sorted({int(f * total_steps) for f in conf.lr_decay_at})
    return torch.optim.lr_scheduler.MultiStepLR(optimizer, milestones=milestones, gamma=conf.lr_decay)


def step_generator(seed: int, epoch: int, step: int, rank: int) -> torch.Generator:
    """The augmentation RNG of one step: a pure function of (seed, epoch, step, rank)."""
    state = np.random.SeedSequence([seed, epoch, step, rank]).generate_state(2)
    return torch.Generator().manual_seed(int(state[0]) << 32 | int(state[1]))


def check_sample(sample: Any, conf: DepthTrainConfig) -> None:
    """Raise InputError unless ``sample`` follows the Dataset contract at the training size."""
    want = (3, conf.height, conf.width)
    if not isinstance(sample, dict) or "left" not in sample or "right" not in sample:
        raise InputError("dataset: samples must be dicts with 'left' and 'right' tensors")
    for key in ("left", "right"):
        if not isinstance(sample[key], torch.Tensor) or tuple(sample[key].shape) != want:
            shape = tuple(sample[key].shape) if isinstance(sample[key], torch.Tensor) else type(sample[key]).__name__
            raise InputError(f"dataset: sample[{key!r}] is {shape}, expected a tensor of shape {want}")


def make_loader(dataset: Dataset, conf: DepthTrainConfig, info: dist.DistInfo, device: torch.device) -> tuple[DataLoader, DistributedSampler]:
    """Shuffled loader; the order is a function of (seed, epoch) via `DistributedSampler.set_epoch`."""
    sampler = DistributedSampler(dataset, num_replicas=info.world_size, rank=info.rank, shuffle=True, seed=conf.seed)
    loader = DataLoader(dataset, batch_size=conf.batch_size, sampler=sampler, num_workers=conf.num_workers,
                        pin_memory=device.type == "cuda", worker_init_fn=worker_seed_fn(conf.seed),
                        persistent_workers=conf.num_workers > 0, drop_last=False)
    return loader, sampler


def epoch_steps(loader: DataLoader, conf: DepthTrainConfig) -> int:
    """Optimisation steps per epoch: the loader's batches, capped by ``max_steps_per_epoch``."""
    return len(loader) if conf.max_steps_per_epoch is None else min(len(loader), conf.max_steps_per_epoch)


def train_step(model: torch.nn.Module, left: torch.Tensor, right: torch.Tensor, optimizer: torch.optim.Optimizer,
               scaler: torch.amp.GradScaler, conf: DepthTrainConfig, precision: Precision,
               generator: torch.Generator) -> dict[str, torch.Tensor]:
    """One optimisation step on a batch (B, 3, H, W) x2; returns the detached loss terms.

    Only the network runs under autocast; the loss (warps, SSIM) is float32 (`monodepth_loss`).
    """
    left, right = augment_pair(left, right, conf.augment, generator)
    with precision.autocast():
        disps = model(precision.to_memory_format(left))
    loss, parts = monodepth_loss(left, right, disps, conf.loss)
    optimizer.zero_grad(set_to_none=True)
    scaler.scale(loss).backward()
    scaler.step(optimizer)
    scaler.update()
    return parts


def train_epoch(model, loader, sampler, optimizer, scheduler, scaler, conf: DepthTrainConfig, device: torch.device,
                precision: Precision, info: dist.DistInfo, epoch: int, step: int, writer=None) -> tuple[dict[str, float], int, int]:
    """One epoch; returns (mean loss terms over ranks, global step after it, samples seen by this rank)."""
    sampler.set_epoch(epoch)
    model.train()
    sums: dict[str, torch.Tensor] = {}
    steps = epoch_steps(loader, conf)
    samples = 0
    bar = tqdm(loader, total=steps, desc=f"epoch {epoch + 1}/{conf.epochs}", leave=False,
               disable=None if info.is_main else True)
    for i, batch in enumerate(bar):
        if i >= steps:
            break
        left = batch["left"].to(device, non_blocking=True)
        right = batch["right"].to(device, non_blocking=True)
        parts = train_step(model, left, right, optimizer, scaler, conf, precision, step_generator(conf.seed, epoch, i, info.rank))
        scheduler.step()
        step += 1
        samples += left.shape[0]
        for name, value in parts.items():
            sums[name] = sums[name] + value if name in sums else value
        if writer is not None and step % conf.log_every == 0:
            for name, value in parts.items():
                writer.add_scalar(f"loss/{name}", float(value), step)
            writer.add_scalar("lr", optimizer.param_groups[0]["lr"], step)
    bar.close()
    means = {name: float(dist.all_reduce_mean(value / max(steps, 1))) for name, value in sums.items()}
    return means, step, samples


def open_writer(conf: DepthTrainConfig, out_dir: Path, info: dist.DistInfo):
    """A TensorBoard SummaryWriter on rank 0 when asked and installed; None otherwise (with a warning)."""
    if not conf.tensorboard or not info.is_main:
        return None
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        log.warning("tensorboard is not installed (pip install tensorboard): logging to history.jsonl only")
        return None
    return SummaryWriter(str(out_dir / "tensorboard"))


def checkpoint_state(model, optimizer, scheduler, scaler, conf: DepthTrainConfig, epoch: int, step: int,
                     history: list[dict], meta: dict) -> dict[str, Any]:
    """The checkpoint dict (see `advo.depth.engine.checkpoint`); ``model_config`` and ``input_size`` let
    inference rebuild the network from the file alone."""
    return {
        "kind": CHECKPOINT_KIND, "config": to_dict(conf), "model_config": to_dict(conf.model),
        "input_size": [conf.width, conf.height], "model": dist.unwrap(model).state_dict(),
        "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(),
        "scaler": scaler.state_dict() if scaler.is_enabled() else None, "epoch": epoch, "step": step,
        "rng": rng_state(), "metrics": history[-1] if history else {}, "history": history, "meta": meta,
    }


def model_state(model, conf: DepthTrainConfig, epoch: int, step: int, history: list[dict], meta: dict) -> dict[str, Any]:
    """The inference-only checkpoint (no optimiser): what `DisparityPredictor.from_checkpoint` needs."""
    return {"kind": CHECKPOINT_KIND, "config": to_dict(conf), "model_config": to_dict(conf.model),
            "input_size": [conf.width, conf.height], "model": dist.unwrap(model).state_dict(),
            "epoch": epoch, "step": step, "metrics": history[-1] if history else {}, "history": history, "meta": meta}


def load_init_weights(model: torch.nn.Module, path: str | Path) -> None:
    """Start ``model`` from the network of a trained depth checkpoint (a training run's or an exported one, any
    float dtype); its architecture must be ``model``'s. Raises `InputError` naming the file."""
    state = load_checkpoint(path, kind=CHECKPOINT_KIND)
    try:
        model.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in state["model"].items()})
    except (KeyError, RuntimeError) as exc:
        raise InputError(f"{path}: its network does not match train.model ({str(exc).strip().splitlines()[0][:160]})") from None


def restore(path: Path, model, optimizer, scheduler, scaler, conf: DepthTrainConfig) -> tuple[int, int, list[dict]]:
    """Load a full checkpoint into the training objects; returns (epochs done, global step, history)."""
    state = load_checkpoint(path, kind=CHECKPOINT_KIND)
    if "optimizer" not in state:
        raise InputError(f"{path}: holds no training state (an exported model?), cannot resume from it")
    changed = config_differences(state["config"], to_dict(conf))
    if changed:
        raise InputError(f"{path}: was trained with another config (differs in {', '.join(changed)}); resume with the run's own config")
    dist.unwrap(model).load_state_dict(state["model"])
    optimizer.load_state_dict(state["optimizer"])
    scheduler.load_state_dict(state["scheduler"])
    if state.get("scaler") is not None and scaler.is_enabled():
        scaler.load_state_dict(state["scaler"])
    set_rng_state(state["rng"])
    return int(state["epoch"]), int(state["step"]), list(state.get("history", []))


def train(conf: DepthTrainConfig, dataset: Dataset, out_dir: str | Path, resume: bool = False,
          meta: dict | None = None, on_epoch_end: Callable[[int, dict], None] | None = None) -> Path:
    """Train (or resume) and return the path of the final ``model.pt``.

    meta: plain values stored in every checkpoint (e.g. the training rig's baseline and fx/W).
    on_epoch_end(epoch_index, metrics): called on every rank after the epoch's checkpoint is written.
    """
    out_dir = Path(out_dir)
    ckpt_path = training_checkpoint(out_dir, resume)
    if len(dataset) == 0:
        raise InputError("dataset: no stereo pairs to train on")
    check_sample(dataset[0], conf)
    set_cpu_threads(conf.cpu_threads)
    set_deterministic(conf.deterministic)
    device = resolve_device(conf.device)
    precision = resolve_precision(conf.precision, device, conf.channels_last)
    conf = replace(conf, precision=precision.name)  # saved resolved: a resume must keep the precision
    info = dist.init_distributed(device)
    seed_everything(conf.seed)
    model = build_model(conf.model, load_encoder_weights=not resume and not conf.init_weights)
    if conf.init_weights and not resume:  # resume: the weights come from the run's own checkpoint
        load_init_weights(model, conf.init_weights)
    model = model.to(device)
    model = precision.to_memory_format(model)
    loader, sampler = make_loader(dataset, conf, info, device)
    steps_per_epoch = epoch_steps(loader, conf)
    optimizer = make_optimizer(model, conf)
    scheduler = make_scheduler(optimizer, steps_per_epoch * conf.epochs, conf)
    scaler = precision.grad_scaler()
    start_epoch, step, history = 0, 0, []
    if resume:
        start_epoch, step, history = restore(ckpt_path, model, optimizer, scheduler, scaler, conf)
        log.info("resuming %s after epoch %d (step %d)", ckpt_path, start_epoch, step)
    model = dist.wrap_ddp(model, device)
    writer = open_writer(conf, out_dir, info)
    meta = dict(meta or {})
    log.info("training %s on %d pairs at %dx%d, %d epoch(s) x %d step(s), batch %d x %d process(es), device %s, %s",
             conf.model.encoder, len(dataset), conf.width, conf.height, conf.epochs, steps_per_epoch,
             conf.batch_size, info.world_size, device, precision.name)
    try:
        for epoch in range(start_epoch, conf.epochs):
            start = time.perf_counter()
            means, step, samples = train_epoch(model, loader, sampler, optimizer, scheduler, scaler, conf, device, precision,
                                               info, epoch, step, writer)
            seconds = time.perf_counter() - start
            record = {"epoch": epoch + 1, "step": step, **means, "lr": optimizer.param_groups[0]["lr"],
                      "images_per_s": samples * info.world_size / max(seconds, 1e-9), "seconds": seconds}
            history.append(record)
            if info.is_main:
                save_checkpoint(ckpt_path, checkpoint_state(model, optimizer, scheduler, scaler, conf, epoch + 1, step, history, meta))
                atomic_write_text(out_dir / "history.jsonl", "".join(json.dumps(r) + "\n" for r in history))
                if writer is not None:
                    for name in ("total", "appearance", "smoothness", "consistency", "images_per_s"):
                        writer.add_scalar(f"epoch/{name}", record[name], epoch + 1)
                log.info("epoch %d/%d  loss %.4f (appearance %.4f, smoothness %.4f, lr-consistency %.4f)  lr %.2e  %.1f img/s",
                         epoch + 1, conf.epochs, means["total"], means["appearance"], means["smoothness"],
                         means["consistency"], record["lr"], record["images_per_s"])
            dist.barrier()
            if on_epoch_end is not None:
                on_epoch_end(epoch, record)
        final = out_dir / "model.pt"
        if info.is_main:
            save_checkpoint(final, model_state(model, conf, conf.epochs, step, history, meta))
        dist.barrier()
        return final
    finally:
        if writer is not None:
            writer.close()
