"""Training targets of a triple (t, t+1, t+2): paper Eq. 1 for its frame pairs, with or without skip-ordering.

Frame indices inside a triple are 0, 1, 2 (the paper's frames 1, 2, 3). The pairs, in this order:
``(0, 1)`` = "21", ``(1, 2)`` = "32" and, with skip-ordering (SO), ``(0, 2)`` = "31". The target of the
pair (i, j) is the motion of frame j relative to frame i: Euler angles (rx, ry, rz) of R_ji and the
translation T_ji = R_i1^-1 (P_j1 - P_i1), both from `advo.vo.geometry.pose_targets` (its Euler convention).
"""
from __future__ import annotations

import numpy as np

from advo.vo.geometry import pose_targets

PAIRS_CONSECUTIVE: tuple[tuple[int, int], ...] = ((0, 1), (1, 2))
PAIRS_SKIP_ORDERING: tuple[tuple[int, int], ...] = ((0, 1), (1, 2), (0, 2))


def triple_pairs(skip_ordering: bool) -> tuple[tuple[int, int], ...]:
    """The frame pairs trained on per triple: ((0,1), (1,2)) and, with skip-ordering, also (0,2)."""
    return PAIRS_SKIP_ORDERING if skip_ordering else PAIRS_CONSECUTIVE


def triple_targets(poses: np.ndarray, pairs) -> tuple[np.ndarray, np.ndarray]:
    """Targets of every triple of a trajectory.

    poses: (N, 4, 4) T_w_cam (N >= 3) -> (euler (N-2, P, 3), translation (N-2, P, 3)) float32, where row t
    belongs to the triple (t, t+1, t+2) and P = len(pairs). Computed in float64, stored in float32.
    """
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ValueError(f"triple_targets: expected poses (N, 4, 4), got {poses.shape}")
    n = len(poses) - 2
    if n < 1:
        raise ValueError(f"triple_targets: need at least 3 poses for one triple, got {len(poses)}")
    euler = np.empty((n, len(pairs), 3))
    trans = np.empty((n, len(pairs), 3))
    for p, (i, j) in enumerate(pairs):
        euler[:, p], trans[:, p] = pose_targets(poses[i : i + n], poses[j : j + n])
    return euler.astype(np.float32), trans.astype(np.float32)


def target_statistics(euler: np.ndarray, trans: np.ndarray) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Per-component mean and std of training targets, (rx, ry, rz, tx, ty, tz), pooled over pairs.

    euler, trans: (N, P, 3) (`triple_targets` rows of every training sequence, concatenated). A component
    that never varies (std 0, e.g. a flat world's roll) gets std 1 so it is left unscaled.
    """
    both = np.concatenate([np.asarray(euler, np.float64).reshape(-1, 3), np.asarray(trans, np.float64).reshape(-1, 3)], axis=1)
    if both.shape[0] == 0:
        raise ValueError("target_statistics: no targets")
    mean, std = both.mean(0), both.std(0)
    std = np.where(std > 1e-12, std, 1.0)
    return tuple(float(v) for v in mean), tuple(float(v) for v in std)
