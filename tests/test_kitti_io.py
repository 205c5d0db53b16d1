"""KITTI I/O on real data: six real frames of odometry sequence 00 and the real raw calibration of 2011_09_26."""
import logging
import shutil

import cv2
import numpy as np
import pytest

from advo.depth.errors import InputError
from advo.pipeline.data.calib import Calib, read_raw_calib
from advo.pipeline.data.kitti import open_sequence

from _paths import SHARED  # noqa: E402
REAL = SHARED / "kitti" / "real"
RAW_CALIB = SHARED / "kitti" / "raw_calib" / "2011_09_26"
DRIVE = "2011_09_26_drive_0001_sync"

# sequence 00, calib.txt, by hand
FX0, CX0, CY0 = 718.856, 607.1928, 185.2157
P1_03, P2_03, P3_03 = -386.1448, 45.38225, -337.2877


# ------------------------------------------------------------------------------- odometry, real frames
def test_real_sequence_00_full_resolution():
    seq = open_sequence(REAL, "00")
    assert seq.name == "00" and seq.layout == "odometry" and len(seq) == 6
    assert seq.has_camera(0) and seq.has_camera(1) and not seq.has_camera(2)
    img = seq.image(0, cam=0)
    assert img.shape == (376, 1241, 3) and img.dtype == np.uint8
    grey = cv2.imread(str(REAL / "sequences/00/image_0/000000.png"), cv2.IMREAD_UNCHANGED)
    assert grey.ndim == 2
    for ch in range(3):  # grey promoted to 3 equal channels
        np.testing.assert_array_equal(img[..., ch], grey)
    assert seq.image_path(5, 0) == REAL / "sequences/00/image_0/000005.png"
    assert seq.image(5, 0).mean() != img.mean()
    assert seq.image(0, cam=1).shape == (376, 1241, 3)
    # image_1 holds frame 0 only
    with pytest.raises(InputError, match=r"image_1/000003.png: image not found"):
        seq.image(3, cam=1)
    with pytest.raises(InputError, match="no image folder for camera 2"):
        seq.image(0, cam=2)
    assert seq.depth(0, cam=0) is None
    # the one default-camera rule: colour 2, else grey 0; a named camera without images is refused
    assert seq.camera() == 0 and seq.camera(1) == 1
    with pytest.raises(InputError, match=r"sequences/00: no images of camera 3 \(image_3/\)"):
        seq.camera(3)


def test_real_sequence_00_calibration_poses_times():
    seq = open_sequence(REAL, "00")
    c = seq.calib
    np.testing.assert_array_equal(c.K(0), [[FX0, 0, CX0], [0, FX0, CY0], [0, 0, 1]])
    np.testing.assert_array_equal(c.K(2), c.K(0))
    assert c.image_size(0) == (1241, 376) and c.image_size(2) == (1241, 376)
    assert c.baseline(0, 1) == pytest.approx(-P1_03 / FX0, abs=1e-12)  # 0.5372 m
    assert c.baseline() == pytest.approx((P2_03 - P3_03) / FX0, abs=1e-12)  # 0.5323 m
    np.testing.assert_allclose(c.T_cam_cam0(2)[0, 3], P2_03 / FX0)
    tr = np.array((REAL / "sequences/00/calib.txt").read_text().splitlines()[4].split()[1:], float)
    np.testing.assert_array_equal(c.T_cam0_velo[:3].ravel(), tr)
    assert seq.poses.shape == (6, 4, 4)
    np.testing.assert_allclose(seq.poses[0], np.eye(4), atol=1e-6)
    assert seq.poses[5, 2, 3] == pytest.approx(np.loadtxt(REAL / "poses/00.txt")[5, 11])
    np.testing.assert_allclose(seq.timestamps, np.loadtxt(REAL / "sequences/00/times.txt"))


def test_real_sequence_00_agrees_with_pykitti():
    import pykitti

    ref = pykitti.odometry(str(REAL), "00").calib
    c = open_sequence(REAL / "sequences" / "00").calib
    for cam in range(4):
        np.testing.assert_allclose(c.P[cam], getattr(ref, f"P_rect_{cam}0"))
        np.testing.assert_allclose(c.T_cam_cam0(cam) @ c.T_cam0_velo, getattr(ref, f"T_cam{cam}_velo"), atol=1e-12)
    assert c.baseline(0, 1) == pytest.approx(ref.b_gray, rel=1e-7)
    assert c.baseline(2, 3) == pytest.approx(ref.b_rgb, rel=1e-7)


def test_open_forms_are_equivalent():
    a = open_sequence(REAL, "00")
    for b in (open_sequence(REAL, 0), open_sequence(REAL), open_sequence(REAL / "sequences" / "00")):
        assert b.name == a.name and len(b) == len(a)
        np.testing.assert_array_equal(b.poses, a.poses)
        assert b.calib == a.calib


def test_scaled_calibration():
    c = open_sequence(REAL, "00").calib
    s = c.scaled(620, 188)
    assert s.image_size(2) == (620, 188)
    sx, sy = 620 / 1241, 188 / 376
    # pixel centres kept (cv2.resize / F.interpolate with align_corners=False): c' = (c + 0.5) * s - 0.5;
    # the old expectation CX0 * sx (plain scaling) was off by (1 - s) / 2 = 0.25 px
    np.testing.assert_allclose(s.K(2), [[FX0 * sx, 0, (CX0 + 0.5) * sx - 0.5], [0, FX0 * sy, (CY0 + 0.5) * sy - 0.5], [0, 0, 1]])
    assert s.baseline() == pytest.approx(c.baseline(), rel=1e-12)
    assert s.K(2)[0, 0] / 620 == pytest.approx(c.K(2)[0, 0] / 1241, rel=1e-12)
    np.testing.assert_allclose(s.scaled(1241, 376).P[3], c.P[3], rtol=1e-12)
    with pytest.raises(InputError, match="no camera 7"):
        c.K(7)
    with pytest.raises(ValueError):
        c.P[2][0, 0] = 1.0  # frozen: the arrays are read-only


# --------------------------------------------------------------------------- odometry, tiny synthetic copy
def _odometry(tmp_path, n=3, size=(64, 32), depth=True):
    root = tmp_path / "odo"
    seq = root / "sequences" / "07"
    (seq / "image_2").mkdir(parents=True)
    (seq / "image_3").mkdir()
    rng = np.random.default_rng(0)
    for i in range(n):
        for cam in (2, 3):
            cv2.imwrite(str(seq / f"image_{cam}" / f"{i:06d}.png"), rng.integers(0, 255, (size[1], size[0], 3), np.uint8))
    shutil.copy(REAL / "sequences/00/calib.txt", seq / "calib.txt")
    (seq / "times.txt").write_text("".join(f"{0.1 * i:e}\n" for i in range(n)))
    (root / "poses").mkdir()
    shutil.copy(REAL / "poses/00.txt", root / "poses" / "07.txt")
    lines = (root / "poses" / "07.txt").read_text().splitlines()[:n]
    (root / "poses" / "07.txt").write_text("\n".join(lines) + "\n")
    if depth:
        (seq / "depth_2").mkdir()
        d = (np.arange(size[0] * size[1]).reshape(size[1], size[0]) % 5000).astype(np.uint16)
        cv2.imwrite(str(seq / "depth_2" / "000000.png"), d)
    return root, seq


def test_colour_order_and_depth(tmp_path):
    root, seq_dir = _odometry(tmp_path)
    seq = open_sequence(root, "07")
    assert len(seq) == 3 and seq.calib.image_size(2) == (64, 32) and seq.camera() == 2 and seq.camera(3) == 3
    bgr = cv2.imread(str(seq_dir / "image_2/000001.png"))
    np.testing.assert_array_equal(seq.image(1, 2), bgr[..., ::-1])
    d = seq.depth(0, 2)
    assert d.dtype == np.float32 and d.shape == (32, 64)
    assert d[0, 1] == pytest.approx(1 / 256) and d[0, 0] == 0  # metres*256, 0 = no depth
    raw = cv2.imread(str(seq_dir / "depth_2/000000.png"), cv2.IMREAD_UNCHANGED)
    np.testing.assert_allclose(d, raw / 256.0)
    assert seq.depth(1, 2) is None and seq.depth(0, 3) is None
    cv2.imwrite(str(seq_dir / "depth_2/000002.png"), np.zeros((32, 64), np.uint8))
    with pytest.raises(InputError, match=r"depth_2/000002.png: depth must be a 1-channel uint16"):
        seq.depth(2, 2)


def _replace_line(path, k, new):
    lines = path.read_text().splitlines()
    lines[k] = new
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize("breakage, needle", [
    (lambda s, r: (s / "calib.txt").unlink(), "calib.txt: calibration file not found"),
    (lambda s, r: _replace_line(s / "calib.txt", 2, "P2 7.1 0 1"), "calib.txt:3: malformed line"),
    (lambda s, r: _replace_line(s / "calib.txt", 3, "P3: 7.1 0 1"), "calib.txt:4: P3 has 3 values, expected 12"),
    (lambda s, r: _replace_line(s / "calib.txt", 1, "P1: " + "x " * 12), "calib.txt:2: P1 has a value that is not a number"),
    (lambda s, r: _replace_line(s / "calib.txt", 3, "Q3: 1 2"), "calib.txt: missing P3"),
    (lambda s, r: _replace_line(s / "calib.txt", 0, "P0: " + "0 " * 12), "P0: focal lengths fx=0 fy=0 must be positive"),
    (lambda s, r: [shutil.rmtree(s / f"image_{c}") for c in (2, 3)], "no image folder"),
    (lambda s, r: [p.unlink() for c in (2, 3) for p in (s / f"image_{c}").iterdir()], "no images (empty sequence)"),
    (lambda s, r: (s / "times.txt").write_text("0\n0.1\n"), "times.txt: 2 times for 3 frames"),
    (lambda s, r: (s / "times.txt").write_text("0\nabc\n0.2\n"), "times.txt:2: 'abc' is not a number"),
    (lambda s, r: (r / "poses/07.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0\n"), "07.txt: 1 poses for 3 frames"),
    (lambda s, r: (s / "image_2/000000.png").write_bytes(b"not a png"), "000000.png: cannot read image"),
])
def test_bad_odometry_input(tmp_path, breakage, needle):
    root, seq_dir = _odometry(tmp_path)
    breakage(seq_dir, root)
    with pytest.raises(InputError) as exc:
        open_sequence(root, "07")
    assert needle in str(exc.value) and "\n" not in str(exc.value)


def test_bad_paths(tmp_path):
    with pytest.raises(InputError, match="no such file or directory"):
        open_sequence(tmp_path / "nope")
    with pytest.raises(InputError, match="not a KITTI odometry or raw sequence"):
        open_sequence(tmp_path)
    root, _ = _odometry(tmp_path)
    with pytest.raises(InputError, match=r"sequences/05: no such sequence \(have 07\)"):
        open_sequence(root, 5)


# --------------------------------------------------------------------------- raw layout, real calibration
def _raw(tmp_path, n=None, size=(124, 37), oxts=False, depth=False):
    """Copy the real 2011_09_26 calibration and write tiny images (one per timestamp) beside it."""
    date = tmp_path / "raw" / "2011_09_26"
    date.mkdir(parents=True)
    for f in ("calib_cam_to_cam.txt", "calib_velo_to_cam.txt", "calib_imu_to_velo.txt"):
        shutil.copy(RAW_CALIB / f, date / f)
    drive = date / DRIVE
    drive.mkdir()
    stamps = (RAW_CALIB / DRIVE / "image_02_timestamps.txt").read_text().splitlines()
    stamps = stamps[:n] if n else stamps
    (drive / "image_02_timestamps.txt").write_text("\n".join(stamps) + "\n")
    img = np.zeros((size[1], size[0], 3), np.uint8)
    for cam in (2, 3):
        (drive / f"image_0{cam}" / "data").mkdir(parents=True)
        for i in range(len(stamps)):
            img[:] = (i, cam, 100)
            cv2.imwrite(str(drive / f"image_0{cam}" / "data" / f"{i:010d}.png"), img)
    if oxts:
        (drive / "oxts" / "data").mkdir(parents=True)
        rec = (RAW_CALIB / DRIVE / "oxts" / "data" / "0000000000.txt").read_text()
        for i in range(len(stamps)):
            (drive / "oxts" / "data" / f"{i:010d}.txt").write_text(rec)
    if depth:
        (drive / "depth_02" / "data").mkdir(parents=True)
        cv2.imwrite(str(drive / "depth_02" / "data" / f"{1:010d}.png"), np.full((size[1], size[0]), 2560, np.uint16))
    return tmp_path / "raw", date, drive


def _pykitti_raw_calib(date_dir):
    import pykitti

    ref = pykitti.raw.__new__(pykitti.raw)  # only the calibration parser: the fixture has no OXTS times
    ref.calib_path = str(date_dir)
    return ref._load_calib_cam_to_cam("calib_velo_to_cam.txt", "calib_cam_to_cam.txt")


def test_raw_calibration_real_files():
    c = read_raw_calib(RAW_CALIB)
    assert c.image_size(2) == (1242, 375)
    np.testing.assert_array_equal(c.K(2), [[721.5377, 0, 609.5593], [0, 721.5377, 172.854], [0, 0, 1]])
    assert c.baseline() == pytest.approx((44.85728 + 339.5242) / 721.5377, abs=1e-12)  # 0.5327 m
    ref = _pykitti_raw_calib(RAW_CALIB)
    for cam in range(4):
        np.testing.assert_array_equal(c.P[cam], ref[f"P_rect_{cam}0"])
    np.testing.assert_allclose(c.T_cam0_velo, ref["T_cam0_velo"], atol=1e-12)
    assert c.baseline(2, 3) == pytest.approx(ref["b_rgb"], rel=1e-7)
    assert c.baseline(0, 1) == pytest.approx(ref["b_gray"], rel=1e-7)


def test_raw_drive_with_tiny_images(tmp_path, caplog):
    root, date, drive = _raw(tmp_path, depth=True)
    with caplog.at_level(logging.WARNING, logger="advo.pipeline.data.kitti"):
        seq = open_sequence(drive)
    assert "intrinsics rescaled" in caplog.text
    assert seq.name == DRIVE and seq.layout == "raw" and len(seq) == 108
    assert seq.has_camera(2) and seq.has_camera(3) and not seq.has_camera(0)
    img = seq.image(7, 3)
    assert img.shape == (37, 124, 3) and tuple(img[0, 0]) == (100, 3, 7)  # RGB of the BGR written
    full = read_raw_calib(date)
    assert seq.calib.image_size(2) == (124, 37)
    np.testing.assert_allclose(seq.calib.P[2], full.scaled(124, 37).P[2], rtol=1e-12)
    assert seq.calib.baseline() == pytest.approx(full.baseline(), rel=1e-12)
    # 13:02:25.961661696 -> 13:02:26.064785152: nanoseconds kept
    assert seq.timestamps.shape == (108,) and seq.timestamps[0] == 0
    assert seq.timestamps[1] == pytest.approx(0.103123456, abs=1e-9)
    assert seq.poses is None  # one OXTS record for 108 frames
    assert seq.depth(0, 2) is None and float(seq.depth(1, 2)[3, 5]) == 10.0
    for other in (open_sequence(date, "0001"), open_sequence(date, 1), open_sequence(root, DRIVE)):
        assert other.name == DRIVE and len(other) == 108


def test_raw_poses_from_oxts(tmp_path):
    _, _, drive = _raw(tmp_path, n=3, oxts=True)
    seq = open_sequence(drive)
    assert seq.poses.shape == (3, 4, 4)
    np.testing.assert_allclose(seq.poses, np.tile(np.eye(4), (3, 1, 1)), atol=1e-9)  # the car did not move


@pytest.mark.parametrize("breakage, needle", [
    (lambda d: (d / "calib_cam_to_cam.txt").unlink(), "calib_cam_to_cam.txt: calibration file not found"),
    (lambda d: _replace_line(d / "calib_cam_to_cam.txt", 9, "P_rect_00 7.2e2"), "calib_cam_to_cam.txt:10: malformed line"),
    (lambda d: _replace_line(d / "calib_cam_to_cam.txt", 8, "S_rect_00: 1242"), "calib_cam_to_cam.txt:9: S_rect_00 has 1 values, expected 2"),
    (lambda d: _replace_line(d / "calib_velo_to_cam.txt", 1, "R: 1 0 0"), "calib_velo_to_cam.txt:2: R has 3 values, expected 9"),
    (lambda d: (d / DRIVE / "image_02_timestamps.txt").write_text("2011-09-26 13:02:25.96\nyesterday\n"), "image_02_timestamps.txt:2: not a timestamp"),
])
def test_bad_raw_input(tmp_path, breakage, needle):
    _, date, drive = _raw(tmp_path, n=4)
    breakage(date)
    with pytest.raises(InputError) as exc:
        open_sequence(drive)
    assert needle in str(exc.value) and "\n" not in str(exc.value)


def test_calib_dataclass_is_frozen():
    c = Calib(P={2: np.eye(3, 4), 3: np.eye(3, 4)}, sizes={2: (10, 5), 3: (10, 5)})
    with pytest.raises(AttributeError):
        c.T_cam0_velo = np.eye(4)
    assert c.baseline() == 0.0 and c.T_cam0_velo is None
