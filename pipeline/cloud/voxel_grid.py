"""Bounded-memory accumulation of coloured points: a hashed voxel grid of running means.

Every voxel (edge ``voxel_size``) keeps the sum of its points' coordinates and colours and their count,
so the result is the exact mean of everything that fell in it, independent of the order and of how
often the grid was merged (open3d's repeated voxel_down_sample would weight early points less).
Memory grows with the number of occupied voxels, not with the number of frames.
"""
from __future__ import annotations

import numpy as np

_BITS = 21  # per axis: keys pack three 21-bit voxel indices into one int64
_OFFSET = 1 << (_BITS - 1)


class VoxelAccumulator:
    """Add (M, 3) points with (M, 3) colours frame by frame; read back one averaged point per voxel.

    New points are reduced per frame at once, then merged into the grid in batches (when the pending
    entries outnumber the grid, or exceed ``pending_limit``), which keeps the sorting cost amortised.
    ``voxel_size <= 0`` keeps every point (no down-sampling; memory grows with the frames).
    """

    def __init__(self, voxel_size: float, pending_limit: int = 2_000_000):
        self.voxel_size = float(voxel_size)
        self.pending_limit = int(pending_limit)
        self._grid = self._empty()
        self._pending: list[tuple] = []
        self._pending_len = 0
        self._origin: np.ndarray | None = None  # voxel indices are relative to the first point's voxel

    @staticmethod
    def _empty():
        return (np.empty(0, np.int64), np.empty((0, 3)), np.empty((0, 3)), np.empty(0))

    def __len__(self) -> int:
        self._merge()
        return len(self._grid[0])

    def _keys(self, xyz: np.ndarray) -> np.ndarray:
        idx = np.floor(xyz / self.voxel_size).astype(np.int64)
        if self._origin is None:
            self._origin = idx[0].copy()
        idx -= self._origin
        if np.abs(idx).max(initial=0) >= _OFFSET:
            raise ValueError(f"VoxelAccumulator: points span more than {_OFFSET * self.voxel_size:.0f} m from the first one")
        idx += _OFFSET
        return (idx[:, 0] << (2 * _BITS)) | (idx[:, 1] << _BITS) | idx[:, 2]

    @staticmethod
    def _reduce(keys, xyz_sum, rgb_sum, count):
        uniq, inv = np.unique(keys, return_inverse=True)
        n = len(uniq)
        xs = np.stack([np.bincount(inv, xyz_sum[:, c], n) for c in range(3)], axis=1)
        cs = np.stack([np.bincount(inv, rgb_sum[:, c], n) for c in range(3)], axis=1)
        return uniq, xs, cs, np.bincount(inv, count, n)

    def add(self, xyz: np.ndarray, rgb: np.ndarray) -> None:
        """xyz (M, 3) metres, rgb (M, 3) uint8 (or float in [0, 1]) for the same points."""
        xyz = np.asarray(xyz, dtype=np.float64)
        if xyz.ndim != 2 or xyz.shape[1] != 3 or np.shape(rgb) != xyz.shape:
            raise ValueError(f"VoxelAccumulator.add: expected xyz (M, 3) and rgb (M, 3), got {xyz.shape}, {np.shape(rgb)}")
        if len(xyz) == 0:
            return
        rgb = np.asarray(rgb, dtype=np.float64) / (255.0 if np.asarray(rgb).dtype == np.uint8 else 1.0)
        if self.voxel_size <= 0:
            keys = np.arange(self._pending_len, self._pending_len + len(xyz), dtype=np.int64) + len(self._grid[0])
            entry = (keys, xyz, rgb, np.ones(len(xyz)))
        else:
            entry = self._reduce(self._keys(xyz), xyz, rgb, np.ones(len(xyz)))
        self._pending.append(entry)
        self._pending_len += len(entry[0])
        if self._pending_len >= min(self.pending_limit, max(len(self._grid[0]), 100_000)):
            self._merge()

    def _merge(self) -> None:
        if not self._pending:
            return
        parts = [self._grid] + self._pending
        cat = [np.concatenate([p[i] for p in parts]) for i in range(4)]
        self._grid = (tuple(cat) if self.voxel_size <= 0 else self._reduce(*cat))
        self._pending, self._pending_len = [], 0

    def points(self) -> tuple[np.ndarray, np.ndarray]:
        """(points (V, 3) float64 voxel means, colours (V, 3) float64 in [0, 1])."""
        self._merge()
        _, xs, cs, n = self._grid
        return xs / n[:, None], cs / n[:, None]
