"""AD-VO targets (Eq. 1 per pair of a triple), skip-ordering pairs, the loss and the triple dataset."""

import numpy as np
import pytest
import torch

from advo.depth.errors import InputError

from advo.vo.dataset import TripleDataset
from advo.vo.geometry import euler_to_matrix, integrate_euler
from advo.vo.loss import pose_loss
from advo.vo.sources import ArraySequence
from advo.vo.targets import PAIRS_SKIP_ORDERING, triple_pairs, triple_targets

from _paths import SHARED  # noqa: E402


def _pose(yaw, position, roll=0.0):
    T = np.eye(4)
    T[:3, :3] = euler_to_matrix(np.array([roll, yaw, 0.0]))
    T[:3, 3] = position
    return T


def _hand_triple():
    """Frame 1 at the origin; frame 2 1 m ahead, turned 0.1 rad; frame 3 2 m further along frame 2's own
    z axis, turned 0.3 rad in total."""
    a = 0.1
    p1 = np.array([0.0, 0.0, 1.0])
    p2 = p1 + np.array([2 * np.sin(a), 0.0, 2 * np.cos(a)])
    return np.stack([np.eye(4), _pose(a, p1), _pose(0.3, p2)])


def test_skip_ordering_yields_exactly_three_pairs_and_two_without():
    assert triple_pairs(True) == ((0, 1), (1, 2), (0, 2))
    assert triple_pairs(False) == ((0, 1), (1, 2))
    poses = _hand_triple()
    euler, trans = triple_targets(poses, triple_pairs(True))
    assert euler.shape == trans.shape == (1, 3, 3)
    euler, trans = triple_targets(poses, triple_pairs(False))
    assert euler.shape == trans.shape == (1, 2, 3)


def test_targets_against_hand_computed_poses():
    euler, trans = triple_targets(_hand_triple(), PAIRS_SKIP_ORDERING)
    a = 0.1
    np.testing.assert_allclose(euler[0], [[0, 0.1, 0], [0, 0.2, 0], [0, 0.3, 0]], atol=1e-7)
    # 21: 1 m forward; 32: 2 m forward in frame 2's own axes; 31: both legs seen from frame 1.
    np.testing.assert_allclose(trans[0], [[0, 0, 1], [0, 0, 2], [2 * np.sin(a), 0, 1 + 2 * np.cos(a)]], atol=1e-6)
    assert euler.dtype == trans.dtype == np.float32


def test_targets_of_a_rolled_frame_are_expressed_in_that_frame():
    # Every frame rolled by 90 deg about x: its own y axis points along world +z, so moving along
    # world +z is moving along its own +y.
    T0 = _pose(0.0, [0.0, 0.0, 0.0], roll=np.pi / 2)
    T1 = _pose(0.0, [0.0, 0.0, 1.0], roll=np.pi / 2)
    T2 = _pose(0.0, [0.0, 0.0, 3.0], roll=np.pi / 2)
    euler, trans = triple_targets(np.stack([T0, T1, T2]), PAIRS_SKIP_ORDERING)
    np.testing.assert_allclose(euler[0], 0, atol=1e-7)
    np.testing.assert_allclose(trans[0], [[0, 1, 0], [0, 2, 0], [0, 3, 0]], atol=1e-6)


def test_integrating_ground_truth_triple_targets_reproduces_the_trajectory():
    rows = np.loadtxt(SHARED / "kitti" / "poses" / "04.txt")[:120].reshape(-1, 3, 4)
    T = np.tile(np.eye(4), (len(rows), 1, 1))
    T[:, :3] = rows
    U, _, Vt = np.linalg.svd(T[:, :3, :3])  # exact rotations (the file is orthonormal to print precision)
    T[:, :3, :3] = U @ Vt
    euler, trans = triple_targets(T, triple_pairs(True))
    # Consecutive motions: pair 21 of every triple, then pair 32 of the last one.
    e = np.concatenate([euler[:, 0], euler[-1:, 1]]).astype(np.float64)
    t = np.concatenate([trans[:, 0], trans[-1:, 1]]).astype(np.float64)
    out = integrate_euler(e, t)
    expected = np.linalg.inv(T[0]) @ T
    assert np.abs(out[:, :3, 3] - expected[:, :3, 3]).max() < 2e-4  # float32 targets over ~120 m
    np.testing.assert_allclose(out[:, :3, :3], expected[:, :3, :3], atol=1e-5)
    # The skip pair 31 equals the composition of 21 and 32.
    R = euler_to_matrix(euler.astype(np.float64))
    t31 = trans[:, 0] + (R[:, 0] @ trans[:, 1, :, None])[..., 0]
    np.testing.assert_allclose(t31, trans[:, 2], atol=1e-5)
    np.testing.assert_allclose(R[:, 0] @ R[:, 1], R[:, 2], atol=1e-6)


def test_loss_is_alpha_weighted_sum_over_pairs_of_squared_errors():
    pe = torch.zeros(2, 3, 3)
    pt = torch.zeros(2, 3, 3)
    e = torch.zeros(2, 3, 3)
    t = torch.zeros(2, 3, 3)
    e[0, 0] = torch.tensor([0.1, 0.0, 0.0])  # sample 0, pair 21: squared error 0.01
    t[1, 2] = torch.tensor([1.0, 2.0, 0.0])  # sample 1, pair 31: squared error 5
    total, parts = pose_loss(pe, pt, e, t, alpha=350.0)
    assert parts["rot"].item() == pytest.approx(0.01 / 2)
    assert parts["trans"].item() == pytest.approx(5 / 2)
    assert total.item() == pytest.approx(350 * 0.005 + 2.5)
    with pytest.raises(ValueError, match="B, P, 3"):
        pose_loss(pe, pt, e[:, :2], t)


def test_triple_dataset_items_resize_and_check_lengths():
    rng = np.random.default_rng(0)
    frames = rng.uniform(0, 0.1, size=(6, 48, 128)).astype(np.float32)
    poses = np.stack([_pose(0.0, [0.0, 0.0, float(k)]) for k in range(6)])
    ds = TripleDataset(ArraySequence(frames), poses, skip_ordering=True, size=(64, 24), name="t")
    assert len(ds) == 4
    item = ds[2]
    assert item["x"].shape == (3, 1, 24, 64) and item["x"].dtype == torch.float32
    # Area-like downsampling by 2 keeps the mean of a fraction-of-width disparity.
    assert item["x"][0].mean().item() == pytest.approx(frames[2].mean(), rel=1e-3)
    np.testing.assert_allclose(item["trans"].numpy(), [[0, 0, 1], [0, 0, 1], [0, 0, 2]], atol=1e-5)
    assert item["euler"].shape == (3, 3) and item["index"] == 2
    with pytest.raises(IndexError):
        ds[4]
    with pytest.raises(ValueError, match="6 frames but 5 poses"):
        TripleDataset(ArraySequence(frames), poses[:5])
    noso = TripleDataset(ArraySequence(frames), poses, skip_ordering=False)
    assert noso[0]["euler"].shape == (2, 3) and noso[0]["x"].shape == (3, 1, 48, 128)


class _Pairs:
    """A PairSequence whose pair (i, j) map holds i and j."""

    shape = (8, 16)

    def __len__(self):
        return 5

    def pair(self, i, j):
        out = np.zeros((2, 8, 16), np.float32)
        out[0], out[1] = i, j
        return out


def test_pair_inputs_give_one_map_per_trained_pair():
    poses = np.stack([_pose(0.0, [0.0, 0.0, float(k)]) for k in range(5)])
    item = TripleDataset(_Pairs(), poses, skip_ordering=True, size=(16, 8))[1]
    assert item["x"].shape == (3, 2, 8, 16)
    assert [(int(m[0, 0, 0]), int(m[1, 0, 0])) for m in item["x"]] == [(1, 2), (2, 3), (1, 3)]
    with pytest.raises(ValueError, match="input size"):
        TripleDataset(_Pairs(), poses, size=(32, 8))[0]


def test_inverted_motion_is_the_pair_read_backwards():
    """invert_motion of Eq. 1's (i -> j) target equals the target of (j -> i) computed from the poses."""
    from advo.vo.geometry import invert_motion, pose_targets

    poses = np.loadtxt(SHARED / "kitti" / "poses" / "00.txt")[100:140:3].reshape(-1, 3, 4)
    T = np.tile(np.eye(4), (len(poses), 1, 1))
    T[:, :3] = poses
    forward_e, forward_t = pose_targets(T[:-1], T[1:])
    backward_e, backward_t = pose_targets(T[1:], T[:-1])
    inv_e, inv_t = invert_motion(forward_e, forward_t)
    # 1e-7: KITTI's printed rotations are orthonormal to ~1e-6 (Eq. 1 inverts them, invert_motion transposes)
    np.testing.assert_allclose(inv_e, backward_e, atol=1e-7)
    np.testing.assert_allclose(inv_t, backward_t, atol=1e-7)
    assert np.abs(forward_t[:, 2]).min() > 0.3  # a moving car: the inversion is not the identity
    te, tt = invert_motion(torch.from_numpy(forward_e), torch.from_numpy(forward_t))
    np.testing.assert_allclose(te.numpy(), inv_e, atol=1e-12)
    np.testing.assert_allclose(tt.numpy(), inv_t, atol=1e-12)
    # The hand triple: frame 2 is 1 m ahead of frame 1, so frame 1 is 1 m behind frame 2 (turned 0.1 rad back).
    e, t = triple_targets(_hand_triple(), PAIRS_SKIP_ORDERING)
    be, bt = invert_motion(e[0, 0].astype(np.float64), t[0, 0].astype(np.float64))
    np.testing.assert_allclose(be, [0.0, -0.1, 0.0], atol=1e-6)
    np.testing.assert_allclose(bt, [np.sin(0.1), 0.0, -np.cos(0.1)], atol=1e-6)  # R2^T (0 - p1), p1 = (0, 0, 1)


def test_time_reversal_adds_the_backward_pairs_and_averages_both_directions():
    from advo.vo.geometry import pose_targets
    from advo.vo.network import VONetConfig
    from advo.vo.objective import backward_targets, model_pairs, pair_loss
    from advo.vo.train_config import VOTrainConfig

    net = VONetConfig()
    assert model_pairs(net, True, True) == ((0, 1), (1, 2), (0, 2), (1, 0), (2, 1), (2, 0))
    assert model_pairs(net, False, True) == ((0, 1), (1, 2), (1, 0), (2, 1))
    assert model_pairs(VONetConfig(input="flow"), True, True) is None
    triple = _hand_triple()
    e, t = (torch.from_numpy(a) for a in triple_targets(triple, PAIRS_SKIP_ORDERING))  # (1, 3, 3): one triple
    both_e, both_t = backward_targets(e, t)
    assert both_e.shape == (1, 6, 3) and both_e.dtype == torch.float32
    for p, (i, j) in enumerate(model_pairs(net, True, True)):
        ref_e, ref_t = pose_targets(triple[i], triple[j])
        np.testing.assert_allclose(both_e[0, p].numpy(), ref_e, atol=1e-6)
        np.testing.assert_allclose(both_t[0, p].numpy(), ref_t, atol=1e-6)
    conf = VOTrainConfig(time_reversal=True)
    loss, parts = pair_loss(both_e, both_t, e, t, conf)
    assert loss.item() == pytest.approx(0.0, abs=1e-9)  # the true motions both ways: no loss
    zeros = torch.zeros_like(both_e)
    loss, parts = pair_loss(zeros, zeros, e, t, conf)
    fwd, _ = pose_loss(zeros[:, :3], zeros[:, :3], e, t)
    bwd, _ = pose_loss(zeros[:, 3:], zeros[:, 3:], both_e[:, 3:], both_t[:, 3:])
    assert loss.item() == pytest.approx((fwd.item() + bwd.item()) / 2)
    with pytest.raises(Exception, match="time_reversal"):
        VOTrainConfig(time_reversal=True, net=VONetConfig(input="flow"))
