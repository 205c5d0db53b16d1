"""Bounded-memory accumulation of coloured points: a hashed voxel grid of running means.

Every voxel (edge ``voxel_size``) keeps the sum of its points' coordinates and colours and their count,
so the result is the exact mean of everything that fell in it, independent of the order and of how
often the grid was merged (open3d's repeated voxel_down_sample would weight early points less).
Memory grows with the number of occupied voxels, not with the number of frames.

Voxels are keyed by the Morton (Z-order) code of their integer index, so the grid comes out sorted
along a space-filling curve: neighbouring voxels lie close in memory. The keys hold 2^20 voxels on each
side of the first point (`advo.pipeline.cloud.config.CloudConfig.check_reach` refuses a finer grid first).
"""
from __future__ import annotations

import numpy as np

_BITS = 21  # per axis: keys interleave three 21-bit voxel indices into one int64
_OFFSET = 1 << (_BITS - 1)
# (shift, mask) steps spreading the low 21 bits of x so that bit i lands on bit 3 i
_SPREAD = [(32, 0x1F00000000FFFF), (16, 0x1F0000FF0000FF), (8, 0x100F00F00F00F00F), (4, 0x10C30C30C30C30C3), (2, 0x1249249249249249)]


def _spread_bits(x: np.ndarray) -> np.ndarray:
    """(M,) int64 in [0, 2^21) -> (M,) int64 with bit i moved to bit 3 i."""
    x = x.astype(np.int64, copy=True)
    for shift, mask in _SPREAD:
        x |= x << shift
        x &= mask
    return x


def _compact_bits(x: np.ndarray) -> np.ndarray:
    """The inverse of `_spread_bits`: (M,) int64 with bit 3 i -> bit i (the other bits ignored)."""
    x = x & _SPREAD[-1][1]
    masks = [m for _, m in _SPREAD[:-1]][::-1] + [(1 << _BITS) - 1]  # each step's mask, undone in reverse
    for (shift, _), mask in zip(_SPREAD[::-1], masks):
        x = (x ^ (x >> shift)) & mask
    return x


def morton_index(keys: np.ndarray) -> np.ndarray:
    """The inverse of `morton_keys`: (M,) int64 codes -> (M, 3) int64 voxel indices."""
    return np.stack([_compact_bits(keys >> axis) for axis in range(3)], axis=1)


def morton_keys(idx: np.ndarray) -> np.ndarray:
    """Voxel indices (M, 3) int64, each in [0, 2^21) -> (M,) int64 Morton codes (bits z y x z y x ...)."""
    return _spread_bits(idx[:, 0]) | (_spread_bits(idx[:, 1]) << 1) | (_spread_bits(idx[:, 2]) << 2)


def reduce_by_key(keys: np.ndarray, xyz: np.ndarray, rgb: np.ndarray, count: np.ndarray | None = None):
    """Sum entries that share a key: keys (M,) int64, xyz (M, 3), rgb (M, 3), count (M,) or None (all 1).

    Returns (unique keys (V,) sorted, xyz sums (V, 3), rgb sums (V, 3), counts (V,), all float64 but
    the keys). One sort for the group of every entry, then one bincount per (M, 3) array over the
    flattened (group, column) index: contiguous weights and a (V, 3) result with no column copies or
    stacking (half the time of a bincount per column). Sums run in input order, as a loop would.
    """
    order = np.argsort(keys)
    sk = keys[order]
    first = np.empty(len(sk), bool)
    first[:1] = True
    np.not_equal(sk[1:], sk[:-1], out=first[1:])
    group = np.empty(len(sk), np.int64)
    group[order] = np.cumsum(first) - 1  # group of every entry, in the input's order
    n = int(first.sum())
    cell = (group[:, None] * 3 + np.arange(3)).ravel()  # entry (i, c) -> cell 3 group[i] + c
    xs = np.bincount(cell, np.ascontiguousarray(xyz, dtype=np.float64).ravel(), 3 * n).reshape(n, 3)
    cs = np.bincount(cell, np.ascontiguousarray(rgb, dtype=np.float64).ravel(), 3 * n).reshape(n, 3)
    counts = np.bincount(group, count, n).astype(np.float64)
    return sk[first], xs, cs, counts


class VoxelAccumulator:
    """Add (M, 3) points with (M, 3) colours frame by frame; read back one averaged point per voxel.

    New points are kept raw (key, xyz, uint8 colour: 35 bytes a point) and reduced into the grid in one
    sort once ``pending_limit`` of them wait: one merge for a few hundred frames (reducing every frame
    on its own cost about twice as much in all), memory bounded by the grid plus ``pending_limit`` points.
    ``voxel_size <= 0`` keeps every point (no down-sampling; memory grows with the frames).
    """

    def __init__(self, voxel_size: float, pending_limit: int = 4_000_000):
        self.voxel_size = float(voxel_size)
        self.pending_limit = int(pending_limit)
        self._grid = self._empty()  # (keys, xyz sums, rgb sums in [0, 1] units, counts)
        self._pending: list[tuple] = []  # (keys, xyz, rgb) of single points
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
        return morton_keys(idx)

    def add(self, xyz: np.ndarray, rgb: np.ndarray) -> None:
        """xyz (M, 3) metres, rgb (M, 3) uint8 (or float in [0, 1]) for the same points."""
        # both are kept until the merge, so copied (the caller may reuse its buffers); uint8 stays compact
        xyz = np.array(xyz, dtype=np.float64)
        if xyz.ndim != 2 or xyz.shape[1] != 3 or np.shape(rgb) != xyz.shape:
            raise ValueError(f"VoxelAccumulator.add: expected xyz (M, 3) and rgb (M, 3), got {xyz.shape}, {np.shape(rgb)}")
        if len(xyz) == 0:
            return
        rgb = np.array(rgb, dtype=np.uint8 if np.asarray(rgb).dtype == np.uint8 else np.float64)
        if self.voxel_size <= 0:
            keys = np.arange(self._pending_len, self._pending_len + len(xyz), dtype=np.int64) + len(self._grid[0])
        else:
            keys = self._keys(xyz)
        self._pending.append((keys, xyz, rgb))
        self._pending_len += len(xyz)
        if self._pending_len >= self.pending_limit:
            self._merge()

    def _merge(self) -> None:
        if not self._pending:
            return
        keys, xyz = (np.concatenate([p[i] for p in self._pending]) for i in range(2))
        # colours to [0, 1] before summing (mean of c / 255, not sum(c) / (255 n)), as before this grid
        # kept raw points: the same floats up to summation order, so the PLY's round(mean * 255) bytes
        # agree with earlier clouds but for the rare mean that sits exactly on a half
        rgb = np.concatenate([p[2] / 255.0 if p[2].dtype == np.uint8 else p[2] for p in self._pending])
        self._pending, self._pending_len = [], 0
        if self.voxel_size <= 0:  # every point is its own voxel, in the order added
            g = self._grid
            self._grid = (np.concatenate([g[0], keys]), np.concatenate([g[1], xyz]),
                          np.concatenate([g[2], rgb]), np.concatenate([g[3], np.ones(len(keys))]))
            return
        g = self._grid
        if len(g[0]) == 0:
            self._grid = reduce_by_key(keys, xyz, rgb)
            return
        count = np.concatenate([g[3], np.ones(len(keys))])
        self._grid = reduce_by_key(np.concatenate([g[0], keys]), np.concatenate([g[1], xyz]),
                                   np.concatenate([g[2], rgb]), count)

    def voxel_index(self) -> np.ndarray:
        """(V, 3) int64 integer indices of the voxels, in the order of `points` (shifted by a constant;
        distinct). With ``voxel_size <= 0`` there is no grid: ValueError."""
        if self.voxel_size <= 0:
            raise ValueError("VoxelAccumulator.voxel_index: no voxel grid with voxel_size <= 0")
        self._merge()
        return morton_index(self._grid[0])

    def points(self) -> tuple[np.ndarray, np.ndarray]:
        """(points (V, 3) float64 voxel means, colours (V, 3) float64 in [0, 1]), in Morton order of the voxels."""
        self._merge()
        _, xs, cs, n = self._grid
        return xs / n[:, None], cs / n[:, None]
