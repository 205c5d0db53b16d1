"""What ``--input`` accepts (``advo run``, ``advo depth predict``), opened as one `advo.pipeline.data.kitti.Sequence`.

- a KITTI odometry sequence or raw drive (any form `advo.pipeline.data.kitti.open_sequence` takes);
- a folder of images (PNG/JPEG, sorted by name), or one image file;
- a video file: its frames are decoded once with OpenCV into ``WORK_DIR/frames/`` (reused when complete)
  and then read like a folder of images.

Images and videos become a one-camera sequence (camera 2). Their calibration: a KITTI-style ``calib.txt``
(``calib_file``), or the camera's intrinsics with the stereo baseline the depth net was trained with
(metric scale comes from that baseline; `advo run` passes the depth checkpoint's training rig unless
``--baseline`` overrides it, see `advo.depth.rig`): then P3 places a virtual right camera ``baseline`` metres
to the right, so every consumer reads ``calib.baseline()``. With ``need_calib=False`` (``advo depth
predict``, whose disparities need no camera) images may also come without one: an empty `Calib`.
"""
from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

from advo.depth.errors import InputError
from advo.pipeline.data.calib import Calib, read_odometry_calib
from advo.pipeline.data.kitti import IMAGE_EXTS, Sequence, open_sequence

log = logging.getLogger(__name__)

VIDEO_EXTS = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg")


def calib_from_intrinsics(fx: float, fy: float, cx: float, cy: float, baseline_m: float, size: tuple[int, int]) -> Calib:
    """Rectified stereo calibration for camera 2 (+ a virtual camera 3 ``baseline_m`` to its right)."""
    values = np.array([fx, fy, cx, cy, baseline_m], dtype=np.float64)
    if not np.isfinite(values).all() or fx <= 0 or fy <= 0 or baseline_m <= 0:
        raise InputError(f"intrinsics fx={fx} fy={fy} cx={cx} cy={cy} and baseline {baseline_m} m must be finite, fx, fy, baseline > 0")
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    P2 = np.hstack([K, np.zeros((3, 1))])
    P3 = P2.copy()
    P3[0, 3] = -fx * baseline_m
    return Calib(P={2: P2, 3: P3}, sizes={2: size, 3: size}, source="command-line intrinsics")


def open_input(path: str | os.PathLike, *, seq: str | None = None, intrinsics: tuple[float, float, float, float] | None = None,
               baseline: float | None = None, calib_file: str | os.PathLike | None = None,
               work_dir: str | os.PathLike | None = None, max_frames: int | None = None,
               need_calib: bool = True) -> Sequence:
    """Open any supported input as a `Sequence` (see the module docstring). ``max_frames`` limits the
    frames decoded from a video; ``work_dir`` holds them (``WORK_DIR/frames/``)."""
    if not str(path):
        raise InputError("--input: no such file or directory")
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such file or directory")
    if p.is_file():
        suffix = p.suffix.lower()
        if suffix in IMAGE_EXTS:
            return _images([p], p.stem, p, intrinsics, baseline, calib_file, need_calib)
        if suffix not in VIDEO_EXTS:
            raise InputError(f"{p}: not a video file (known: {', '.join(VIDEO_EXTS)}), an image "
                             f"({', '.join(IMAGE_EXTS)}) nor a folder")
        if work_dir is None:
            raise InputError(f"{p}: a video input needs a work folder for its decoded frames")
        frames_dir = decode_video(p, Path(work_dir) / "frames", max_frames=max_frames)
        return _images(_image_files(frames_dir), p.stem, frames_dir, intrinsics, baseline, calib_file, need_calib)
    images = _image_files(p) if p.is_dir() else []
    if images and not (p / "calib.txt").exists():
        return _images(images, p.name, p, intrinsics, baseline, calib_file, need_calib)
    return open_sequence(p, seq)


def _image_files(folder: Path) -> list[Path]:
    return sorted(f for f in folder.iterdir() if f.suffix.lower() in IMAGE_EXTS)


def _images(files: list[Path], name: str, where: Path, intrinsics, baseline, calib_file, need_calib: bool) -> Sequence:
    """Image files of one folder as a one-camera (2) sequence; ``where`` names the input in messages."""
    if not files:
        raise InputError(f"{where}: no images (empty sequence)")
    exts = {f.suffix for f in files}
    if len(exts) > 1:
        raise InputError(f"{where}: mixed image types {sorted(exts)}; use one")
    folder = files[0].parent
    if calib_file is not None or (intrinsics is not None and baseline is not None):
        import cv2

        first = cv2.imread(str(files[0]), cv2.IMREAD_UNCHANGED)
        if first is None:
            raise InputError(f"{files[0]}: cannot read image")
        size = (first.shape[1], first.shape[0])
        if calib_file is not None:
            calib = read_odometry_calib(calib_file, {c: size for c in range(4)})
        else:
            calib = calib_from_intrinsics(*intrinsics, baseline, size)
    elif need_calib:
        raise InputError(f"{where}: a folder of images needs --intrinsics FX FY CX CY (or --calib FILE) and a stereo "
                         "baseline: --baseline METRES, or a depth checkpoint that records its training rig")
    else:
        calib = Calib(P={}, sizes={}, source=f"{where} (no calibration)")
    return Sequence(name, "images", folder, {2: folder}, {}, calib, None, None, [f.stem for f in files], {2: files[0].suffix})


def decode_video(video: Path, out_dir: Path, max_frames: int | None = None) -> Path:
    """Decode ``video`` into ``out_dir/%06d.png`` once; a ``.complete`` marker makes reruns free."""
    import cv2
    from tqdm import tqdm

    marker = out_dir / ".complete"
    if marker.exists() and marker.read_text().strip() == f"{video.resolve()} {max_frames}":
        return out_dir
    cap = cv2.VideoCapture(str(video))
    if not cap.isOpened():
        raise InputError(f"{video}: cannot open video (unreadable or unsupported codec)")
    out_dir.mkdir(parents=True, exist_ok=True)
    total = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) or None
    count = 0
    with tqdm(total=min(total or 10**9, max_frames or 10**9) if total else max_frames, desc="decode video", unit="frame", disable=None) as bar:
        while max_frames is None or count < max_frames:
            ok, frame = cap.read()
            if not ok:
                break
            cv2.imwrite(str(out_dir / f"{count:06d}.png"), frame)
            count += 1
            bar.update()
    cap.release()
    if count == 0:
        raise InputError(f"{video}: no frames could be decoded")
    for stale in sorted(out_dir.glob("*.png"))[count:]:  # a longer earlier decode
        stale.unlink()
    marker.write_text(f"{video.resolve()} {max_frames}\n")
    log.info("decoded %d frames of %s", count, video)
    return out_dir
