"""Pose geometry of AD-VO: Euler angles, relative motion (paper Eq. 1) and integration (Eq. 3).

Frames follow KITTI: a pose ``T_w_cam`` (4, 4) maps camera-0 coordinates of one frame into the world
(= first frame's camera 0); the camera frame is x right, y down, z forward.

Euler convention (one, used everywhere in advo): angles ``(rx, ry, rz)`` in radians, and

    R = Rz(rz) @ Ry(ry) @ Rx(rx)

i.e. rotate about x, then y, then z of the fixed frame. For a KITTI camera the heading (yaw) is ``ry``.
The decomposition is unique for |ry| < pi/2, far from anything a car does between two frames.

Every function accepts numpy arrays or torch tensors with arbitrary leading batch dimensions and
returns the same type; the torch versions are differentiable.
"""
from __future__ import annotations

import numpy as np

try:  # torch is optional for the pure-numpy users (the evaluator)
    import torch
except ImportError:  # pragma: no cover
    torch = None


def _is_torch(x) -> bool:
    return torch is not None and isinstance(x, torch.Tensor)


def _stack(rows, like):
    if _is_torch(like):
        return torch.stack([torch.stack(r, dim=-1) for r in rows], dim=-2)
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def _check_last(x, size: int, name: str) -> None:
    if x.shape[-1] != size:
        raise ValueError(f"{name}: expected shape (..., {size}), got {tuple(x.shape)}")


def euler_to_matrix(angles):
    """(..., 3) angles (rx, ry, rz) -> (..., 3, 3) rotation ``Rz @ Ry @ Rx``."""
    _check_last(angles, 3, "euler_to_matrix")
    lib = torch if _is_torch(angles) else np
    rx, ry, rz = angles[..., 0], angles[..., 1], angles[..., 2]
    cx, sx = lib.cos(rx), lib.sin(rx)
    cy, sy = lib.cos(ry), lib.sin(ry)
    cz, sz = lib.cos(rz), lib.sin(rz)
    return _stack(
        [
            [cz * cy, cz * sy * sx - sz * cx, cz * sy * cx + sz * sx],
            [sz * cy, sz * sy * sx + cz * cx, sz * sy * cx - cz * sx],
            [-sy, cy * sx, cy * cx],
        ],
        angles,
    )


def matrix_to_euler(R):
    """(..., 3, 3) rotation -> (..., 3) angles (rx, ry, rz) with ``R = Rz @ Ry @ Rx``.

    ry = asin(-R[2,0]) lies in [-pi/2, pi/2]; computed with atan2 for accuracy near the poles.
    """
    if tuple(R.shape[-2:]) != (3, 3):
        raise ValueError(f"matrix_to_euler: expected shape (..., 3, 3), got {tuple(R.shape)}")
    lib = torch if _is_torch(R) else np
    rx = lib.arctan2(R[..., 2, 1], R[..., 2, 2])
    ry = lib.arctan2(-R[..., 2, 0], lib.sqrt(R[..., 2, 1] ** 2 + R[..., 2, 2] ** 2))
    rz = lib.arctan2(R[..., 1, 0], R[..., 0, 0])
    return lib.stack([rx, ry, rz], -1) if _is_torch(R) else np.stack([rx, ry, rz], axis=-1)


def relative_motion(R_i1, P_i1, R_j1, P_j1):
    """Paper Eq. 1: motion of frame j relative to frame i.

    R_ji = R_i1^-1 R_j1,  T_ji = R_i1^-1 (P_j1 - P_i1).
    Shapes: R (..., 3, 3), P (..., 3) -> (R_ji (..., 3, 3), T_ji (..., 3)).
    """
    _check_last(P_i1, 3, "relative_motion P_i1")
    _check_last(P_j1, 3, "relative_motion P_j1")
    # A true inverse, not the transpose: KITTI's printed rotations are orthonormal only to ~1e-6, and
    # integrating the motions must give the file back exactly.
    R_inv = torch.linalg.inv(R_i1) if _is_torch(R_i1) else np.linalg.inv(R_i1)
    R_ji = R_inv @ R_j1
    T_ji = (R_inv @ (P_j1 - P_i1)[..., None])[..., 0]
    return R_ji, T_ji


def integrate(R_ji, T_ji, R_11=None, P_11=None):
    """Paper Eq. 3: chain frame-to-frame motions into absolute poses, starting at identity.

    P_j1 = P_i1 + R_i1 T_ji,  R_j1 = R_i1 R_ji.
    Shapes: R_ji (N, 3, 3), T_ji (N, 3) -> poses (N + 1, 4, 4), the first being (R_11, P_11)
    (identity and origin by default). A sequential recurrence: numpy float64 stays exact to ~1e-12.
    """
    if R_ji.ndim != 3 or tuple(R_ji.shape[1:]) != (3, 3) or T_ji.ndim != 2 or T_ji.shape[1] != 3 or len(R_ji) != len(T_ji):
        raise ValueError(f"integrate: expected R_ji (N,3,3) and T_ji (N,3), got {tuple(R_ji.shape)} and {tuple(T_ji.shape)}")
    n = len(R_ji)
    if _is_torch(R_ji):
        R = torch.eye(3, dtype=R_ji.dtype, device=R_ji.device) if R_11 is None else R_11
        P = torch.zeros(3, dtype=R_ji.dtype, device=R_ji.device) if P_11 is None else P_11
        Rs, Ps = [R], [P]
        for k in range(n):
            P = P + R @ T_ji[k]
            R = R @ R_ji[k]
            Rs.append(R)
            Ps.append(P)
        out = torch.zeros(n + 1, 4, 4, dtype=R_ji.dtype, device=R_ji.device)
        out[:, :3, :3] = torch.stack(Rs)
        out[:, :3, 3] = torch.stack(Ps)
        out[:, 3, 3] = 1
        return out
    out = np.zeros((n + 1, 4, 4), dtype=np.result_type(R_ji, np.float64))
    R = np.eye(3) if R_11 is None else np.asarray(R_11, dtype=out.dtype)
    P = np.zeros(3) if P_11 is None else np.asarray(P_11, dtype=out.dtype)
    out[0, :3, :3], out[0, :3, 3] = R, P
    for k in range(n):
        P = P + R @ T_ji[k]
        R = R @ R_ji[k]
        out[k + 1, :3, :3], out[k + 1, :3, 3] = R, P
    out[:, 3, 3] = 1.0
    return out


def relative_poses(T_w_cam, step: int = 1):
    """Eq. 1 over a trajectory: (N, 4, 4) poses -> (N - step, 4, 4) motions of frame k+step w.r.t. k."""
    if T_w_cam.ndim != 3 or tuple(T_w_cam.shape[1:]) != (4, 4):
        raise ValueError(f"relative_poses: expected (N, 4, 4), got {tuple(T_w_cam.shape)}")
    if step < 1 or step >= len(T_w_cam):
        raise ValueError(f"relative_poses: step {step} needs at least {step + 1} poses, got {len(T_w_cam)}")
    R_ji, T_ji = relative_motion(T_w_cam[:-step, :3, :3], T_w_cam[:-step, :3, 3], T_w_cam[step:, :3, :3], T_w_cam[step:, :3, 3])
    return to_homogeneous(R_ji, T_ji)


def to_homogeneous(R, t):
    """(..., 3, 3) and (..., 3) -> (..., 4, 4)."""
    if _is_torch(R):
        out = torch.zeros(*R.shape[:-2], 4, 4, dtype=R.dtype, device=R.device)
    else:
        out = np.zeros(R.shape[:-2] + (4, 4), dtype=np.result_type(R, t))
    out[..., :3, :3] = R
    out[..., :3, 3] = t
    out[..., 3, 3] = 1
    return out


def pose_targets(T_w_i, T_w_j):
    """Training targets for the pair (i, j): (euler (..., 3), translation (..., 3)) of Eq. 1."""
    R_ji, T_ji = relative_motion(T_w_i[..., :3, :3], T_w_i[..., :3, 3], T_w_j[..., :3, :3], T_w_j[..., :3, 3])
    return matrix_to_euler(R_ji), T_ji


def invert_motion(euler_ji, T_ji):
    """The motion read the other way: (euler (..., 3), translation (..., 3)) of frame j relative to i ->
    those of frame i relative to j, R_ij = R_ji^T, T_ij = -R_ji^T T_ji (numpy or torch)."""
    _check_last(euler_ji, 3, "invert_motion euler_ji")
    _check_last(T_ji, 3, "invert_motion T_ji")
    R_ij = euler_to_matrix(euler_ji).swapaxes(-1, -2)  # Euler matrices are orthonormal: the transpose is the inverse
    return matrix_to_euler(R_ij), -(R_ij @ T_ji[..., None])[..., 0]


def integrate_euler(euler_ji, T_ji):
    """Integrate network outputs (Euler angles (N, 3), translations (N, 3)) into (N + 1, 4, 4) poses."""
    return integrate(euler_to_matrix(euler_ji), T_ji)
