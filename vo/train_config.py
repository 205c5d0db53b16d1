"""The AD-VO training config: `VOTrainConfig` (with `OptimConfig`, `DataConfig`), frozen, defaults the paper's.

    conf = resolve_config(VOTrainConfig, config_path("ad-vo"), {"optim.lr": 1e-4})

Paper defaults (../shared/ADVO.md): loss alpha * L_R + L_T with alpha = 350 over the pairs 21, 32 (+ 31 with
skip-ordering), Adam lr 1e-5 halved every 5 epochs, 30 epochs, train on 00-07. Options beyond the paper, off
by default (the shipped weights' recipe turns them on: ``vo/configs/shipped.yaml``): ``normalise_targets``,
``time_reversal``, ``optim.schedule: cosine``, ``net.norm: batch``.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field

from advo.depth.engine.precision import PRECISIONS
from advo.depth.engine.ranges import check_ranges
from advo.depth.engine.schedules import LR_SCHEDULES
from advo.depth.errors import InputError
from advo.vo.network import VONetConfig

KITTI_TRAIN = ("00", "01", "02", "03", "04", "05", "06", "07")
KITTI_TEST = ("08", "09", "10")
CHECKPOINT_KIND = "vo"


@dataclass(frozen=True)
class OptimConfig:
    lr: float = 1e-5
    lr_step_epochs: int = 5
    lr_gamma: float = 0.5
    weight_decay: float = 0.0
    grad_clip: float = 0.0  # max gradient norm; 0 = off
    schedule: str = "step"  # step: x lr_gamma every lr_step_epochs (the paper's) | cosine: warm-up, cosine to 0, per step
    warmup_fraction: float = 0.05  # cosine only: fraction of all steps of linear warm-up from 0


def default_workers() -> int:
    """DataLoader workers by default: 2, or none on a machine of 2 cores or fewer, where the triples
    (slices of cached arrays) load fast and worker processes only contend with the training threads."""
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
        if self.optim.schedule not in LR_SCHEDULES or not 0 <= self.optim.warmup_fraction < 1:
            raise InputError(f"optim: schedule one of {', '.join(LR_SCHEDULES)}, 0 <= warmup_fraction < 1; "
                             f"got {self.optim.schedule!r}, {self.optim.warmup_fraction}")
        if self.precision not in PRECISIONS:
            raise InputError(f"precision {self.precision!r}: choose one of {', '.join(PRECISIONS)}")
        check_ranges(self, {"checkpoint_every": ">=0", "log_every": ">=0", "cpu_threads": ">=0"})  # 0: off
        if self.time_reversal and not self.net.siamese:
            raise InputError(f"time_reversal: needs per-frame inputs (disparity, rgb), not {self.net.input}")
