"""One depth map -> the pixels worth keeping and their 3-D points in the camera frame (numpy + OpenCV).

Camera frame as in KITTI: x right, y down, z forward. A pixel (u, v) with depth Z (metres along z) is
the point Z * K^-1 (u, v, 1). Pixel centres are at integer coordinates (OpenCV's convention, the one
KITTI's projection matrices use). Disparity -> depth and resized intrinsics: `advo.depth.rig`.
"""
from __future__ import annotations

import cv2
import numpy as np

from advo.depth.rig import scale_intrinsics
from advo.pipeline.cloud.config import CloudConfig


def resize_depth(depth: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Depth (h, w) metres, 0 = none -> depth at ``size`` (W', H'), exact for planes.

    Inverse depth is affine in the pixel coordinates on a plane, so averaging it over each target
    pixel's footprint (INTER_AREA; bilinear when enlarging) gives the plane's depth at the target pixel's
    centre, where nearest neighbour would be off by a fraction of a pixel. A target pixel that any
    depth-less source pixel touches gets no depth; pixels mixing two surfaces are left to the depth-edge
    filter, whose score is high there.
    """
    valid = (np.isfinite(depth) & (depth > 0)).astype(np.float32)
    inv = np.zeros_like(depth, dtype=np.float32)
    np.divide(1.0, depth, out=inv, where=valid > 0)
    interp = cv2.INTER_AREA if size[0] < depth.shape[1] else cv2.INTER_LINEAR
    inv = cv2.resize(inv, size, interpolation=interp)
    valid = cv2.resize(valid, size, interpolation=interp)
    out = np.zeros_like(inv)
    ok = (valid > 0.999) & (inv > 0)
    out[ok] = 1.0 / inv[ok]
    return out


def working_frame(image: np.ndarray, depth: np.ndarray, K: np.ndarray, max_width: int = 0):
    """Bring an RGB frame and its depth map to one size: the depth map's, at most ``max_width`` wide.

    image (H, W, 3) uint8 RGB with intrinsics K (3, 3); depth (h, w) metres (0 = none), any size.
    Depth is resized with `resize_depth`, colour with area averaging (bilinear when enlarging).
    Returns (image (h', w', 3), depth (h', w'), K' (3, 3) of that size).
    """
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"working_frame: expected an RGB image (H, W, 3), got {image.shape}")
    if depth.ndim != 2:
        raise ValueError(f"working_frame: expected a depth map (h, w), got {depth.shape}")
    H, W = image.shape[:2]
    h, w = depth.shape
    if max_width and w > max_width:
        h2, w2 = max(1, round(h * max_width / w)), max_width
        depth = resize_depth(depth, (w2, h2))
        h, w = h2, w2
    if (h, w) != (H, W):
        image = cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA if w < W else cv2.INTER_LINEAR)
    return image, depth, scale_intrinsics(K, (W, H), (w, h))


def edge_score(depth: np.ndarray, fx: float) -> np.ndarray:
    """|grad Z| * fx / Z per pixel (h, w), gradient by central differences in metres per pixel.

    Pixels without depth count as Z = 0, so pixels next to the sky or a hole score high too (their depth
    is the least trustworthy). Pixels without depth score +inf.
    """
    gy, gx = np.gradient(depth.astype(np.float32))
    with np.errstate(divide="ignore", invalid="ignore"):
        score = np.hypot(gx, gy) * np.float32(fx) / depth
    score[~(depth > 0)] = np.inf
    return score


def keep_mask(depth: np.ndarray, fx: float, conf: CloudConfig) -> np.ndarray:
    """Boolean (h, w): pixels worth back-projecting (see `CloudConfig` for each rule)."""
    h, w = depth.shape
    keep = np.isfinite(depth) & (depth > conf.min_depth) & (depth <= conf.max_depth)
    if conf.border > 0:
        b = max(1, round(conf.border * w))
        keep[:b], keep[-b:], keep[:, :b], keep[:, -b:] = False, False, False, False
    if conf.edge_threshold > 0:
        keep &= edge_score(np.where(np.isfinite(depth), depth, 0), fx) <= conf.edge_threshold
    return keep


def pixel_rays(K: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Intrinsics (3, 3), image shape (h, w) -> K^-1 (u, v, 1) of every pixel, (h, w, 3) float64.

    A pixel with depth Z is the point Z * ray; the rays depend on K and the size only, so a sequence
    computes them once instead of once per frame.
    """
    h, w = shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    rays = np.empty((h, w, 3))
    rays[..., 0] = (u - K[0, 2] - K[0, 1] * (v - K[1, 2]) / K[1, 1]) / K[0, 0]
    rays[..., 1] = (v - K[1, 2]) / K[1, 1]
    rays[..., 2] = 1.0
    return rays


def backproject(depth: np.ndarray, K: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Depth (h, w) metres, intrinsics (3, 3), mask (h, w) bool -> camera-frame points (M, 3) float64."""
    return pixel_rays(K, depth.shape)[mask] * depth[mask].astype(np.float64)[:, None]


def backproject_world(depth: np.ndarray, rays: np.ndarray, mask: np.ndarray, T_w_cam: np.ndarray) -> np.ndarray:
    """Depth (h, w) metres, rays (h, w, 3) of `pixel_rays`, mask (h, w) bool, pose (4, 4) T_w_cam
    -> world points (M, 3) float64 of the masked pixels, row-major order (as np.nonzero(mask))."""
    # rotate the M rays (not the M points) and scale after: one (M, 3) @ (3, 3) and no camera-frame copy;
    # a contiguous R^T: numpy's matmul with a transposed view is 20x slower on a busy machine
    d = rays[mask] @ np.ascontiguousarray(T_w_cam[:3, :3].T)
    d *= depth[mask].astype(np.float64)[:, None]
    d += T_w_cam[:3, 3]
    return d
