"""Datasets of AD-VO: training triples with their pose targets, and frame/pair streams for inference.

Contract of a training item (`TripleDataset[t]`, triple (t, t+1, t+2) of one sequence)::

    {"x": float32 (K, C, H, W),  # per-frame inputs: K = 3 frames; pair inputs (flow): K = P pair maps
     "euler": float32 (P, 3),    # targets of the pairs (vo.targets), radians
     "trans": float32 (P, 3),    # metres
     "index": int}               # t

P = 2 pairs (21, 32), or 3 with skip-ordering (21, 32, 31). Per-frame maps of another size than
``size`` = (W, H) are resized (bilinear, antialiased: disparity as a fraction of width keeps its meaning
under resizing); pair maps (flow, whose y component is a fraction of the width) must already have that
size. Several sequences: `torch.utils.data.ConcatDataset` of one `TripleDataset` each.
"""
from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.data import Dataset

from advo.vo.sources import is_pair_sequence
from advo.vo.targets import triple_pairs, triple_targets


def frame_tensor(frame: np.ndarray, size: tuple[int, int] | None = None, resizable: bool = True, what: str = "frame") -> torch.Tensor:
    """(H, W) or (C, H, W) array -> float32 tensor (C, h, w) at ``size`` = (W, H) (None: unchanged)."""
    x = torch.as_tensor(np.asarray(frame, dtype=np.float32))
    if x.ndim == 2:
        x = x[None]
    if x.ndim != 3:
        raise ValueError(f"{what}: expected (H, W) or (C, H, W), got {tuple(x.shape)}")
    if size is not None and tuple(x.shape[-2:]) != (size[1], size[0]):
        if not resizable:
            raise ValueError(f"{what}: pair maps must come at the net's input size {size[0]}x{size[1]}, got {x.shape[-1]}x{x.shape[-2]}")
        x = F.interpolate(x[None], size=(size[1], size[0]), mode="bilinear", align_corners=False, antialias=True)[0]
    return x


class TripleDataset(Dataset):
    """Triples (t, t+1, t+2) of one sequence with Eq. 1 targets; see the module docstring.

    frames: a `advo.vo.sources.FrameSequence` (disparity, RGB) or `PairSequence` (flow) of N frames;
    poses: (N, 4, 4) T_w_cam0 (KITTI's poses file); the targets are the motions of these poses.
    """

    def __init__(self, frames, poses: np.ndarray, skip_ordering: bool = True, size: tuple[int, int] | None = None, name: str = ""):
        poses = np.asarray(poses, dtype=np.float64)
        if poses.ndim != 3 or poses.shape[1:] != (4, 4):
            raise ValueError(f"TripleDataset {name}: expected poses (N, 4, 4), got {poses.shape}")
        if len(poses) != len(frames):
            raise ValueError(f"TripleDataset {name}: {len(frames)} frames but {len(poses)} poses")
        if len(frames) < 3:
            raise ValueError(f"TripleDataset {name}: needs at least 3 frames, got {len(frames)}")
        self.frames = frames
        self.name = name
        self.size = size
        self.pairs = triple_pairs(skip_ordering)
        self.pairwise = is_pair_sequence(frames)
        self.euler, self.trans = triple_targets(poses, self.pairs)

    def __len__(self) -> int:
        return len(self.euler)

    def __getitem__(self, t: int) -> dict:
        if not 0 <= t < len(self):
            raise IndexError(t)
        what = f"sequence {self.name} frame {t}"
        if self.pairwise:
            maps = [frame_tensor(self.frames.pair(t + i, t + j), self.size, False, what) for i, j in self.pairs]
        else:
            maps = [frame_tensor(self.frames[t + k], self.size, True, what) for k in range(3)]
        return {"x": torch.stack(maps), "euler": torch.from_numpy(self.euler[t]), "trans": torch.from_numpy(self.trans[t]), "index": t}


def facing_disparity(frame: np.ndarray) -> float:
    """The median disparity of the central half (rows and columns) of one per-frame map (H, W) or
    (C, H, W), its first channel: how near the surface the camera faces is, from the net's own input
    (no depth ground truth; larger = nearer)."""
    x = np.asarray(frame, dtype=np.float32)
    x = x[0] if x.ndim == 3 else x
    if x.ndim != 2:
        raise ValueError(f"facing_disparity: expected (H, W) or (C, H, W), got {np.shape(frame)}")
    h, w = x.shape
    return float(np.median(x[h // 4: 3 * h // 4, w // 4: 3 * w // 4]))


def dataset_targets(dataset: Dataset) -> tuple[np.ndarray, np.ndarray]:
    """The targets of a `TripleDataset`, or of a ConcatDataset / Subset of them, without reading frames.

    Returns (euler (N, P, 3), trans (N, P, 3)) in dataset order; TypeError for other datasets.
    """
    return _per_triple(dataset, lambda triples: (triples.euler, triples.trans), "read the targets of", " without loading its frames")


def _per_triple(dataset: Dataset, read, what: str, why: str = "") -> tuple[np.ndarray, ...]:
    """Per-triple arrays of a `TripleDataset` (``read(triples)``: a tuple of arrays of len(triples) rows), or
    of a ConcatDataset / Subset of them, in dataset order; TypeError "cannot {what} a {type}{why}" otherwise."""
    from torch.utils.data import ConcatDataset, Subset

    if isinstance(dataset, TripleDataset):
        return read(dataset)
    if isinstance(dataset, ConcatDataset):
        parts = [_per_triple(d, read, what, why) for d in dataset.datasets]
        return tuple(np.concatenate(arrays) for arrays in zip(*parts))
    if isinstance(dataset, Subset):
        return tuple(a[list(dataset.indices)] for a in _per_triple(dataset.dataset, read, what, why))
    raise TypeError(f"cannot {what} a {type(dataset).__name__}{why}")


class FrameDataset(Dataset):
    """Every frame of a `FrameSequence` as (C, H, W) at ``size``: the inference stream of siamese nets."""

    def __init__(self, frames, size: tuple[int, int] | None = None):
        self.frames, self.size = frames, size

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, i: int) -> torch.Tensor:
        return frame_tensor(self.frames[i], self.size, True, f"frame {i}")


class PairDataset(Dataset):
    """Consecutive pairs (i, i+1) of a `PairSequence` as (C, H, W): the inference stream of flow nets."""

    def __init__(self, pairs, size: tuple[int, int] | None = None):
        self.pairs, self.size = pairs, size

    def __len__(self) -> int:
        return max(len(self.pairs) - 1, 0)

    def __getitem__(self, i: int) -> torch.Tensor:
        return frame_tensor(self.pairs.pair(i, i + 1), self.size, False, f"pair {i}-{i + 1}")
