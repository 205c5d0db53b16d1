"""KITTI sequences on disk: the odometry layout and the raw layout behind one `Sequence` interface.

Layouts (auto-detected by `open_sequence`):

- odometry: ``ROOT/sequences/NN/image_0 .. image_3/*.png`` (0/1 grey left/right, 2/3 colour left/right),
  ``ROOT/sequences/NN/calib.txt`` (``P0..P3``, ``Tr``), ``ROOT/sequences/NN/times.txt`` (seconds) and
  ``ROOT/poses/NN.txt`` (ground truth ``T_w_cam0``, 12 values per line; sequences 00-10 only). The
  synthetic world adds ``depth_2/``, ``depth_3/`` beside the image folders.
- raw: ``ROOT/DATE/DATE_drive_XXXX_sync/image_00 .. image_03/data/*.png`` with the calibration of the
  day at ``ROOT/DATE/calib_cam_to_cam.txt`` (``P_rect_0X``, ``S_rect_0X``, ``R_rect_00``),
  ``calib_velo_to_cam.txt`` and ``calib_imu_to_velo.txt``; times from ``image_0X/timestamps.txt``
  (also accepted: ``image_0X_timestamps.txt`` in the drive folder, or ``oxts/timestamps.txt``); optional
  ``depth_02/data``, ``depth_03/data``.

Conventions
- Camera numbers are 0..3 in both layouts. Frames are the image files of the camera folder holding
  the most images (file stems, in `advo.pipeline.data.frames.list_frames` order); other cameras use the same stems.
- The calibration is a `advo.pipeline.data.calib.Calib` (its conventions are there).
- Image sizes come from the image files (header only). The raw calibration also states a rectified
  size (``S_rect_0X``); if the images on disk have another size (a resized copy of KITTI), the
  intrinsics are rescaled to the images and a warning is logged.
- Depth PNGs are uint16 with metres * 256; 0 means no depth. ``depth()`` returns None when the
  sequence has no depth folder for that camera or no file for that frame.
- Raw poses: from OXTS (pykitti), as ``T_w_cam0`` relative to the first frame, when ``oxts/data``
  holds one record per frame; otherwise None. Raw timestamps are seconds since the first frame.
"""
from __future__ import annotations

import logging
import os
import re
from datetime import datetime
from pathlib import Path

import numpy as np

from advo.depth.errors import InputError
from advo.depth.rig import scale_projection
from advo.pipeline.data.calib import CAMERAS, Calib, read_calib_file, read_odometry_calib, read_raw_calib
from advo.pipeline.data.frames import IMAGE_EXTS, list_frames  # noqa: F401  (IMAGE_EXTS: re-exported)
from advo.vo.pose_io import read_kitti_poses, read_times

log = logging.getLogger(__name__)

_RAW_DRIVE = re.compile(r"^(\d{4}_\d{2}_\d{2})_drive_(\d{4})_(sync|extract)$")
_DATE = re.compile(r"^\d{4}_\d{2}_\d{2}$")

__all__ = ["CameraImages", "Sequence", "open_sequence", "sequence_names"]


# ------------------------------------------------------------------------------------------ sequences
def image_size(path: Path) -> tuple[int, int]:
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:  # header only
            return im.size
    except (OSError, UnidentifiedImageError):
        raise InputError(f"{path}: cannot read image") from None


class Sequence:
    """One KITTI sequence (odometry or raw layout); see the module docstring for the conventions.

    Attributes: ``name``, ``layout`` ("odometry" or "raw"), ``path`` (sequence folder), ``calib``
    (`Calib`), ``poses`` ((N,4,4) float64 ``T_w_cam0`` or None), ``timestamps`` ((N,) s or None).
    """

    def __init__(self, name: str, layout: str, path: Path, image_dirs: dict[int, Path],
                 depth_dirs: dict[int, Path], calib: Calib, poses: np.ndarray | None,
                 timestamps: np.ndarray | None, stems: list[str], exts: dict[int, str]):
        self.name = name
        self.layout = layout
        self.path = path
        self._image_dirs = image_dirs
        self._depth_dirs = depth_dirs
        self.calib = calib
        self.poses = poses
        self.timestamps = timestamps
        self._stems = stems
        self._exts = exts

    def __len__(self) -> int:
        return len(self._stems)

    def head(self, n: int | None) -> "Sequence":
        """The first ``n`` frames as a sequence of their own (poses and times cut alike); ``self`` when
        ``n`` is None or not below the length (``--max-frames``)."""
        if n is None or n >= len(self):
            return self
        if n < 1:
            raise InputError(f"{self.path}: cannot keep {n} frames")
        cut = (lambda a: None if a is None else a[:n])
        return Sequence(self.name, self.layout, self.path, self._image_dirs, self._depth_dirs, self.calib,
                        cut(self.poses), cut(self.timestamps), self._stems[:n], self._exts)

    def __repr__(self) -> str:
        cams = [c for c in CAMERAS if self.has_camera(c)]
        return f"Sequence({self.name!r}, {self.layout}, {len(self)} frames, cameras {cams})"

    def image_folders(self) -> list[Path]:
        """The folders holding the sequence's frames, one per camera."""
        return list(self._image_dirs.values())

    def has_camera(self, cam: int) -> bool:
        """True when the sequence has a non-empty image folder for camera ``cam``."""
        return cam in self._exts

    def camera(self, cam: int | None = None) -> int:
        """The camera a stage reads: ``cam`` when given, else the default: colour camera 2, or grey camera 0
        (promoted to RGB when read) for sequences without colour images, such as KITTI's ``image_0``-only
        odometry download. `InputError` when the sequence has no images of that camera."""
        cam = (2 if self.has_camera(2) else 0) if cam is None else int(cam)
        if not self.has_camera(cam):
            folder = {"odometry": f"image_{cam}/", "raw": f"image_0{cam}/data/"}.get(self.layout, "images and videos are camera 2")
            raise InputError(f"{self.path}: no images of camera {cam} ({folder})")
        return cam

    def _index(self, i: int) -> int:
        n = len(self._stems)
        if not -n <= i < n:
            raise IndexError(f"frame {i} out of range for {self.name} ({n} frames)")
        return i % n

    def image_path(self, i: int, cam: int = 2) -> Path:
        """Path of frame ``i`` of camera ``cam`` (it may not exist if that camera lacks the frame)."""
        if cam not in self._image_dirs:
            raise InputError(f"{self.path}: no image folder for camera {cam}")
        return self._image_dirs[cam] / (self._stems[self._index(i)] + self._exts.get(cam, ".png"))

    def image(self, i: int, cam: int = 2) -> np.ndarray:
        """Frame ``i`` of camera ``cam`` as (H,W,3) uint8 RGB (grey cameras repeated to 3 channels)."""
        import cv2

        path = self.image_path(i, cam)
        if not path.is_file():
            raise InputError(f"{path}: image not found")
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)  # grey files come back as 3 equal channels
        if img is None:
            raise InputError(f"{path}: cannot read image")
        # One size per sequence: the calibration's, taken from the camera's first frame. Every consumer
        # (cache, run, baseline, depth training) reads frames here, so none silently resizes a stray one.
        size = self.calib.sizes.get(cam)
        if size is not None and (img.shape[1], img.shape[0]) != size:
            raise InputError(f"{path}: frame is {img.shape[1]}x{img.shape[0]}, the sequence's frames are "
                             f"{size[0]}x{size[1]} (its first frame's size): frames of one sequence must have one size")
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)

    def depth(self, i: int, cam: int = 2) -> np.ndarray | None:
        """Depth of frame ``i`` of camera ``cam``: (H,W) float32 metres, 0 = none; None without a depth file."""
        import cv2

        folder = self._depth_dirs.get(cam)
        if folder is None:
            return None
        path = folder / (self._stems[self._index(i)] + ".png")
        if not path.is_file():
            return None
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise InputError(f"{path}: cannot read depth image")
        if raw.dtype != np.uint16 or raw.ndim != 2:
            raise InputError(f"{path}: depth must be a 1-channel uint16 PNG (metres*256), got {raw.dtype} {raw.shape}")
        return raw.astype(np.float32) / np.float32(256.0)


class CameraImages:
    """The frames of one camera of a `Sequence` as a lazy list: ``len()`` and ``[i] -> (H, W, 3) uint8 RGB``.

    Consumers that read every k-th frame (point clouds) keep memory bounded with it.
    """

    def __init__(self, seq: Sequence, cam: int):
        self.seq, self.cam = seq, cam

    def __len__(self) -> int:
        return len(self.seq)

    def __getitem__(self, i: int) -> np.ndarray:
        return self.seq.image(i, self.cam)


class FrameSpan:
    """Frames ``[start, stop)`` of any lazy frame list (``len()`` and ``[i]``), itself a lazy list: a stretch of a
    drive handed to a consumer that reads from its frame 0 (the classical tracker, a cloud of a sub-range)."""

    def __init__(self, frames, start: int, stop: int):
        self.frames, self.start, self.stop = frames, start, stop

    def __len__(self) -> int:
        return self.stop - self.start

    def __getitem__(self, i: int):
        if not 0 <= i < len(self):
            raise IndexError(i)
        return self.frames[self.start + i]


def _frames(seq_dir: Path, image_dirs: dict[int, Path]) -> tuple[list[str], dict[int, str], dict[int, Path]]:
    """Frame stems from the fullest camera folder; per-camera extension and first image."""
    if not image_dirs:
        raise InputError(f"{seq_dir}: no image folder (expected image_0..image_3 or image_00..image_03/data)")
    listed = {c: list_frames(d) for c, d in image_dirs.items()}
    listed = {c: f for c, f in listed.items() if f}
    if not listed:
        raise InputError(f"{next(iter(image_dirs.values()))}: no images (empty sequence)")
    ref = max(listed, key=lambda c: (len(listed[c]), c in (2, 3)))
    stems = [p.stem for p in listed[ref]]
    exts = {c: f[0].suffix for c, f in listed.items()}
    first = {c: f[0] for c, f in listed.items()}
    return stems, exts, first


def _sizes(first: dict[int, Path]) -> dict[int, tuple[int, int]]:
    sizes = {c: image_size(p) for c, p in first.items()}
    ref = sizes.get(2) or next(iter(sizes.values()))
    return {c: sizes.get(c, ref) for c in CAMERAS}  # KITTI's rectified cameras share one size


def _check_count(path: Path, what: str, n: int, frames: int) -> None:
    if n != frames:
        raise InputError(f"{path}: {n} {what} for {frames} frames")


def _open_odometry(seq_dir: Path, root: Path | None) -> Sequence:
    image_dirs = {c: seq_dir / f"image_{c}" for c in CAMERAS if (seq_dir / f"image_{c}").is_dir()}
    stems, exts, first = _frames(seq_dir, image_dirs)
    calib = read_odometry_calib(seq_dir / "calib.txt", _sizes(first))
    depth_dirs = {c: seq_dir / f"depth_{c}" for c in CAMERAS if (seq_dir / f"depth_{c}").is_dir()}
    times = None
    if (seq_dir / "times.txt").exists():
        times = read_times(seq_dir / "times.txt")
        _check_count(seq_dir / "times.txt", "times", len(times), len(stems))
    poses = None
    pose_file = root / "poses" / f"{seq_dir.name}.txt" if root is not None else None
    if pose_file is not None and pose_file.exists():
        poses = read_kitti_poses(pose_file)
        _check_count(pose_file, "poses", len(poses), len(stems))
    return Sequence(seq_dir.name, "odometry", seq_dir, image_dirs, depth_dirs, calib, poses, times, stems, exts)


def _parse_raw_times(path: Path) -> np.ndarray:
    """``YYYY-MM-DD HH:MM:SS.fffffffff`` lines -> seconds since the first line (nanoseconds kept)."""
    stamps = []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        s = line.strip()
        if not s:
            continue
        head, _, frac = s.partition(".")
        try:
            base = datetime.strptime(head, "%Y-%m-%d %H:%M:%S")
            ns = int((frac + "000000000")[:9]) if frac else 0
            if frac and not frac.isdigit():
                raise ValueError
        except ValueError:
            raise InputError(f"{path}:{lineno}: not a timestamp 'YYYY-MM-DD HH:MM:SS.fff'") from None
        stamps.append((base, ns))
    if not stamps:
        raise InputError(f"{path}: empty timestamp file")
    t0, ns0 = stamps[0]
    return np.array([(b - t0).total_seconds() + (ns - ns0) * 1e-9 for b, ns in stamps])


def _raw_poses(drive_dir: Path, calib_dir: Path, frames: int) -> np.ndarray | None:
    oxts = sorted((drive_dir / "oxts" / "data").glob("*.txt"))
    if len(oxts) != frames:
        if oxts:
            log.info("%s: %d OXTS records for %d frames; no poses", drive_dir / "oxts", len(oxts), frames)
        return None
    import pykitti.utils as ku

    imu2velo = read_calib_file(calib_dir / "calib_imu_to_velo.txt", {"R": 9, "T": 3})
    velo2cam = read_calib_file(calib_dir / "calib_velo_to_cam.txt", {"R": 9, "T": 3})
    c2c = read_calib_file(calib_dir / "calib_cam_to_cam.txt", {"R_rect_00": 9})
    T_velo_imu = ku.transform_from_rot_trans(imu2velo["R"], imu2velo["T"])
    R_rect = np.eye(4)
    R_rect[:3, :3] = c2c["R_rect_00"].reshape(3, 3)
    T_cam0_imu = R_rect @ ku.transform_from_rot_trans(velo2cam["R"], velo2cam["T"]) @ T_velo_imu
    try:
        packets = ku.load_oxts_packets_and_poses([str(p) for p in oxts])
    except (ValueError, TypeError) as exc:
        raise InputError(f"{drive_dir / 'oxts' / 'data'}: malformed OXTS record ({exc})") from None
    T_w_cam0 = np.stack([o.T_w_imu for o in packets]) @ np.linalg.inv(T_cam0_imu)
    return np.linalg.inv(T_w_cam0[0]) @ T_w_cam0  # first frame = identity, as the odometry poses


def _open_raw(drive_dir: Path) -> Sequence:
    calib_dir = drive_dir.parent
    image_dirs = {c: drive_dir / f"image_0{c}" / "data" for c in CAMERAS if (drive_dir / f"image_0{c}" / "data").is_dir()}
    stems, exts, first = _frames(drive_dir, image_dirs)
    calib = read_raw_calib(calib_dir)
    actual = _sizes(first)
    P = dict(calib.P)
    for c in first:
        if actual[c] != calib.sizes[c]:
            log.warning("%s: images of camera %d are %dx%d, calibration says %dx%d: intrinsics rescaled",
                        drive_dir, c, *actual[c], *calib.sizes[c])
            P[c] = scale_projection(P[c], calib.sizes[c], actual[c])
    calib = Calib(P=P, sizes={c: actual[c] if c in first else calib.sizes[c] for c in CAMERAS},
                  T_cam0_velo=calib.T_cam0_velo, source=calib.source)
    depth_dirs = {c: drive_dir / f"depth_0{c}" / "data" for c in CAMERAS
                  if (drive_dir / f"depth_0{c}" / "data").is_dir()}
    ref = max(first, key=lambda c: c in (2, 3))
    times = None
    for cand in (drive_dir / f"image_0{ref}" / "timestamps.txt", drive_dir / f"image_0{ref}_timestamps.txt",
                 drive_dir / "oxts" / "timestamps.txt"):
        if cand.exists():
            times = _parse_raw_times(cand)
            _check_count(cand, "timestamps", len(times), len(stems))
            break
    poses = _raw_poses(drive_dir, calib_dir, len(stems))
    return Sequence(drive_dir.name, "raw", drive_dir, image_dirs, depth_dirs, calib, poses, times, stems, exts)


def _is_odometry_seq(p: Path) -> bool:
    return (p / "calib.txt").exists() or any((p / f"image_{c}").is_dir() for c in CAMERAS)


def _is_raw_drive(p: Path) -> bool:
    return bool(_RAW_DRIVE.match(p.name)) or any((p / f"image_0{c}" / "data").is_dir() for c in CAMERAS)


def sequence_names(root: str | os.PathLike) -> list[str]:
    """Every sequence under a root, for `open_sequence(root, name)`: an odometry root's ``sequences/*``,
    or a raw root's drives (``DATE/DATE_drive_*``); [] for anything else."""
    root = Path(root)
    if (root / "sequences").is_dir():
        return sorted(d.name for d in (root / "sequences").iterdir() if d.is_dir())
    if not root.is_dir():
        return []
    return sorted(d.name for date in root.iterdir() if date.is_dir() for d in date.iterdir() if d.is_dir() and "_drive_" in d.name)


def open_sequence(path_or_root: str | os.PathLike, seq: str | int | None = None) -> Sequence:
    """Open a KITTI sequence, detecting the layout.

    Accepted forms:
    - ``open_sequence(ROOT, "00")`` or ``(ROOT, 0)``: odometry root holding ``sequences/`` (and ``poses/``);
      with ``seq=None`` a root holding exactly one sequence opens that one.
    - ``open_sequence(ROOT/sequences/00)``: an odometry sequence folder (poses from ``../../poses``).
    - ``open_sequence(ROOT/2011_09_26/2011_09_26_drive_0001_sync)``: a raw drive folder.
    - ``open_sequence(ROOT/2011_09_26, "0001")`` / ``(ROOT/2011_09_26, 1)``: a raw date folder and drive;
      ``open_sequence(ROOT, "2011_09_26_drive_0001_sync")``: a raw root and the drive's folder name.
    """
    p = Path(path_or_root)
    if not p.exists():
        raise InputError(f"{p}: no such file or directory")
    if not p.is_dir():
        raise InputError(f"{p}: not a directory (expected a KITTI root or sequence folder)")
    if seq is None:
        if _is_raw_drive(p):
            return _open_raw(p)
        if _is_odometry_seq(p):
            root = p.parent.parent if p.parent.name == "sequences" else None
            return _open_odometry(p, root)
        if (p / "sequences").is_dir():
            names = sorted(d.name for d in (p / "sequences").iterdir() if d.is_dir())
            if len(names) == 1:
                return _open_odometry(p / "sequences" / names[0], p)
            raise InputError(f"{p}: odometry root with sequences {', '.join(names) or '(none)'}: name one")
        raise InputError(f"{p}: not a KITTI odometry or raw sequence")
    s = str(seq)
    if (p / "sequences").is_dir():
        name = f"{int(s):02d}" if s.isdigit() else s
        d = p / "sequences" / name
        if not d.is_dir():
            names = sorted(x.name for x in (p / "sequences").iterdir() if x.is_dir())
            raise InputError(f"{d}: no such sequence (have {', '.join(names) or 'none'})")
        return _open_odometry(d, p)
    m = _RAW_DRIVE.match(s)
    if m:
        for d in (p / m.group(1) / s, p / s):
            if d.is_dir():
                return _open_raw(d)
        raise InputError(f"{p / m.group(1) / s}: no such raw drive")
    if _DATE.match(p.name) and s.isdigit():
        d = p / f"{p.name}_drive_{int(s):04d}_sync"
        if not d.is_dir():
            raise InputError(f"{d}: no such raw drive")
        return _open_raw(d)
    raise InputError(f"{p}: cannot find sequence {s!r} (odometry root with sequences/, or raw date folder)")
