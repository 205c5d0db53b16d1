"""KITTI layouts on disk: the odometry layout and the raw layout, written frame by frame.

Odometry (``--layout odometry``)::

    ROOT/sequences/NN/image_2/%06d.png, image_3/%06d.png     colour cameras 2 and 3 (RGB PNG)
    ROOT/sequences/NN/depth_2/%06d.png, depth_3/%06d.png     exact depth: uint16 = metres * 256, 0 = none
    (grey renders: image_0/, image_1/ grey PNG and depth_0/, depth_1/, as KITTI's cameras 0 and 1)
    ROOT/sequences/NN/calib.txt, times.txt                   as KITTI (P0..P3, Tr; seconds)
    ROOT/sequences/NN/synth_config.yaml                      the resolved `SynthConfig`
    ROOT/poses/NN.txt                                        T_w_cam0 rows of the rendered frames

Raw (``--layout raw``; DATE = 2011_09_26, the calibration template's day, drive = NN)::

    ROOT/DATE/calib_cam_to_cam.txt, calib_velo_to_cam.txt, calib_imu_to_velo.txt
    ROOT/DATE/DATE_drive_00NN_sync/image_02/data/%010d.png, image_02/timestamps.txt (and image_03)
    ROOT/DATE/DATE_drive_00NN_sync/depth_02/data/%010d.png, depth_03/data/%010d.png
    ROOT/DATE/DATE_drive_00NN_sync/oxts/data/%010d.txt, oxts/timestamps.txt, oxts/dataformat.txt
    ROOT/DATE/DATE_drive_00NN_sync/synth_config.yaml, synth_poses.txt (T_w_cam0 rows, as poses/NN.txt)

The OXTS records hold the IMU pose of every frame (``T_w_imu = T_w_cam0 @ T_cam0_imu``, with the
first source frame's IMU axes as east-north-up), as latitude/longitude by the inverse of pykitti's
Mercator formula, so pykitti.raw (and `advo.pipeline.data.kitti`) recover the poses.

Every file is written to a temporary name and renamed, so a reader never sees half a PNG. Frame
files of an earlier, longer run beyond the new frame count are removed.
"""
from __future__ import annotations

import datetime as dt
import math
import os
import re
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np

from advo.depth.engine.atomic import atomic_write_text
from advo.depth.errors import InputError
from advo.pipeline.synth.calib import RAW_DATE, StereoRig, odometry_calib_text, raw_calib_texts, raw_T_cam0_imu

DEPTH_SCALE = 256.0
# zlib level 1 with the SUB filter: as fast as OpenCV's default here, and depth PNGs half the size
PNG_PARAMS = [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB, cv2.IMWRITE_PNG_COMPRESSION, 1]
RAW_T0 = dt.datetime(2011, 9, 26, 13, 0, 0)
LAT0, LON0, ALT0 = 49.011, 8.4235, 116.0  # Karlsruhe, where KITTI drove
EARTH_R = 6378137.0  # pykitti's earth radius
OXTS_FORMAT = """lat:   latitude of the oxts-unit (deg)
lon:   longitude of the oxts-unit (deg)
alt:   altitude of the oxts-unit (m)
roll:  roll angle (rad),    0 = level, positive = left side up,      range: -pi   .. +pi
pitch: pitch angle (rad),   0 = level, positive = front down,        range: -pi/2 .. +pi/2
yaw:   heading (rad),       0 = east,  positive = counter clockwise, range: -pi   .. +pi
vn:    velocity towards north (m/s)
ve:    velocity towards east (m/s)
vf:    forward velocity, i.e. parallel to earth-surface (m/s)
vl:    leftward velocity, i.e. parallel to earth-surface (m/s)
vu:    upward velocity, i.e. perpendicular to earth-surface (m/s)
ax:    acceleration in x, i.e. in direction of vehicle front (m/s^2)
ay:    acceleration in y, i.e. in direction of vehicle left (m/s^2)
ay:    acceleration in z, i.e. in direction of vehicle top (m/s^2)
af:    forward acceleration (m/s^2)
al:    leftward acceleration (m/s^2)
au:    upward acceleration (m/s^2)
wx:    angular rate around x (rad/s)
wy:    angular rate around y (rad/s)
wz:    angular rate around z (rad/s)
wf:    angular rate around forward axis (rad/s)
wl:    angular rate around leftward axis (rad/s)
wu:    angular rate around upward axis (rad/s)
pos_accuracy:  velocity accuracy (north/east in m)
vel_accuracy:  velocity accuracy (north/east in m/s)
navstat:       navigation status (see navstat_to_string)
numsats:       number of satellites tracked by primary GPS receiver
posmode:       position mode of primary GPS receiver (see gps_mode_to_string)
velmode:       velocity mode of primary GPS receiver (see gps_mode_to_string)
orimode:       orientation mode of primary GPS receiver (see gps_mode_to_string)
"""


def depth_png(depth: np.ndarray) -> np.ndarray:
    """(H,W) float metres -> uint16 KITTI depth (metres * 256, rounded; 0 = none or beyond 255.99 m)."""
    q = np.rint(np.asarray(depth, dtype=np.float64) * DEPTH_SCALE)
    return np.where((q > 0) & (q <= 65535), q, 0).astype(np.uint16)


def _write_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
    os.replace(tmp, path)


def _encode(path: Path, img: np.ndarray) -> None:
    ok, buf = cv2.imencode(".png", img, PNG_PARAMS)
    if not ok:  # pragma: no cover - cv2 only fails on unsupported arrays
        raise RuntimeError(f"{path}: PNG encoding failed")
    _write_bytes(path, buf.tobytes())


def _remove_stale(folder: Path, n_frames: int, digits: int, ext: str) -> None:
    pat = re.compile(rf"^(\d{{{digits}}}){re.escape(ext)}$")
    if not folder.is_dir():
        return
    for f in folder.iterdir():
        m = pat.match(f.name)
        if m and int(m.group(1)) >= n_frames:
            f.unlink()


class FrameWriter:
    """Writes the frames of one sequence (thread-pooled PNG encoding, at most a few frames pending)."""

    def __init__(self, layout: "Layout", threads: int = 1):
        self.layout = layout
        self._pool = ThreadPoolExecutor(max_workers=max(1, threads))
        self._pending: list[Future] = []
        self._limit = 4 * max(1, threads)

    def write(self, i: int, rgb: np.ndarray, depth: np.ndarray) -> None:
        """Frame ``i`` of the layout's two cameras: ``rgb`` (2,H,W,3) uint8 RGB (or (2,H,W) uint8 grey),
        ``depth`` (2,H,W) float32 metres."""
        grey = rgb.ndim == 3
        if rgb.shape[0] != 2 or (not grey and (rgb.ndim != 4 or rgb.shape[-1] != 3)) or depth.shape != rgb.shape[:3]:
            raise ValueError(f"expected rgb (2,H,W,3) or grey (2,H,W) and depth (2,H,W), got {rgb.shape} and {depth.shape}")
        jobs = []
        for c, cam in enumerate(self.layout.cams):
            img = rgb[c] if grey else rgb[c][..., ::-1]
            jobs.append((self.layout.image_path(i, cam), np.ascontiguousarray(img)))
            jobs.append((self.layout.depth_path(i, cam), depth_png(depth[c])))
        for path, img in jobs:
            self._pending.append(self._pool.submit(_encode, path, img))
        while len(self._pending) > self._limit:
            self._pending.pop(0).result()

    def close(self) -> None:
        for f in self._pending:
            f.result()
        self._pending.clear()
        self._pool.shutdown()


class Layout:
    """Paths and metadata of one layout; `prepare` writes everything but the frames. ``cams``: the two
    cameras written, (2, 3) colour as by default or (0, 1) grey as KITTI's cameras 0 and 1."""

    cams: tuple[int, int] = (2, 3)

    def sequence_dir(self) -> Path:  # pragma: no cover - interface
        raise NotImplementedError

    def image_path(self, i: int, cam: int) -> Path:  # pragma: no cover - interface
        raise NotImplementedError

    def depth_path(self, i: int, cam: int) -> Path:  # pragma: no cover - interface
        raise NotImplementedError


class OdometryLayout(Layout):
    def __init__(self, root: Path, seq: str, cams: tuple[int, int] = (2, 3)):
        self.cams = tuple(cams)
        self.root, self.seq = Path(root), seq
        self.dir = self.root / "sequences" / seq

    def sequence_dir(self) -> Path:
        return self.dir

    def image_path(self, i: int, cam: int) -> Path:
        return self.dir / f"image_{cam}" / f"{i:06d}.png"

    def depth_path(self, i: int, cam: int) -> Path:
        return self.dir / f"depth_{cam}" / f"{i:06d}.png"

    def check(self, rig: StereoRig) -> None:
        pass

    def prepare(self, rig: StereoRig, pose_lines, times: np.ndarray, poses: np.ndarray) -> None:
        n = len(pose_lines)
        for cam in self.cams:
            for kind in ("image", "depth"):
                folder = self.dir / f"{kind}_{cam}"
                folder.mkdir(parents=True, exist_ok=True)
                _remove_stale(folder, n, 6, ".png")
        atomic_write_text(self.dir / "calib.txt", odometry_calib_text(rig))
        atomic_write_text(self.dir / "times.txt", "".join(f"{t:e}\n" for t in times))
        atomic_write_text(self.root / "poses" / f"{self.seq}.txt", "".join(f"{line}\n" for line in pose_lines))

    def config_path(self) -> Path:
        return self.dir / "synth_config.yaml"


class RawLayout(Layout):
    def __init__(self, root: Path, seq: str, cams: tuple[int, int] = (2, 3)):
        self.cams = tuple(cams)
        self.root = Path(root)
        drive = int(seq)
        self.date_dir = self.root / RAW_DATE
        self.dir = self.date_dir / f"{RAW_DATE}_drive_{drive:04d}_sync"

    def sequence_dir(self) -> Path:
        return self.dir

    def image_path(self, i: int, cam: int) -> Path:
        return self.dir / f"image_0{cam}" / "data" / f"{i:010d}.png"

    def depth_path(self, i: int, cam: int) -> Path:
        return self.dir / f"depth_0{cam}" / "data" / f"{i:010d}.png"

    def check(self, rig: StereoRig) -> None:
        """Drives of one day share its calibration: refuse to overwrite one made for another size."""
        for name, text in raw_calib_texts(rig).items():
            path = self.date_dir / name
            if path.exists() and path.read_text() != text:
                raise InputError(f"{path}: holds another calibration (a drive of another --size or camera?); the drives "
                                 f"of one day share it: use the same --size or another --out")

    def prepare(self, rig: StereoRig, pose_lines, times: np.ndarray, poses: np.ndarray) -> None:
        n = len(pose_lines)
        for name, text in raw_calib_texts(rig).items():
            atomic_write_text(self.date_dir / name, text)
        stamps = "".join(_raw_stamp(t) + "\n" for t in times)
        for cam in self.cams:
            for kind in ("image", "depth"):
                folder = self.dir / f"{kind}_0{cam}" / "data"
                folder.mkdir(parents=True, exist_ok=True)
                _remove_stale(folder, n, 10, ".png")
            atomic_write_text(self.dir / f"image_0{cam}" / "timestamps.txt", stamps)
        oxts = self.dir / "oxts" / "data"
        oxts.mkdir(parents=True, exist_ok=True)
        _remove_stale(oxts, n, 10, ".txt")
        for i, rec in enumerate(oxts_records(poses, times)):
            atomic_write_text(oxts / f"{i:010d}.txt", rec + "\n")
        atomic_write_text(self.dir / "oxts" / "timestamps.txt", stamps)
        atomic_write_text(self.dir / "oxts" / "dataformat.txt", OXTS_FORMAT)
        atomic_write_text(self.dir / "synth_poses.txt", "".join(f"{line}\n" for line in pose_lines))

    def config_path(self) -> Path:
        return self.dir / "synth_config.yaml"


def make_layout(kind: str, root: Path, seq: str, cams: tuple[int, int] = (2, 3)) -> Layout:
    return OdometryLayout(root, seq, cams) if kind == "odometry" else RawLayout(root, seq, cams)


def _raw_stamp(seconds: float) -> str:
    ns = int(round(seconds * 1e9))
    t = RAW_T0 + dt.timedelta(seconds=ns // 1_000_000_000)
    return f"{t:%Y-%m-%d %H:%M:%S}.{ns % 1_000_000_000:09d}"


def oxts_records(poses: np.ndarray, times: np.ndarray) -> list[str]:
    """OXTS lines (30 values) for camera-0 poses (N,4,4) at ``times`` (N,) seconds.

    The world of ``poses`` becomes east-north-up through the IMU axes of the frame whose camera pose
    is the identity (the source's first frame): ``T_enu_imu = T_imu_cam0 @ T_w_cam0 @ T_cam0_imu``.
    """
    from advo.vo.geometry import matrix_to_euler

    T_cam0_imu = raw_T_cam0_imu()
    T = np.linalg.inv(T_cam0_imu) @ poses @ T_cam0_imu
    pos, R = T[:, :3, 3], T[:, :3, :3]
    rpy = matrix_to_euler(R)  # R = Rz(yaw) Ry(pitch) Rx(roll): (roll, pitch, yaw)
    scale = math.cos(math.radians(LAT0))
    mx0 = scale * EARTH_R * math.radians(LON0)
    my0 = scale * EARTH_R * math.log(math.tan(math.radians(90.0 + LAT0) / 2))
    rel = pos - pos[0]
    lon = np.degrees((mx0 + rel[:, 0]) / (scale * EARTH_R))
    lat = np.degrees(2 * np.arctan(np.exp((my0 + rel[:, 1]) / (scale * EARTH_R)))) - 90.0
    alt = ALT0 + rel[:, 2]
    n = len(poses)
    dts = np.diff(times) if n > 1 else np.array([0.1])
    dts = np.where(dts > 0, dts, 0.1)
    vel = np.zeros((n, 3))
    if n > 1:
        vel[:-1] = np.diff(pos, axis=0) / dts[:, None]
        vel[-1] = vel[-2]
    acc = np.zeros((n, 3))
    if n > 2:
        acc[:-1] = np.diff(vel, axis=0) / dts[:, None]
        acc[-1] = acc[-2]
    acc[:, 2] += 9.81  # the IMU feels gravity
    omega = np.zeros((n, 3))
    if n > 1:
        rel_R = np.einsum("nji,njk->nik", R[:-1], R[1:])
        angle = np.arccos(np.clip((np.trace(rel_R, axis1=1, axis2=2) - 1) / 2, -1, 1))
        axis = np.stack([rel_R[:, 2, 1] - rel_R[:, 1, 2], rel_R[:, 0, 2] - rel_R[:, 2, 0], rel_R[:, 1, 0] - rel_R[:, 0, 1]], 1)
        sin = np.sin(angle)[:, None]
        omega[:-1] = np.where(sin > 1e-12, axis / np.maximum(2 * sin, 1e-12) * angle[:, None], axis / 2) / dts[:, None]
        omega[-1] = omega[-2]
    v_body = np.einsum("nji,nj->ni", R, vel)
    a_body = np.einsum("nji,nj->ni", R, acc)
    lines = []
    for i in range(n):
        vals = [lat[i], lon[i], alt[i], rpy[i, 0], rpy[i, 1], rpy[i, 2], vel[i, 1], vel[i, 0],
                v_body[i, 0], v_body[i, 1], vel[i, 2], *a_body[i], *a_body[i], *omega[i], *omega[i], 0.02, 0.02]
        lines.append(" ".join(f"{v:.17g}" for v in vals) + " 4 10 6 6 6")
    return lines
