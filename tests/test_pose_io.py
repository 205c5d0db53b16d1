"""KITTI / indexed / TUM pose files: round trips, real files, and every kind of bad input."""

import numpy as np
import pytest

from advo.depth.errors import InputError
from advo.vo.pose_io import (ROTATION_TOL, matrix_to_quaternion, read_indexed_poses, read_kitti_poses, read_poses,
                        read_times, write_kitti_poses, write_tum)

from _paths import SHARED  # noqa: E402
KITTI = SHARED / "kitti"


def _rot(axis, ang):
    c, s = np.cos(ang), np.sin(ang)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.eye(3)
    R[i, i] = R[j, j] = c
    R[i, j], R[j, i] = -s, s
    return R


def _random_poses(n, seed=0):
    rng = np.random.default_rng(seed)
    T = np.tile(np.eye(4), (n, 1, 1))
    for k in range(n):
        T[k, :3, :3] = _rot(0, rng.uniform(-3, 3)) @ _rot(1, rng.uniform(-3, 3)) @ _rot(2, rng.uniform(-3, 3))
        T[k, :3, 3] = rng.normal(0, 50, 3)
    return T


def test_real_ground_truth_and_predictions():
    gt = read_kitti_poses(KITTI / "poses" / "09.txt")
    assert gt.shape == (1591, 4, 4) and gt.dtype == np.float64
    np.testing.assert_allclose(gt[0], np.eye(4), atol=1e-6)
    assert (gt[:, 3] == [0, 0, 0, 1]).all()
    # first line of the file, by hand
    first = np.array((KITTI / "poses" / "09.txt").read_text().split("\n")[1].split(), float)
    np.testing.assert_array_equal(gt[1, :3].ravel(), first)
    frames, pa = read_indexed_poses(KITTI / "predictions" / "method_a" / "09.txt")
    assert frames[0] == 2 and frames[-1] == 1590 and len(frames) == 1589
    assert pa.shape == (1589, 4, 4)
    fr, pb = read_poses(KITTI / "predictions" / "method_b" / "10.txt")
    assert fr is None and pb.shape == (1201, 4, 4)
    fr, pa2 = read_poses(KITTI / "predictions" / "method_a" / "10.txt")
    assert fr is not None and len(fr) == 1197 and fr[-1] == 1200


def test_kitti_round_trip(tmp_path):
    T = _random_poses(20)
    path = write_kitti_poses(tmp_path / "sub" / "p.txt", T)
    back = read_kitti_poses(path)
    np.testing.assert_allclose(back, T, rtol=1e-11, atol=1e-11)
    lines = path.read_text().splitlines()
    assert len(lines) == 20 and all(len(line.split()) == 12 for line in lines)
    # (N,3,4) input writes the same file
    write_kitti_poses(tmp_path / "q.txt", T[:, :3])
    assert (tmp_path / "q.txt").read_text() == path.read_text()


def test_blank_lines_are_ignored(tmp_path):
    p = tmp_path / "p.txt"
    p.write_text("\n1 0 0 0 0 1 0 0 0 0 1 0\n\n1 0 0 1 0 1 0 2 0 0 1 3\n\n")
    T = read_kitti_poses(p)
    assert T.shape == (2, 4, 4) and tuple(T[1, :3, 3]) == (1, 2, 3)


ROW = "1 0 0 0 0 1 0 0 0 0 1 0"


@pytest.mark.parametrize("content, needle", [
    ("", "empty file"),
    ("   \n\n", "empty file"),
    (ROW + "\n1 0 0 0 0 1 0 0 0 0 1\n", ":2: 11 values, expected 12"),
    ("1 0 0 0 0 1 0 0 0 0 1 0 5\n", ":1: 13 values, expected 12"),
    (ROW + "\n1 0 0 nan 0 1 0 0 0 0 1 0\n", ":2: NaN or infinite"),
    (ROW + "\n" + ROW + "\n1 0 0 inf 0 1 0 0 0 0 1 0\n", ":3: NaN or infinite"),
    ("hello world this is a text file with twelve words in it\n", ":1: 'hello' is not a number"),
    ("2 0 0 0 0 2 0 0 0 0 2 0\n", ":1: the 3x3 block is not a rotation"),
    (ROW + "\n-1 0 0 0 0 1 0 0 0 0 1 0\n", ":2: the 3x3 block is not a rotation"),  # a reflection
    ("1 0.01 0 0 0 1 0 0 0 0 1 0\n", "not a rotation"),  # sheared by 1e-2 > ROTATION_TOL
])
def test_bad_kitti_files(tmp_path, content, needle):
    p = tmp_path / "bad.txt"
    p.write_text(content)
    with pytest.raises(InputError) as exc:
        read_kitti_poses(p)
    msg = str(exc.value)
    assert str(p) in msg and needle in msg and "\n" not in msg


def test_rotation_tolerance_admits_rounded_files(tmp_path):
    # a real rotation printed with 4 decimals stays within ROTATION_TOL
    T = _random_poses(50, seed=3)
    p = tmp_path / "r.txt"
    np.savetxt(p, T[:, :3].reshape(50, 12), fmt="%.4f")
    back = read_kitti_poses(p)
    err = np.abs(np.einsum("nji,njk->nik", back[:, :3, :3], back[:, :3, :3]) - np.eye(3)).max()
    assert 1e-6 < err < ROTATION_TOL


def test_binary_missing_and_directory(tmp_path):
    b = tmp_path / "b.txt"
    b.write_bytes(bytes(range(256)))
    for path, needle in [(b, "not a text file"), (tmp_path / "nope.txt", "no such file"), (tmp_path, "is a directory")]:
        with pytest.raises(InputError) as exc:
            read_kitti_poses(path)
        assert str(path) in str(exc.value) and needle in str(exc.value)


def test_indexed_validation(tmp_path):
    p = tmp_path / "i.txt"
    p.write_text(f"0 {ROW}\n1.5 {ROW}\n")
    with pytest.raises(InputError, match=r"i.txt:2: frame index 1.5 is not a non-negative integer"):
        read_indexed_poses(p)
    p.write_text(f"3 {ROW}\n3 {ROW}\n")
    with pytest.raises(InputError, match=r"i.txt:2: frame index 3 does not increase"):
        read_indexed_poses(p)
    p.write_text(ROW + "\n")
    with pytest.raises(InputError, match=r"i.txt:1: 12 values, expected 13"):
        read_indexed_poses(p)
    p.write_text(f"0 {ROW}\n{ROW}\n")  # mixed forms
    with pytest.raises(InputError, match=r"i.txt:2: 12 values, expected 13 like line 1"):
        read_poses(p)


def test_quaternions_hand_worked():
    s = np.sqrt(0.5)
    R = np.stack([np.eye(3), _rot(2, np.pi / 2), _rot(0, np.pi), _rot(1, -np.pi / 2), _rot(2, np.pi)])
    q = matrix_to_quaternion(R)
    expected = [[0, 0, 0, 1], [0, 0, s, s], [1, 0, 0, 0], [0, -s, 0, s], [0, 0, 1, 0]]
    np.testing.assert_allclose(q, expected, atol=1e-12)


def _quat_to_matrix(q):  # textbook formula, independent of the Shepperd code
    x, y, z, w = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)], 1)


def test_quaternion_round_trip_all_pivots():
    T = _random_poses(400, seed=1)
    q = matrix_to_quaternion(T[:, :3, :3])
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    assert (q[:, 3] >= 0).all()
    np.testing.assert_allclose(_quat_to_matrix(q), T[:, :3, :3], atol=1e-12)


def test_tum_from_real_times(tmp_path):
    seq = KITTI / "real" / "sequences" / "00"
    times = read_times(seq / "times.txt")
    gt = read_kitti_poses(KITTI / "real" / "poses" / "00.txt")
    assert times.shape == (6,) and times[1] == pytest.approx(0.1037359)
    out = write_tum(tmp_path / "00.tum", gt, times)
    table = np.loadtxt(out)  # what evo's file_interface.read_tum_trajectory_file does
    assert table.shape == (6, 8)
    np.testing.assert_allclose(table[:, 0], times, atol=1e-9)
    np.testing.assert_allclose(table[:, 1:4], gt[:, :3, 3], atol=1e-11)
    np.testing.assert_allclose(_quat_to_matrix(table[:, 4:8]), gt[:, :3, :3], atol=1e-6)
    with pytest.raises(ValueError, match="5 timestamps for 6 poses"):
        write_tum(tmp_path / "x.tum", gt, times[:5])
    assert not (tmp_path / "x.tum").exists()


def test_bad_times(tmp_path):
    p = tmp_path / "times.txt"
    p.write_text("0.0\n0.2\n0.1\n")
    with pytest.raises(InputError, match=r"times.txt:3: time 0.1 is before the previous one"):
        read_times(p)
    p.write_text("0.0 1.0\n")
    with pytest.raises(InputError, match=r"times.txt:1: 2 values, expected 1"):
        read_times(p)
