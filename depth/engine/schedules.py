"""Learning-rate factors shared by the trainers (used through `torch.optim.lr_scheduler.LambdaLR`).

`WarmupCosine` is a callable object, not a closure, so the scheduler's state dict can hold it
(``LambdaLR.state_dict`` keeps the ``__dict__`` of callable objects) and a resume rebuilds it exactly.
"""
from __future__ import annotations

import math

LR_SCHEDULES = ("step", "cosine")


class WarmupCosine:
    """lr factor at a step: linear from 0 to 1 over ``warmup`` steps, then half a cosine down to 0 at ``total``."""

    def __init__(self, warmup: int, total: int) -> None:
        self.warmup, self.total = int(warmup), max(int(total), 1)

    def __call__(self, step: int) -> float:
        if step < self.warmup:
            return (step + 1) / self.warmup
        progress = min((step - self.warmup) / max(self.total - self.warmup, 1), 1.0)
        return 0.5 * (1.0 + math.cos(math.pi * progress))
