"""Pose geometry: hand-worked rotations, round trips, Eq. 1/Eq. 3 against real KITTI ground truth."""

import numpy as np
import pytest
import torch

from advo.vo import geometry as G

from _paths import SHARED  # noqa: E402


def test_euler_single_axis_hand_worked():
    a = 0.3
    c, s = np.cos(a), np.sin(a)
    np.testing.assert_allclose(G.euler_to_matrix(np.array([a, 0, 0])), [[1, 0, 0], [0, c, -s], [0, s, c]], atol=1e-15)
    np.testing.assert_allclose(G.euler_to_matrix(np.array([0, a, 0])), [[c, 0, s], [0, 1, 0], [-s, 0, c]], atol=1e-15)
    np.testing.assert_allclose(G.euler_to_matrix(np.array([0, 0, a])), [[c, -s, 0], [s, c, 0], [0, 0, 1]], atol=1e-15)


def test_euler_order_is_z_y_x():
    angles = np.array([0.1, -0.2, 0.3])
    Rx = G.euler_to_matrix(np.array([0.1, 0, 0]))
    Ry = G.euler_to_matrix(np.array([0, -0.2, 0]))
    Rz = G.euler_to_matrix(np.array([0, 0, 0.3]))
    np.testing.assert_allclose(G.euler_to_matrix(angles), Rz @ Ry @ Rx, atol=1e-15)


def test_euler_round_trip_batched_numpy_and_torch():
    rng = np.random.default_rng(0)
    angles = rng.uniform([-np.pi, -1.5, -np.pi], [np.pi, 1.5, np.pi], size=(1000, 3))
    R = G.euler_to_matrix(angles)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    np.testing.assert_allclose(G.matrix_to_euler(R), angles, atol=1e-10)
    Rt = G.euler_to_matrix(torch.from_numpy(angles))
    np.testing.assert_allclose(Rt.numpy(), R, atol=1e-14)
    np.testing.assert_allclose(G.matrix_to_euler(Rt).numpy(), angles, atol=1e-10)


def test_euler_torch_gradcheck():
    angles = torch.tensor([[0.1, -0.2, 0.3], [0.5, 0.4, -0.7]], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(G.euler_to_matrix, (angles,))
    R = G.euler_to_matrix(angles.detach()).requires_grad_(True)
    assert torch.autograd.gradcheck(G.matrix_to_euler, (R,))


def test_relative_motion_hand_worked():
    # Frame i: at (1, 0, 2), turned 90 deg about y. Frame j: 1 m further along i's own z axis, same heading.
    R_i = G.euler_to_matrix(np.array([0.0, np.pi / 2, 0.0]))
    P_i = np.array([1.0, 0.0, 2.0])
    P_j = P_i + R_i @ np.array([0.0, 0.0, 1.0])  # i's forward axis is world +x
    np.testing.assert_allclose(P_j, [2.0, 0.0, 2.0], atol=1e-15)
    R_ji, T_ji = G.relative_motion(R_i, P_i, R_i, P_j)
    np.testing.assert_allclose(R_ji, np.eye(3), atol=1e-15)
    np.testing.assert_allclose(T_ji, [0.0, 0.0, 1.0], atol=1e-15)


def _load_kitti(path):
    rows = np.loadtxt(path).reshape(-1, 3, 4)
    T = np.zeros((len(rows), 4, 4))
    T[:, :3] = rows
    T[:, 3, 3] = 1
    return T


@pytest.mark.parametrize("seq", ["04", "08"])
def test_integrating_relative_motions_returns_ground_truth(seq):
    T = _load_kitti(SHARED / "kitti" / "poses" / f"{seq}.txt")
    rel = G.relative_poses(T, 1)
    # Re-base on frame 0 (KITTI files already start at identity, up to print precision).
    T0_inv = np.linalg.inv(T[0])
    out = G.integrate(rel[:, :3, :3], rel[:, :3, 3], T[0, :3, :3], T[0, :3, 3])
    np.testing.assert_allclose(out, T, atol=1e-9)
    assert np.abs(T0_inv @ T[0] - np.eye(4)).max() < 1e-12


def test_integrate_via_euler_targets_matches_ground_truth():
    T = _load_kitti(SHARED / "kitti" / "poses" / "04.txt")[:200]
    # Euler angles can only express exact rotations; the file's are orthonormal to print precision, so
    # project them onto SO(3) first (SVD) to compare at 1e-9.
    U, _, Vt = np.linalg.svd(T[:, :3, :3])
    T[:, :3, :3] = U @ Vt
    euler, t = G.pose_targets(T[:-1], T[1:])
    out = G.integrate_euler(euler, t)
    expected = np.linalg.inv(T[0]) @ T
    np.testing.assert_allclose(out, expected, atol=1e-9)


def test_integrate_torch_matches_numpy():
    rng = np.random.default_rng(1)
    euler = rng.normal(scale=0.05, size=(50, 3))
    t = rng.normal(size=(50, 3))
    a = G.integrate_euler(euler, t)
    b = G.integrate_euler(torch.from_numpy(euler), torch.from_numpy(t)).numpy()
    np.testing.assert_allclose(a, b, atol=1e-12)
    assert a.shape == (51, 4, 4)


def test_shapes_are_checked():
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        G.euler_to_matrix(np.zeros((4, 2)))
    with pytest.raises(ValueError):
        G.integrate(np.zeros((3, 3, 3)), np.zeros((2, 3)))
