"""Metric scale of the unit steps: per step from depth at the tracked pixels or from the road plane and the camera's
height, or one factor from the GT range."""
from __future__ import annotations

import logging

import numpy as np

from advo.pipeline.classical.config import ClassicalVOConfig
from advo.pipeline.classical.ground import GroundConfig, back_project, fit_road_plane
from advo.pipeline.classical.two_view import Step

log = logging.getLogger(__name__)


def sample_depth(depth: np.ndarray, pixels: np.ndarray, image_size: tuple[int, int], max_spread: float = 0.0) -> np.ndarray:
    """Depth map (h, w) metres (0 = none) of any size; pixels (M, 2) in an image of ``image_size`` (W, H)
    -> (M,) metres, 0 where there is none. Inverse depth is interpolated bilinearly (exact on planes;
    nearest-pixel depth on a slanted road is biased long, since depth is convex in the image row);
    a point whose four neighbours do not all have depth gets 0, and so does one on a depth edge: the
    four depths differ by more than ``max_spread`` relative (> 0 to enable; corners tracked on an object's
    outline would otherwise read the background's depth)."""
    from advo.depth.rig import map_pixels

    h, w = depth.shape
    uv = map_pixels(pixels, image_size, (w, h))
    u, v = np.clip(uv[:, 0], 0, w - 1), np.clip(uv[:, 1], 0, h - 1)
    u0, v0 = np.minimum(np.floor(u).astype(int), w - 2), np.minimum(np.floor(v).astype(int), h - 2)
    fu, fv = u - u0, v - v0
    corners = np.stack([depth[v0, u0], depth[v0, u0 + 1], depth[v0 + 1, u0], depth[v0 + 1, u0 + 1]])
    ok = (corners > 0).all(0)
    if max_spread > 0:
        ok &= corners.max(0) <= (1 + max_spread) * corners.min(0)
    inv = 1.0 / np.where(corners > 0, corners, 1.0)
    weights = np.stack([(1 - fu) * (1 - fv), fu * (1 - fv), (1 - fu) * fv, fu * fv])
    out = np.zeros(len(pixels))
    out[ok] = 1.0 / (inv * weights).sum(0)[ok]
    return out


def step_scale(step: Step, depth: np.ndarray, image_size, conf: ClassicalVOConfig) -> float | None:
    """Metric length of a unit step: median of (measured depth / unit-baseline depth) over its points."""
    if step.status != "ok" or len(step.pixels) == 0:
        return None
    D = sample_depth(depth, step.pixels, image_size, conf.max_depth_spread)
    ok = (D >= conf.min_depth) & (D <= conf.max_depth)
    if ok.sum() < conf.min_scale_points:
        return None
    return float(np.median(D[ok] / step.depths[ok]))


def gt_range_scale(est_positions: np.ndarray, gt_positions: np.ndarray) -> float:
    """|max - min| of the GT positions (N, 3) over that of the estimate (N, 3): one global factor."""
    e_gt = np.ptp(gt_positions, axis=0)
    e_est = np.ptp(est_positions, axis=0)
    if np.linalg.norm(e_est) < 1e-9:
        log.warning("the estimated trajectory does not move; scale factor 1")
        return 1.0
    return float(np.linalg.norm(e_gt) / np.linalg.norm(e_est))


def ground_heights(steps: list[Step], K: np.ndarray, conf: GroundConfig) -> tuple[np.ndarray, np.ndarray]:
    """S steps and the intrinsics K (3, 3) at their pixels' size -> (heights (S,), confidences (S,)): the distance of
    each pair's road plane from camera i in units of its step (`ground.fit_road_plane`; nan, confidence 0, where the
    step did not succeed or the plane is not seen)."""
    heights, confidences = np.full(len(steps), np.nan), np.zeros(len(steps))
    for k, step in enumerate(steps):
        if step.status != "ok" or len(step.pixels) < conf.min_inliers:
            continue
        plane = fit_road_plane(back_project(step.pixels, step.depths, K), conf)
        if plane is not None:
            heights[k], confidences[k] = plane.distance, plane.confidence
    return heights, confidences


def ground_step_lengths(heights: np.ndarray, camera_height: float, window: int) -> np.ndarray | None:
    """Per-pair road-plane distances at unit step (S,) (nan: no plane) and the camera's height (metres) -> metric step
    lengths (S,): camera_height / height, each the median over the ``window`` pairs around it that saw the road (the
    true height is constant, so the median only removes a pair's noise; a speed change within the window shifts it
    little). A pair with none in its window takes the nearest pair's that saw one; None if no pair did."""
    heights = np.asarray(heights, dtype=np.float64)
    seen = np.flatnonzero(np.isfinite(heights) & (heights > 0))
    if len(seen) == 0:
        return None
    raw = camera_height / heights[seen]
    half = window // 2
    out = np.empty(len(heights))
    for k in range(len(heights)):
        near = np.abs(seen - k) <= half
        out[k] = np.median(raw[near]) if near.any() else raw[np.argmin(np.abs(seen - k))]
    return out
