"""Trajectory files: KITTI pose rows (12 values), the indexed form (13 values) and TUM output.

Formats
- KITTI odometry: one line per frame, 12 numbers = the row-major top 3x4 of ``T_w_cam0`` (camera 0 of
  that frame in the first frame's coordinates). Read by `read_kitti_poses`, written by
  `write_kitti_poses`.
- Indexed KITTI: 13 numbers per line, ``frame_index`` then the same 12 values. Some published results
  use it to leave frames out. Read by `read_indexed_poses`; `read_poses` accepts either form.
- TUM (``timestamp tx ty tz qx qy qz qw``, the camera position and its orientation as a unit
  quaternion, scalar last): written by `write_tum` from the times of KITTI's ``times.txt``
  (`read_times`), so ``evo_traj tum FILE`` reads it.

Validation (every reader): a missing file, an empty file, a line with the wrong number of values, a
token that is not a number, NaN/inf, or a 3x3 block that is not a rotation raise `InputError` with one
line naming the file and the (1-based) line. Blank lines are ignored, as the devkit's ``fscanf`` does.
A block counts as a rotation when ``max|R^T R - I| <= ROTATION_TOL`` and ``det R > 0``: KITTI's own
ground truth, printed with 7 significant digits, is orthonormal to about 3e-7; 1e-3 also admits
results printed with 4 decimals and still refuses scaled, sheared or mirrored matrices.

All arrays are float64; poses are returned as (N,4,4) homogeneous matrices.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from advo.depth.engine.atomic import atomic_open
from advo.depth.errors import InputError

ROTATION_TOL = 1e-3

__all__ = [
    "ROTATION_TOL",
    "read_kitti_poses",
    "read_indexed_poses",
    "read_poses",
    "write_kitti_poses",
    "read_times",
    "write_tum",
    "matrix_to_quaternion",
]


def _read_text(path: Path) -> str:
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a directory, expected a pose file") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror})") from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text file (binary content)") from None


def _parse_table(path: Path, columns: tuple[int, ...], what: str) -> tuple[np.ndarray, list[int]]:
    """Parse a whitespace table whose rows all have one of ``columns`` value counts (the first row decides).

    Returns the (N, C) float64 table and the 1-based line number of each row.
    """
    text = _read_text(path)
    lines = text.splitlines()
    rows: list[list[str]] = []
    numbers: list[int] = []
    for lineno, line in enumerate(lines, 1):
        tokens = line.split()
        if tokens:
            rows.append(tokens)
            numbers.append(lineno)
    if not rows:
        raise InputError(f"{path}: empty file, expected {what}")
    ncol = len(rows[0])
    if ncol not in columns:
        want = " or ".join(str(c) for c in columns)
        raise InputError(f"{path}:{numbers[0]}: {ncol} values, expected {want} ({what})")
    for tokens, lineno in zip(rows, numbers):
        if len(tokens) != ncol:
            raise InputError(f"{path}:{lineno}: {len(tokens)} values, expected {ncol} like line {numbers[0]}")
    try:
        table = np.array(rows, dtype=np.float64)
    except ValueError:
        for tokens, lineno in zip(rows, numbers):  # slow path only to name the line
            for tok in tokens:
                try:
                    float(tok)
                except ValueError:
                    raise InputError(f"{path}:{lineno}: {tok[:40]!r} is not a number") from None
        raise  # pragma: no cover - np.array and float() agree on what a number is
    bad = ~np.isfinite(table)
    if bad.any():
        r = int(np.argmax(bad.any(axis=1)))
        raise InputError(f"{path}:{numbers[r]}: NaN or infinite value")
    return table, numbers


def _rows_to_poses(path: Path, rows12: np.ndarray, numbers: list[int]) -> np.ndarray:
    n = rows12.shape[0]
    poses = np.zeros((n, 4, 4), dtype=np.float64)
    poses[:, :3, :] = rows12.reshape(n, 3, 4)
    poses[:, 3, 3] = 1.0
    R = poses[:, :3, :3]
    ortho = np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(R)
    bad = (ortho > ROTATION_TOL) | (det <= 0)
    if bad.any():
        r = int(np.argmax(bad))
        raise InputError(
            f"{path}:{numbers[r]}: the 3x3 block is not a rotation "
            f"(max|R^T R - I| = {ortho[r]:.3g}, det = {det[r]:.6g}; tolerance {ROTATION_TOL:g})"
        )
    return poses


def read_kitti_poses(path: str | os.PathLike) -> np.ndarray:
    """Read a KITTI pose file (12 values per line) -> (N,4,4) float64 ``T_w_cam0``."""
    path = Path(path)
    table, numbers = _parse_table(path, (12,), "12 values per line (KITTI poses)")
    return _rows_to_poses(path, table, numbers)


def read_indexed_poses(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read the indexed form (``frame_index`` + 12 values per line).

    Returns ``(frames (N,) int64, poses (N,4,4) float64)``. Frame indices must be non-negative
    integers in strictly increasing order (gaps allowed; the caller decides what a gap means).
    """
    path = Path(path)
    table, numbers = _parse_table(path, (13,), "frame_index + 12 values per line (indexed KITTI poses)")
    return _split_indexed(path, table, numbers)


def _split_indexed(path: Path, table: np.ndarray, numbers: list[int]) -> tuple[np.ndarray, np.ndarray]:
    idx = table[:, 0]
    frames = np.round(idx).astype(np.int64)
    bad = (np.abs(idx - frames) > 1e-6) | (frames < 0)
    if bad.any():
        r = int(np.argmax(bad))
        raise InputError(f"{path}:{numbers[r]}: frame index {float(idx[r]):g} is not a non-negative integer")
    if len(frames) > 1:
        step = np.diff(frames)
        if (step <= 0).any():
            r = int(np.argmax(step <= 0)) + 1
            raise InputError(
                f"{path}:{numbers[r]}: frame index {frames[r]} does not increase (previous {frames[r - 1]})"
            )
    return frames, _rows_to_poses(path, table[:, 1:], numbers)


def read_poses(path: str | os.PathLike) -> tuple[np.ndarray | None, np.ndarray]:
    """Read either form; returns ``(frames or None, poses (N,4,4))`` (``frames`` only for 13 columns)."""
    path = Path(path)
    table, numbers = _parse_table(path, (12, 13), "12 values (KITTI poses) or 13 (frame_index + 12)")
    if table.shape[1] == 13:
        return _split_indexed(path, table, numbers)
    return None, _rows_to_poses(path, table, numbers)


def _check_poses(poses: np.ndarray) -> np.ndarray:
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] not in ((4, 4), (3, 4)) or poses.shape[0] == 0:
        raise ValueError(f"poses must be (N,4,4) or (N,3,4) with N > 0, got {poses.shape}")
    if not np.isfinite(poses).all():
        raise ValueError("poses contain NaN or inf")
    return poses


def write_kitti_poses(path: str | os.PathLike, poses: np.ndarray) -> Path:
    """Write (N,4,4) or (N,3,4) poses as KITTI rows (12 values, ``%.12e``), atomically."""
    poses = _check_poses(poses)
    rows = poses[:, :3, :].reshape(len(poses), 12)
    path = Path(path)
    with atomic_open(path, "w") as handle:
        np.savetxt(handle, rows, fmt="%.12e", delimiter=" ")
    return path


def read_times(path: str | os.PathLike) -> np.ndarray:
    """Read KITTI ``times.txt`` (one time in seconds per line) -> (N,) float64.

    Times must be finite and non-decreasing; anything else is an `InputError` naming the line.
    """
    path = Path(path)
    table, numbers = _parse_table(path, (1,), "one time in seconds per line")
    times = table[:, 0]
    if len(times) > 1:
        dec = np.diff(times) < 0
        if dec.any():
            r = int(np.argmax(dec)) + 1
            raise InputError(f"{path}:{numbers[r]}: time {float(times[r]):g} is before the previous one")
    return times


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Rotation matrices (N,3,3) -> unit quaternions (N,4) ordered (qx, qy, qz, qw), with qw >= 0.

    Shepperd's method: each matrix uses the largest of (qw, qx, qy, qz) as its pivot, so no branch
    divides by a small number.
    """
    R = np.asarray(R, dtype=np.float64)
    if R.ndim != 3 or R.shape[1:] != (3, 3):
        raise ValueError(f"R must be (N,3,3), got {R.shape}")
    m00, m11, m22 = R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]
    tr = m00 + m11 + m22
    cand = np.stack([tr, m00, m11, m22], axis=1)
    pivot = np.argmax(cand, axis=1)
    q = np.empty((len(R), 4))  # (x, y, z, w)
    # pivot w
    s = np.sqrt(np.maximum(1.0 + tr, 1e-300)) * 2.0
    w_q = np.stack([(R[:, 2, 1] - R[:, 1, 2]) / s, (R[:, 0, 2] - R[:, 2, 0]) / s,
                    (R[:, 1, 0] - R[:, 0, 1]) / s, 0.25 * s], axis=1)
    s = np.sqrt(np.maximum(1.0 + m00 - m11 - m22, 1e-300)) * 2.0
    x_q = np.stack([0.25 * s, (R[:, 0, 1] + R[:, 1, 0]) / s, (R[:, 0, 2] + R[:, 2, 0]) / s,
                    (R[:, 2, 1] - R[:, 1, 2]) / s], axis=1)
    s = np.sqrt(np.maximum(1.0 + m11 - m00 - m22, 1e-300)) * 2.0
    y_q = np.stack([(R[:, 0, 1] + R[:, 1, 0]) / s, 0.25 * s, (R[:, 1, 2] + R[:, 2, 1]) / s,
                    (R[:, 0, 2] - R[:, 2, 0]) / s], axis=1)
    s = np.sqrt(np.maximum(1.0 + m22 - m00 - m11, 1e-300)) * 2.0
    z_q = np.stack([(R[:, 0, 2] + R[:, 2, 0]) / s, (R[:, 1, 2] + R[:, 2, 1]) / s, 0.25 * s,
                    (R[:, 1, 0] - R[:, 0, 1]) / s], axis=1)
    for k, cq in enumerate((w_q, x_q, y_q, z_q)):
        sel = pivot == k
        q[sel] = cq[sel]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 3] < 0] *= -1.0
    return q


def write_tum(path: str | os.PathLike, poses: np.ndarray, timestamps: np.ndarray) -> Path:
    """Write a TUM trajectory ``timestamp tx ty tz qx qy qz qw`` (one line per pose), atomically.

    ``poses`` (N,4,4) or (N,3,4) camera-to-world; ``timestamps`` (N,) seconds, e.g. from `read_times`
    of the sequence's ``times.txt``. The lengths must agree.
    """
    poses = _check_poses(poses)
    ts = np.asarray(timestamps, dtype=np.float64).reshape(-1)
    if ts.shape[0] != poses.shape[0]:
        raise ValueError(f"{ts.shape[0]} timestamps for {poses.shape[0]} poses")
    if not np.isfinite(ts).all():
        raise ValueError("timestamps contain NaN or inf")
    q = matrix_to_quaternion(poses[:, :3, :3])
    table = np.column_stack([ts, poses[:, :3, 3], q])
    path = Path(path)
    with atomic_open(path, "w") as handle:
        np.savetxt(handle, table, fmt=["%.9f"] + ["%.12e"] * 7, delimiter=" ")
    return path
