"""Metric scale of the unit steps: per step from depth at the tracked pixels or from the road plane and the camera's
height, or one factor from the GT range."""
from __future__ import annotations

import logging

import numpy as np

from advo.depth.rig import disparity_to_depth
from advo.pipeline.classical.config import ClassicalVOConfig
from advo.pipeline.classical.ground import GroundConfig, road_distance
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


def ground_heights(images, steps: list[Step], K: np.ndarray,
                   conf: GroundConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """N frames (H, W, 3) RGB or (H, W) grey (len() and [i]), their N-1 steps and the intrinsics K (3, 3) at the
    frames' size -> (heights (N-1,), confidences (N-1,), directions (N-1, 3)): the distance of each pair's road plane
    from camera i in units of its step (`ground.road_distance`) and the step's direction of travel as the road reads
    it (unit, in frame i: a `Step`'s t); nan, confidence 0, where the step did not succeed or the plane is not seen.
    The pairs read take the road's two ways in turn, backward first (`ground.road_distance`). Each frame is read
    once. ``steps`` may be any iterable (read once, in order: a worker's steps as they come)."""
    from advo.pipeline.classical.tracking import to_gray

    heights, confidences, directions = [], [], []
    prev, read = None, 0
    for k, step in enumerate(steps):
        heights.append(np.nan)
        confidences.append(0.0)
        directions.append(np.full(3, np.nan))
        if step.status != "ok":
            prev = None
            continue
        I0 = prev if prev is not None else to_gray(np.asarray(images[k]), 0)
        I1 = prev = to_gray(np.asarray(images[k + 1]), 0)
        R = step.R.T  # [R | t] maps frame-i coordinates to frame-(i+1) ones (`two_view.Step` holds its inverse)
        found = road_distance(I0, I1, K, R, -R @ step.t, conf, backward=read % 2 == 0)
        read += 1
        if found is not None:
            heights[k], confidences[k], directions[k] = found
    return (np.array(heights, dtype=np.float64), np.array(confidences, dtype=np.float64),
            np.array(directions, dtype=np.float64).reshape(-1, 3))


def ground_step_lengths(heights: np.ndarray, camera_height: float, window: int, hold: bool = True) -> np.ndarray | None:
    """Per-pair road-plane distances at unit step (S,) (nan: no plane) and the camera's height (metres) -> metric step
    lengths (S,): camera_height / height, each the median over the ``window`` pairs around it that saw the road (the
    true height is constant, so the median only removes a pair's noise; a speed change within the window shifts it
    little). A pair with none in its window takes the nearest pair's that saw one (``hold``), else nan; None if no
    pair did."""
    heights = np.asarray(heights, dtype=np.float64)
    seen = np.flatnonzero(np.isfinite(heights) & (heights > 0))
    if len(seen) == 0:
        return None
    raw = camera_height / heights[seen]
    half = window // 2
    out = np.empty(len(heights))
    for k in range(len(heights)):
        near = np.abs(seen - k) <= half
        if near.any():
            out[k] = np.median(raw[near])
        else:  # none in its window: the nearest pair's that saw the road, or none
            out[k] = raw[np.argmin(np.abs(seen - k))] if hold else np.nan
    return out


def ground_scales(images, steps: list[Step], K: np.ndarray, conf: GroundConfig) -> tuple[np.ndarray, dict]:
    """``advo baseline --scale ground``: N frames, their N-1 steps, the intrinsics K (3, 3) at the frames' size ->
    (metric lengths of the unit steps (N-1,), 0 for standing ones; stats: the camera height and its source, how many
    pairs saw the road, the median length). Unit lengths, with a warning, if no pair saw the road."""
    from advo.depth.errors import InputError

    if conf.camera_height is None:
        raise InputError("scale 'ground' needs the camera's height over the road (ground.camera_height)")
    heights, confidence, _ = ground_heights(images, steps, K, conf)
    lengths = ground_step_lengths(heights, conf.camera_height, conf.window)
    if lengths is None:
        log.warning("no frame pair saw the road plane: unit steps")
        lengths = np.ones(len(steps))
    moving = np.array([s.status != "static" for s in steps], dtype=bool)
    scales = np.where(moving, lengths, 0.0)
    seen = int(np.isfinite(heights).sum())
    stats = {"camera_height_m": conf.camera_height, "camera_height_source": conf.camera_height_source,
             "road_seen": seen, "road_not_seen": int(moving.sum()) - seen,
             "road_confidence_median": float(np.median(confidence[moving])) if moving.any() else None,
             "scale_median": float(np.median(scales[moving])) if moving.any() else None}
    return scales, stats


class MetricDepths:
    """A disparity sequence (N lazy maps, fraction of width) as metric depth maps (h, w), converted when read."""

    def __init__(self, disparity, fx_over_width: float, baseline: float):
        self.disparity, self.fx_over_width, self.baseline = disparity, fx_over_width, baseline

    def __len__(self) -> int:
        return len(self.disparity)

    def __getitem__(self, i: int) -> np.ndarray:
        d = self.disparity[i]
        return disparity_to_depth(d, self.fx_over_width, self.baseline).reshape(d.shape[-2:])
