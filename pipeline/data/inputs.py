"""What ``--input`` accepts (``advo run``, ``advo depth predict``), opened as one `advo.pipeline.data.kitti.Sequence`.

- a KITTI odometry sequence or raw drive (any form `advo.pipeline.data.kitti.open_sequence` takes): its own
  calibration, so ``intrinsics`` and ``calib_file`` are refused there;
- a folder of images, in frame order (`advo.pipeline.data.frames.list_frames`), or one image file;
- a video file: its frames are decoded once with OpenCV into ``WORK_DIR/frames/`` (`advo.pipeline.data.video`,
  reused while the video is the same file) and then read like a folder of images.

``max_frames`` keeps the first N frames of every kind of input (a video decodes only those).

Images and videos become a one-camera sequence (camera 2). Their calibration: a KITTI-style ``calib.txt``
(``calib_file``), or the camera's intrinsics with the stereo baseline the depth net was trained with
(metric scale comes from that baseline; `advo run` passes the depth checkpoint's training rig unless
``--baseline`` overrides it, see `advo.depth.rig`): then P3 places a virtual right camera ``baseline`` metres
to the right, so every consumer reads ``calib.baseline()``. Both are checked by
`advo.pipeline.data.calib.check_intrinsics` against the image size; giving both is refused. With
``need_calib=False`` (``advo depth predict``, whose disparities need no camera) images may also come without
one: an empty `Calib`. Weak frames (tiny, blank, noise, 12-bit data in 16-bit files) are logged as one-line
warnings (`advo.pipeline.data.quality`).
"""
from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

from advo.depth.errors import InputError
from advo.pipeline.data.calib import Calib, check_intrinsics, read_odometry_calib
from advo.pipeline.data.frames import IMAGE_EXTS, list_frames
from advo.pipeline.data.kitti import Sequence, open_sequence

log = logging.getLogger(__name__)

VIDEO_EXTS = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg")
INTRINSICS = "--intrinsics (or a config's intrinsics:)"  # how a message names the camera given by flag or config


def calib_from_intrinsics(fx: float, fy: float, cx: float, cy: float, baseline_m: float, size: tuple[int, int],
                          source: str = INTRINSICS) -> Calib:
    """Rectified stereo calibration for camera 2 (+ a virtual camera 3 ``baseline_m`` to its right) of
    images of ``size`` (W, H); the camera is checked by `check_intrinsics`."""
    fx, fy, cx, cy = check_intrinsics((fx, fy, cx, cy), size, source)
    if not (np.isfinite(baseline_m) and baseline_m > 0):
        raise InputError(f"{source}: the stereo baseline must be a finite number of metres > 0, got {baseline_m}")
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    P2 = np.hstack([K, np.zeros((3, 1))])
    P3 = P2.copy()
    P3[0, 3] = -fx * baseline_m
    return Calib(P={2: P2, 3: P3}, sizes={2: size, 3: size}, source="command-line intrinsics")


def _camera_options(intrinsics, calib_file) -> None:
    if intrinsics is not None and calib_file is not None:
        raise InputError(f"--intrinsics and --calib {calib_file} both given: give one camera (the calib file, or the four numbers)")
    if intrinsics is not None:
        check_intrinsics(intrinsics, None, INTRINSICS)  # count and values now; the principal point with the size


def _no_camera_message(where: Path) -> str:
    kind = "a video" if where.suffix.lower() in VIDEO_EXTS else "a folder of images"
    return (f"{where}: {kind} needs --intrinsics FX FY CX CY (or --calib FILE) and a stereo "
            "baseline: --baseline METRES, or a depth checkpoint that records its training rig")


def open_input(path: str | os.PathLike, *, seq: str | None = None, intrinsics: tuple[float, ...] | None = None,
               baseline: float | None = None, calib_file: str | os.PathLike | None = None,
               work_dir: str | os.PathLike | None = None, max_frames: int | None = None,
               need_calib: bool = True) -> Sequence:
    """Open any supported input as a `Sequence` of at most ``max_frames`` frames (see the module
    docstring); ``work_dir`` holds a video's decoded frames (``WORK_DIR/frames/``)."""
    if not str(path):
        raise InputError("--input: no such file or directory")
    if max_frames is not None and max_frames < 1:
        raise InputError(f"--max-frames {max_frames}: must be >= 1")
    _camera_options(intrinsics, calib_file)
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such file or directory")
    has_camera = calib_file is not None or (intrinsics is not None and baseline is not None)
    if p.is_file():
        suffix = p.suffix.lower()
        if suffix in IMAGE_EXTS:
            files = [p]
        elif suffix in VIDEO_EXTS:
            if need_calib and not has_camera:  # said before the decode, naming the video
                raise InputError(_no_camera_message(p))
            if work_dir is None:
                raise InputError(f"{p}: a video input needs a work folder for its decoded frames")
            from advo.pipeline.data.video import decode_video

            files = decode_video(p, Path(work_dir) / "frames", max_frames=max_frames)
        else:
            raise InputError(f"{p}: not a video file (known: {', '.join(VIDEO_EXTS)}), an image "
                             f"({', '.join(IMAGE_EXTS)}) nor a folder")
        sequence = _images(files, p.stem, p, intrinsics, baseline, calib_file, need_calib)
    else:
        # a KITTI sequence or drive folder is read as one, whatever stray pictures lie beside its camera folders
        kitti = (p / "calib.txt").exists() or (p / "sequences").is_dir() or any(
            (p / f"image_{c}").is_dir() or (p / f"image_0{c}").is_dir() for c in range(4))
        images = [] if kitti else list_frames(p)
        if images:
            sequence = _images(images, p.name, p, intrinsics, baseline, calib_file, need_calib)
        else:
            sequence = open_sequence(p, seq)
            if intrinsics is not None or calib_file is not None:
                given = "--intrinsics" if intrinsics is not None else f"--calib {calib_file}"
                raise InputError(f"{sequence.path}: a KITTI sequence brings its own calibration "
                                 f"({sequence.calib.source or 'calib.txt'}); {given} applies to image folders and videos only")
    if work_dir is not None and p.is_dir():  # a folder's frames: outputs there would become frames
        from advo.pipeline.data.outputs import check_outside_inputs

        check_outside_inputs(work_dir, sequence.image_folders())
    sequence = sequence.head(max_frames)
    _warn(sequence)
    return sequence


def _warn(sequence: Sequence) -> None:
    from advo.pipeline.data.quality import input_warnings

    try:
        cam = sequence.camera(None)
    except InputError:
        return  # no images: the stage says so
    for line in input_warnings(sequence, cam):
        log.warning(line)


def _images(files: list[Path], name: str, where: Path, intrinsics, baseline, calib_file, need_calib: bool) -> Sequence:
    """Image files of one folder, in frame order, as a one-camera (2) sequence; ``where`` names the input."""
    if not files:
        raise InputError(f"{where}: no images (empty sequence)")
    exts = {f.suffix for f in files}
    if len(exts) > 1:
        raise InputError(f"{where}: mixed image types {sorted(exts)}; use one")
    folder = files[0].parent
    if calib_file is not None or (intrinsics is not None and baseline is not None):
        from advo.pipeline.data.kitti import image_size

        size = image_size(files[0])
        if calib_file is not None:
            calib = read_odometry_calib(calib_file, {c: size for c in range(4)}, for_these_images=True)
        else:
            calib = calib_from_intrinsics(*intrinsics, baseline, size)
    elif need_calib:
        raise InputError(_no_camera_message(where))
    else:
        calib = Calib(P={}, sizes={}, source=f"{where} (no calibration)")
    return Sequence(name, "images", folder, {2: folder}, {}, calib, None, None, [f.stem for f in files], {2: files[0].suffix})

