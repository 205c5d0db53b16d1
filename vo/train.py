"""AD-VO training over a Dataset of triples (`advo.vo.dataset.TripleDataset`): the loop.

    conf = resolve_config(VOTrainConfig, config_path("ad-vo"), {"optim.lr": 1e-4})
    model_pt = train(conf, ConcatDataset([...]), "runs/ad-vo", val_set=..., resume=False)

The config is `advo.vo.train_config.VOTrainConfig`, the loss `advo.vo.objective`, what is saved and how a
resume reads it `advo.vo.checkpointing`; the infrastructure is the depth stage's (`advo.depth.engine`).

- ``OUT/checkpoints/last.pt`` every ``checkpoint_every`` steps and after every epoch; ``OUT/model.pt`` at
  the end and ``OUT/checkpoints/best.pt`` (lowest validation loss, when there is a validation set);
  ``OUT/config.yaml`` is the resolved config (unless the caller saves its own), ``OUT/metrics.jsonl`` the
  log (`advo.vo.metrics_log`).
- Exact resume: the batch order of epoch e is a permutation seeded by (seed, e), so a resumed run
  skips the batches already done and continues bit for bit (CPU, ``deterministic: true``).
- Precision (`advo.depth.engine.precision`): ``precision: auto`` is bf16 autocast on CPUs with AMX/AVX512-BF16,
  fp16 AMP (+ GradScaler) on CUDA, else fp32; saved resolved, so a resume keeps it. The loss, weights
  and optimiser state stay float32; channels_last (NHWC) unless the config turns it off.
- DDP under torchrun: every rank takes its slice of each global batch (batch_size per rank, the last
  incomplete global batch dropped so ranks stay in step); rank 0 validates and writes.
"""
from __future__ import annotations

import logging
import math
import re
import time
import warnings
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import torch
from torch.utils.data import DataLoader, Dataset

from advo.depth.engine.checkpoint import load_checkpoint, save_checkpoint, training_checkpoint
from advo.depth.engine.config import save_config
from advo.depth.engine.determinism import seed_everything, set_deterministic, worker_seed_fn
from advo.depth.engine.device import resolve_device, set_cpu_threads
from advo.depth.engine.distributed import all_reduce_mean, barrier, init_distributed, wrap_ddp
from advo.depth.engine.precision import Precision, resolve_precision
from advo.depth.engine.schedules import WarmupCosine
from advo.depth.errors import InputError
from advo.vo.checkpointing import Position, check_resume_config, checkpoint_state, model_state, restore
from advo.vo.metrics_log import MetricsLog
from advo.vo.network import VONet, build_net
from advo.vo.objective import FLAT_LOSS_FRACTION, constant_loss, model_pairs, pair_loss, with_target_statistics
from advo.vo.targets import triple_pairs
from advo.vo.train_config import CHECKPOINT_KIND, DataConfig, OptimConfig, VOTrainConfig  # noqa: F401  (the config's names, for callers of this module)

log = logging.getLogger(__name__)


def build_optimizer(model: torch.nn.Module, conf: OptimConfig) -> torch.optim.Optimizer:
    return torch.optim.Adam(model.parameters(), lr=conf.lr, weight_decay=conf.weight_decay)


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


def _warn_if_flat(record: dict, reference_loss: float | None, conf: VOTrainConfig) -> None:
    """Warn when an epoch's training loss is still about that of a net that does not read its frames.
    The first epoch's mean carries the start's high losses: judged from the second (or a run's only) one."""
    if not reference_loss or record["epoch"] < min(2, conf.epochs) or record.get("train_loss", 0.0) <= FLAT_LOSS_FRACTION * reference_loss:
        return
    log.warning("vo epoch %d: training loss %.4g is %.0f %% of the loss of predicting each pair's mean motion "
                "whatever the input (%.4g): the net is not reading its frames; retrain with another seed or with "
                "BatchNorm in the conv blocks (net.norm=batch)", record["epoch"], record["train_loss"],
                100 * record["train_loss"] / reference_loss, reference_loss)


def _record_epoch(record: dict, metrics: dict, metrics_log: MetricsLog, conf: VOTrainConfig) -> bool:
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


def resolved_config(conf: VOTrainConfig, train_set: Dataset, precision: Precision) -> VOTrainConfig:
    """``conf`` as the run trains it and saves it: precision resolved, target statistics of ``train_set``
    (``normalise_targets``), the net marked time-symmetric (``time_reversal``)."""
    conf = with_target_statistics(replace(conf, precision=precision.name), train_set)
    return replace(conf, net=replace(conf.net, time_symmetric=True)) if conf.time_reversal else conf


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
    dist_info = init_distributed(device)
    set_cpu_threads(conf.cpu_threads)
    if conf.deterministic:
        set_deterministic(True)
    seed_everything(conf.seed + dist_info.rank)
    _check_dataset(train_set, conf, "training")
    conf = resolved_config(conf, train_set, precision)  # saved resolved: a resume must keep the precision
    reference_loss = _reference_loss(train_set, conf)
    if val_set is not None:
        _check_dataset(val_set, conf, "validation")

    model = precision.to_memory_format(build_net(conf.net).to(device))
    optimizer = build_optimizer(model, conf.optim)
    steps_per_epoch = len(epoch_batches(len(train_set), conf.batch_size, conf.seed, 0, dist_info.rank, dist_info.world_size))
    scheduler = build_scheduler(optimizer, conf.optim, steps_per_epoch * conf.epochs)
    per_step = conf.optim.schedule == "cosine"
    scaler = precision.grad_scaler()
    pos, metrics = Position(), {"best_val_loss": math.inf}
    if resume:
        state = load_checkpoint(last, kind=CHECKPOINT_KIND, map_location=device)
        check_resume_config(state, conf, last)
        pos = restore(state, model, optimizer, scheduler, scaler)
        metrics = dict(state.get("metrics") or metrics)
        log.info("resumed %s at epoch %d, batch %d, step %d", last, pos.epoch, pos.batch, pos.step)
    ddp_model = wrap_ddp(model, device)
    pairs = model_pairs(conf.net, conf.skip_ordering, conf.time_reversal)
    metrics_log = MetricsLog(out_dir / "metrics.jsonl", dist_info.is_main)
    if resume:
        metrics_log.rewind(pos.step, pos.epoch)
    if dist_info.is_main:
        out_dir.mkdir(parents=True, exist_ok=True)
        if write_config is None:
            save_config(conf, out_dir / "config.yaml")
        else:
            write_config(conf)

    def save(path: Path, full: bool = True) -> None:
        if dist_info.is_main:
            save_checkpoint(path, checkpoint_state(model, optimizer, scheduler, scaler, conf, pos, metrics, inputs) if full
                            else model_state(model, conf, pos, metrics, inputs))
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
        if val_set is not None and dist_info.is_main:
            record.update({f"val_{k}": v for k, v in evaluate(model, val_set, conf, device, precision).items()})
        improved = _record_epoch(record, metrics, metrics_log, conf)
        _warn_if_flat(record, reference_loss, conf)
        save(last)
        if improved:
            save(best, full=False)
    save(final, full=False)
    return final
