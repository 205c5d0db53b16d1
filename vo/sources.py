"""What AD-VO reads: per-frame maps (disparity, RGB) or per-pair maps (optical flow), by protocol.

Implementations live in `pipeline` (files): `advo.pipeline.cache.DisparityCache`, `advo.pipeline.sources.oracle.OracleDisparity`
(exact depth of the synthetic world), `advo.pipeline.sources.images` (RGB frames, Farneback flow). `ArraySequence`
here wraps an in-memory array (tests, notebooks).

Contract
- `DisparitySource.sequence(name) -> FrameSequence`.
- `FrameSequence`: ``len(seq)`` frames; ``seq[i]`` -> np.float32 (H, W) (one channel, e.g. disparity as a
  fraction of image width) or (C, H, W) (e.g. RGB in [0, 1]); ``seq.shape`` -> (H, W).
- `PairSequence`: ``len(seq)`` frames; ``seq.pair(i, j)`` -> np.float32 (C, H, W) map of the frame pair,
  e.g. optical flow from frame i to frame j divided by the image width; ``seq.shape`` -> (H, W).
"""
from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class FrameSequence(Protocol):
    @property
    def shape(self) -> tuple[int, int]: ...

    def __len__(self) -> int: ...

    def __getitem__(self, i: int) -> np.ndarray: ...


@runtime_checkable
class PairSequence(Protocol):
    @property
    def shape(self) -> tuple[int, int]: ...

    def __len__(self) -> int: ...

    def pair(self, i: int, j: int) -> np.ndarray: ...


class DisparitySource(Protocol):
    def sequence(self, name: str) -> FrameSequence: ...


def is_pair_sequence(seq) -> bool:
    """True for pair inputs (they have ``pair(i, j)``), False for per-frame sequences."""
    return callable(getattr(seq, "pair", None))


class ArraySequence:
    """A `FrameSequence` over an in-memory array (N, H, W) or (N, C, H, W)."""

    def __init__(self, frames: np.ndarray):
        frames = np.asarray(frames, dtype=np.float32)
        if frames.ndim not in (3, 4):
            raise ValueError(f"ArraySequence: expected (N, H, W) or (N, C, H, W), got {frames.shape}")
        self.frames = frames

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.frames.shape[-2:])

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, i: int) -> np.ndarray:
        return self.frames[i]
