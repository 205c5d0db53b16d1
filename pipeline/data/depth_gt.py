"""Ground-truth depth for `advo depth eval`, in metres per pixel (0 = no measurement).

- synthetic world: its exact dense depth, `Sequence.depth(i, cam)`;
- KITTI raw drives: velodyne scans (``DRIVE/velodyne_points/data/NNNNNNNNNN.bin``, read with
  pykitti) projected into camera ``cam`` with the raw calibration, exactly as Godard's
  ``generate_depth_map``: points with velodyne x >= 0, ``P_rect_0c @ R_rect_00 @ T_velo_cam``, pixel
  ``round(u) - 1, round(v) - 1`` (the MATLAB-indexing offset his protocol carries, kept so numbers stay
  comparable), the nearest point where several hit one pixel;
- KITTI 2015 stereo: ``disp_occ_0/NNNNNN_10.png`` (uint16, disparity px * 256) turned into depth with
  Godard's width -> focal table and a 0.54 m baseline.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from advo.depth.errors import InputError

# Godard's evaluation: focal length of the KITTI 2015 images by image width; baseline 0.54 m.
KITTI2015_FOCAL = {1242: 721.5377, 1241: 718.856, 1224: 707.0493, 1226: 708.2046, 1238: 718.3351}
KITTI2015_BASELINE = 0.54


def project_velodyne(points: np.ndarray, P: np.ndarray, T_cam0_velo: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Sparse depth (H, W) float32 from velodyne points (N, >=3) in metres, Godard's protocol (module docstring)."""
    points = np.asarray(points, np.float64)
    if points.ndim != 2 or points.shape[1] < 3:
        raise ValueError(f"expected velodyne points (N, 3 or 4), got {points.shape}")
    height, width = shape
    points = points[points[:, 0] >= 0, :3]
    homogeneous = np.hstack([points, np.ones((len(points), 1))])
    im = (P @ T_cam0_velo @ homogeneous.T).T
    z = im[:, 2]
    valid = z > 0
    u = np.round(im[valid, 0] / z[valid]) - 1
    v = np.round(im[valid, 1] / z[valid]) - 1
    z = z[valid]
    inside = (u >= 0) & (v >= 0) & (u < width) & (v < height)
    u, v, z = u[inside].astype(np.int64), v[inside].astype(np.int64), z[inside]
    depth = np.zeros((height, width), np.float32)
    order = np.argsort(-z)  # far to near: the nearest point of a pixel is written last and kept
    depth[v[order], u[order]] = z[order]
    return depth


def velodyne_depth(seq, i: int, cam: int = 2) -> np.ndarray:
    """Projected velodyne depth of frame ``i`` of a raw-layout `Sequence` at its image size."""
    from pykitti.utils import load_velo_scan

    if seq.calib.T_cam0_velo is None:
        raise InputError(f"{seq.path}: no calib_velo_to_cam.txt beside the drive (needed for velodyne ground truth)")
    stem = seq.image_path(i, cam).stem
    path = Path(seq.path) / "velodyne_points" / "data" / f"{stem}.bin"
    if not path.is_file():
        raise InputError(f"{path}: velodyne scan not found")
    scan = load_velo_scan(str(path))
    width, height = seq.calib.image_size(cam)
    return project_velodyne(scan, seq.calib.P[cam], seq.calib.T_cam0_velo, (height, width))


def kitti2015_frames(root: str | Path, occluded: bool = True) -> list[tuple[Path, Path]]:
    """(image_2 left image, ground-truth disparity PNG) pairs of a KITTI 2015 ``training`` folder (or its parent)."""
    root = Path(root)
    base = root / "training" if (root / "training").is_dir() else root
    disp_dir = base / ("disp_occ_0" if occluded else "disp_noc_0")
    if not disp_dir.is_dir() or not (base / "image_2").is_dir():
        raise InputError(f"{root}: not a KITTI 2015 stereo folder (expected training/image_2 and {disp_dir.name})")
    pairs = [(base / "image_2" / p.name, p) for p in sorted(disp_dir.glob("*_10.png"))]
    if not pairs:
        raise InputError(f"{disp_dir}: no *_10.png disparity files")
    return pairs


def kitti2015_depth(disp_png: str | Path) -> tuple[np.ndarray, float]:
    """(depth (H, W) float32 metres, fx / W) from a KITTI 2015 disparity PNG (0 = no measurement)."""
    import cv2

    raw = cv2.imread(str(disp_png), cv2.IMREAD_UNCHANGED)
    if raw is None or raw.dtype != np.uint16 or raw.ndim != 2:
        raise InputError(f"{disp_png}: not a 16-bit KITTI disparity PNG")
    width = raw.shape[1]
    if width not in KITTI2015_FOCAL:
        raise InputError(f"{disp_png}: image width {width} is not a KITTI 2015 width ({', '.join(map(str, KITTI2015_FOCAL))})")
    from advo.depth.rig import disparity_to_depth

    disp = raw.astype(np.float32) / 256.0  # pixels
    fx = KITTI2015_FOCAL[width]
    return disparity_to_depth(disp / np.float32(width), fx / width, KITTI2015_BASELINE), fx / width
