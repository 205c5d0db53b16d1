"""Isolated voxels: how many of its 26 neighbours each occupied voxel has (a radius filter on the grid).

    counts = occupied_neighbours(voxel_index)              # (V, 3) int64 -> (V,) int64 in 0..26
    keep = occupied_neighbours(voxel_index, up_to=1) >= 1  # the same test, stopping at the first neighbour

A voxelised cloud holds one point per occupied voxel, so "points within one voxel's reach" is "occupied
cells of the 3x3x3 block around it". Surfaces seen by the camera occupy sheets of voxels (a voxel of a
plane has 8 occupied neighbours, of a thin pole 2); a voxel with none is a stray depth value. Counting is
one binary search per neighbour offset over the sorted linear keys of the voxels: no k-d tree, no k-NN.
With ``up_to``, a voxel leaves the search once it has that many neighbours; the face neighbours come
first, so most surface voxels are done after one or two offsets and the filter costs a few full searches.
"""
from __future__ import annotations

import numpy as np

# face neighbours first (most likely occupied on a surface), then edges, then corners
_OFFSETS = sorted(((dx, dy, dz) for dx in (-1, 0, 1) for dy in (-1, 0, 1) for dz in (-1, 0, 1) if (dx, dy, dz) != (0, 0, 0)),
                  key=lambda d: (abs(d[0]) + abs(d[1]) + abs(d[2]), d))


def occupied_neighbours(index: np.ndarray, up_to: int | None = None) -> np.ndarray:
    """index (V, 3) int64 voxel indices, all distinct -> (V,) int64: occupied cells among the 26 around
    each, or with ``up_to`` that count capped at ``up_to`` (min(count, up_to), found faster)."""
    index = np.asarray(index, dtype=np.int64)
    if index.ndim != 2 or index.shape[1] != 3:
        raise ValueError(f"occupied_neighbours: expected voxel indices (V, 3), got {index.shape}")
    cap = 26 if up_to is None else int(up_to)
    if not 0 <= cap <= 26:
        raise ValueError(f"occupied_neighbours: up_to must lie in 0..26, got {up_to}")
    v = len(index)
    if v == 0 or cap == 0:
        return np.zeros(v, np.int64)
    rel = index - index.min(0) + 1  # >= 1, so every neighbour's coordinate stays >= 0
    span = rel.max(0) + 2
    if float(span[0]) * float(span[1]) * float(span[2]) >= 2.0 ** 62:
        raise ValueError("occupied_neighbours: the grid is too large for 64-bit linear keys")
    keys = (rel[:, 0] * span[1] + rel[:, 1]) * span[2] + rel[:, 2]
    order = np.argsort(keys)
    sorted_keys = keys[order]
    if v > 1 and not (sorted_keys[1:] > sorted_keys[:-1]).all():
        raise ValueError("occupied_neighbours: voxel indices must be distinct")
    counts = np.zeros(v, np.int64)  # in sorted order
    active = np.arange(v)  # sorted positions still below the cap: their shifted keys stay sorted
    for dx, dy, dz in _OFFSETS:
        shifted = sorted_keys[active] + (dx * span[1] + dy) * span[2] + dz
        at = np.searchsorted(sorted_keys, shifted)
        np.minimum(at, v - 1, out=at)
        counts[active] += sorted_keys[at] == shifted
        if cap < 26:
            active = active[counts[active] < cap]
            if not len(active):
                break
    out = np.empty(v, np.int64)
    out[order] = counts
    return out


def grid_neighbours(keys: np.ndarray, up_to: int | None = None, chunk: int = 1 << 20, threads: int = 1) -> np.ndarray:
    """`occupied_neighbours` of a `advo.pipeline.cloud.voxel_grid.VoxelAccumulator`'s voxels, read from its sorted
    Morton keys (V,) int64 in place of their (V, 3) indices: the same counts (uint8), with working memory of ``chunk``
    voxels at a time beside the keys (the cloud's largest arrays are its voxels), per thread: ``threads`` count
    their own chunks (numpy's searches release the GIL)."""
    from concurrent.futures import ThreadPoolExecutor

    keys = np.asarray(keys, dtype=np.int64)
    if keys.ndim != 1 or (len(keys) > 1 and not (keys[1:] > keys[:-1]).all()):
        raise ValueError("grid_neighbours: expected sorted distinct Morton keys (V,)")
    cap = 26 if up_to is None else int(up_to)
    if not 0 <= cap <= 26:
        raise ValueError(f"grid_neighbours: up_to must lie in 0..26, got {up_to}")
    v = len(keys)
    out = np.zeros(v, np.uint8)  # counts <= 26: a byte a voxel beside the grid at its largest
    if v == 0 or cap == 0:
        return out
    threads = max(1, int(threads))
    chunk = max(1, min(chunk, -(-v // threads)))  # every thread a chunk of its own, none above ``chunk``
    starts = range(0, v, chunk)
    if threads == 1 or len(starts) == 1:
        for a in starts:
            _count_chunk(keys, out, a, chunk, cap)
    else:
        with ThreadPoolExecutor(threads, thread_name_prefix="cloud-neighbours") as pool:
            list(pool.map(lambda a: _count_chunk(keys, out, a, chunk, cap), starts))
    return out


# the bits of each axis in a Morton key (`advo.pipeline.cloud.voxel_grid.morton_keys`: axis a on bits a, a + 3, ...)
_AXIS_BITS = [np.uint64(0x1249249249249249 << a) for a in range(3)]


def morton_step(keys: np.ndarray, axis: int, step: int) -> tuple[np.ndarray, np.ndarray]:
    """Morton keys (M,) uint64 moved one voxel along ``axis`` (0, 1, 2), ``step`` +1 or -1, without decoding them:
    the axis's bits incremented (the others set, so the carry runs through them) or decremented in place. Returns
    the moved keys and (M,) bool: which stay on the 21-bit grid (the others wrapped: no voxel there)."""
    bits = _AXIS_BITS[axis]
    own, rest = keys & bits, keys & ~bits
    if step > 0:
        return (((keys | ~bits) + np.uint64(1)) & bits) | rest, own != bits
    return ((own - np.uint64(1)) & bits) | rest, own != 0


def _count_chunk(keys: np.ndarray, out: np.ndarray, a: int, chunk: int, cap: int) -> None:
    """`grid_neighbours`'s counts of the voxels ``keys[a:a + chunk]``, written into ``out[a:a + chunk]``: each
    neighbour's key made from the voxel's by `morton_step`, then searched."""
    v = len(keys)
    unsigned = keys.view(np.uint64)  # the keys are >= 0: the same order
    mine = unsigned[a:a + chunk]
    counts = out[a:a + chunk]
    active = np.arange(len(mine))
    for offset in _OFFSETS:
        probe, inside = mine[active], np.ones(len(active), bool)
        for axis, step in enumerate(offset):
            if step:
                probe, stays = morton_step(probe, axis, step)
                inside &= stays
        at = np.minimum(np.searchsorted(unsigned, probe), v - 1)
        counts[active] += (unsigned[at] == probe) & inside
        if cap < 26:
            active = active[counts[active] < cap]
            if not len(active):
                break
