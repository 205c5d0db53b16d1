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

    The grid is kept as columns sorted by key: the key (int64), the three coordinate sums (float32 sums of each
    point's offset from its voxel's corner: a voxel's points lie within one edge of it, so float32 keeps them to
    well below a millimetre however many there are), the three colour sums (uint32 sums of uint8 colours, exact;
    float64 once a float colour was added) and the count (uint32): 36 bytes a voxel with uint8 colours. New points
    are kept raw (key, offset, uint8 colour: 23 bytes a point) until ``pending_limit`` of them wait; then they are
    reduced among themselves and merged into the grid in place (sums of voxels already there) and by insertion
    (new voxels), one column at a time, so a merge needs one column's worth of room beyond the grid.
    ``voxel_size <= 0`` keeps every point (no down-sampling, its coordinates in float64; memory grows with the
    frames).
    """

    def __init__(self, voxel_size: float, pending_limit: int = 1_000_000):
        self.voxel_size = float(voxel_size)
        self.pending_limit = int(pending_limit)
        self._keys = np.empty(0, np.int64)
        xyz_dtype = np.float32 if self.voxel_size > 0 else np.float64  # offsets in a voxel, or coordinates
        self._sums: list[np.ndarray] = ([np.empty(0, xyz_dtype) for _ in range(3)]
                                        + [np.empty(0, np.uint32) for _ in range(3)])
        self._count = np.empty(0, np.uint32)
        self._float_colours = False  # colour sums in uint8 units (integers) until a float colour arrives
        self._pending: list[tuple] = []  # (keys, xyz, rgb) of single points
        self._pending_len = 0
        self._origin: np.ndarray | None = None  # voxel indices are relative to the first point's voxel

    def __len__(self) -> int:
        self._merge()
        return len(self._keys)

    @property
    def nbytes(self) -> int:
        """Bytes the merged grid holds (its columns), pending points not counted."""
        return self._keys.nbytes + self._count.nbytes + sum(c.nbytes for c in self._sums if c is not None)


    def _keys_of(self, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Points (M, 3) float64 -> their voxels' keys (M,) and their offsets (M, 3) float32 from those voxels'
        corners."""
        idx = np.floor(xyz / self.voxel_size).astype(np.int64)
        offsets = (xyz - idx * self.voxel_size).astype(np.float32)
        if self._origin is None:
            self._origin = idx[0].copy()
        idx -= self._origin
        if np.abs(idx).max(initial=0) >= _OFFSET:
            raise ValueError(f"VoxelAccumulator: points span more than {_OFFSET * self.voxel_size:.0f} m from the first one")
        idx += _OFFSET
        return morton_keys(idx), offsets

    def _corner(self, keys: np.ndarray, axis: int) -> np.ndarray:
        """The corners' coordinate ``axis`` (K,) float64 of the voxels ``keys`` (K,)."""
        origin = 0 if self._origin is None else self._origin[axis]  # no point added yet: no voxel either
        return (_compact_bits(keys >> axis) - _OFFSET + origin) * self.voxel_size

    def add(self, xyz: np.ndarray, rgb: np.ndarray) -> None:
        """xyz (M, 3) metres, rgb (M, 3) uint8 (or float in [0, 1]) for the same points."""
        xyz = np.asarray(xyz, dtype=np.float64)
        if xyz.ndim != 2 or xyz.shape[1] != 3 or np.shape(rgb) != xyz.shape:
            raise ValueError(f"VoxelAccumulator.add: expected xyz (M, 3) and rgb (M, 3), got {xyz.shape}, {np.shape(rgb)}")
        if len(xyz) == 0:
            return
        # both are kept until the merge, so copied (the caller may reuse its buffers); uint8 stays compact
        rgb = np.array(rgb, dtype=np.uint8 if np.asarray(rgb).dtype == np.uint8 else np.float64)
        if self.voxel_size <= 0:
            keys = np.arange(self._pending_len, self._pending_len + len(xyz), dtype=np.int64) + len(self._keys)
            xyz = xyz.copy()
        else:
            keys, xyz = self._keys_of(xyz)
        self._pending.append((keys, xyz, rgb))
        self._pending_len += len(xyz)
        if self._pending_len >= self.pending_limit:
            self._merge()

    def _use_float_colours(self) -> None:
        """Colour sums from uint8 units to float64 in [0, 1] units (a float colour was added)."""
        if not self._float_colours:
            self._sums[3:] = [c / 255.0 for c in self._sums[3:]]
            self._float_colours = True

    def _merge(self) -> None:
        if not self._pending:
            return
        float_rgb = self._float_colours or any(p[2].dtype != np.uint8 for p in self._pending)
        if float_rgb:
            self._use_float_colours()
        keys, xyz = (np.concatenate([p[i] for p in self._pending]) for i in range(2))
        # uint8 colours are summed as integers (exact); float ones in [0, 1] units, uint8 ones among them as c / 255
        rgb = np.concatenate([p[2] / 255.0 if float_rgb and p[2].dtype == np.uint8 else p[2] for p in self._pending])
        self._pending, self._pending_len = [], 0
        keys, xs, cs, counts = reduce_by_key(keys, xyz, rgb)
        del xyz, rgb
        self._insert(keys, xs, cs if float_rgb else np.rint(cs).astype(np.uint64), counts.astype(np.uint32))

    def _insert(self, keys: np.ndarray, xs: np.ndarray, cs: np.ndarray, counts: np.ndarray) -> None:
        """Add reduced sums of distinct sorted keys (P,) (xs, cs (P, 3), counts (P,)) into the grid."""
        at = np.searchsorted(self._keys, keys)
        hit = at < len(self._keys)
        hit[hit] = self._keys[at[hit]] == keys[hit]
        new, at_hit, at_new = ~hit, at[hit], at[~hit]
        columns = [xs[:, 0], xs[:, 1], xs[:, 2], cs[:, 0], cs[:, 1], cs[:, 2]]
        if not self._float_colours and len(self._keys):  # uint32 colour sums: widen only where they would overflow
            top = max(int(c.max()) for c in self._sums[3:]) + int(cs.max(initial=0))
            if top > np.iinfo(np.uint32).max:
                self._sums[3:] = [c.astype(np.uint64) for c in self._sums[3:]]
        for j, col in enumerate(columns):
            grid = self._sums[j]
            col = col.astype(grid.dtype)
            grid[at_hit] += col[hit]
            self._sums[j] = np.insert(grid, at_new, col[new]) if new.any() else grid
        self._count[at_hit] += counts[hit]
        self._count = np.insert(self._count, at_new, counts[new]) if new.any() else self._count
        self._keys = np.insert(self._keys, at_new, keys[new]) if new.any() else self._keys

    def voxel_index(self) -> np.ndarray:
        """(V, 3) int64 integer indices of the voxels, in the order of `points` (shifted by a constant;
        distinct). With ``voxel_size <= 0`` there is no grid: ValueError."""
        if self.voxel_size <= 0:
            raise ValueError("VoxelAccumulator.voxel_index: no voxel grid with voxel_size <= 0")
        self._merge()
        return morton_index(self._keys)

    def keys(self) -> np.ndarray:
        """(V,) int64 Morton keys of the voxels, sorted: the order of `points`."""
        self._merge()
        return self._keys

    def compress(self, keep: np.ndarray) -> None:
        """Keep only the voxels where ``keep`` (V,) bool holds, one column at a time (the grid shrinks in place of
        being copied whole)."""
        self._merge()
        keep = np.asarray(keep, dtype=bool)
        if keep.shape != self._keys.shape:
            raise ValueError(f"VoxelAccumulator.compress: expected a mask of shape {self._keys.shape}, got {keep.shape}")
        self._keys = self._keys[keep]  # each column replaced before the next is copied: one column's room beside the grid
        self._count = self._count[keep]
        for j, column in enumerate(self._sums):
            self._sums[j] = None  # the list's reference gone, so the old column goes when ``column`` does
            self._sums[j] = None if column is None else column[keep]
            del column

    def means(self, what: str, keep: np.ndarray | None = None, release: bool = False,
              out: np.ndarray | None = None) -> np.ndarray:
        """(K, 3) float64 means of the voxels ``keep`` picks (a (V,) bool mask, sorted indices or a slice: a writer's
        chunk; all without it): ``what`` "xyz" (points) or "rgb" (colours in [0, 1]); the values of `points`.
        ``release`` frees those sums column by column as the means are made (the grid cannot give them again), so a
        cloud taken out in its two halves needs about one half's room beside the grid; ``out`` (K, 3) float64, when
        given, receives them (an Open3D cloud's own memory: no copy beside it) and is returned."""
        if what not in ("xyz", "rgb"):
            raise ValueError(f"VoxelAccumulator.means: what must be 'xyz' or 'rgb', got {what!r}")
        self._merge()
        first = 0 if what == "xyz" else 3
        if any(c is None for c in self._sums[first:first + 3]):
            raise ValueError(f"VoxelAccumulator.means: the {what} sums were released")
        n = self._count.astype(np.float64) if keep is None else self._count[keep].astype(np.float64)
        if out is None:
            out = np.empty((len(n), 3))
        elif out.shape != (len(n), 3) or out.dtype != np.float64:
            raise ValueError(f"VoxelAccumulator.means: out must be float64 ({len(n)}, 3), got {out.dtype} {out.shape}")
        keys = None if what == "rgb" or self.voxel_size <= 0 else (self._keys if keep is None else self._keys[keep])
        for j in range(3):
            col = self._sums[first + j]
            np.divide(col if keep is None else col[keep], n, out=out[:, j])
            if keys is not None:  # offsets from the voxels' corners
                out[:, j] += self._corner(keys, j)
            if release:
                self._sums[first + j] = None
        if what == "rgb" and not self._float_colours:
            out /= 255.0  # integer sums of uint8 colours: the mean in [0, 1] units
        return out

    def points(self) -> tuple[np.ndarray, np.ndarray]:
        """(points (V, 3) float64 voxel means, colours (V, 3) float64 in [0, 1]), in Morton order of the voxels."""
        return self.means("xyz"), self.means("rgb")
