"""Seeds and deterministic kernels, so that a test or a resumed run repeats bit for bit."""
from __future__ import annotations

import os
import random

import numpy as np
import torch


def seed_everything(seed: int) -> None:
    """Seed Python, NumPy and torch (all devices)."""
    random.seed(seed)
    np.random.seed(seed % (2**32))
    torch.manual_seed(seed)


def set_deterministic(enabled: bool = True) -> None:
    """Ask torch for deterministic kernels (slower on GPU; needed for exact resume tests)."""
    if enabled:
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
    torch.use_deterministic_algorithms(enabled, warn_only=True)
    torch.backends.cudnn.deterministic = enabled
    torch.backends.cudnn.benchmark = not enabled


def worker_seed_fn(base_seed: int):
    """A DataLoader ``worker_init_fn`` that seeds NumPy/random per worker from torch's worker seed."""

    def init(worker_id: int) -> None:
        seed = (torch.initial_seed() + worker_id + base_seed) % (2**32)
        random.seed(seed)
        np.random.seed(seed)

    return init
