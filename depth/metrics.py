"""Monocular depth metrics of Eigen et al. as computed by Godard's ``evaluate_kitti.py``.

abs rel, sq rel, RMSE, RMSE log, and the fractions with max(gt/pred, pred/gt) < 1.25, 1.25^2, 1.25^3,
over pixels with ``min_depth < gt < max_depth`` (the cap: 80 m, or 50 m); predictions clamped to
[min_depth, max_depth]; optionally inside Garg's crop; optionally median-scaled (ratio of medians per
image, for scale-less models; stereo training gives metric depth, so it is off by default). Per-image
values are averaged over images, as Godard does.

Reference (Godard et al. 2017, K-only training, Eigen split, 80 m cap, Garg crop) in
`GODARD_EIGEN_K`. Numbers measured on the synthetic world are NOT comparable with it.
"""
from __future__ import annotations

import numpy as np

from advo.depth.rig import disparity_to_depth  # noqa: F401  (re-exported: disparity -> metres lives in depth.rig)

METRIC_NAMES = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")

# Godard et al. 2017, Table 1, "Ours" trained on KITTI only (K), Eigen split, cap 80 m, Garg crop.
GODARD_EIGEN_K = {"abs_rel": 0.148, "sq_rel": 1.344, "rmse": 5.927, "rmse_log": 0.247, "a1": 0.803}


def depth_errors(gt: np.ndarray, pred: np.ndarray) -> dict[str, float]:
    """The seven metrics over matching 1-D arrays of positive depths (metres)."""
    gt = np.asarray(gt, np.float64)
    pred = np.asarray(pred, np.float64)
    if gt.shape != pred.shape or gt.ndim != 1 or gt.size == 0:
        raise ValueError(f"expected two non-empty 1-D arrays of one length, got {gt.shape} and {pred.shape}")
    ratio = np.maximum(gt / pred, pred / gt)
    return {
        "abs_rel": float(np.mean(np.abs(gt - pred) / gt)),
        "sq_rel": float(np.mean((gt - pred) ** 2 / gt)),
        "rmse": float(np.sqrt(np.mean((gt - pred) ** 2))),
        "rmse_log": float(np.sqrt(np.mean((np.log(gt) - np.log(pred)) ** 2))),
        "a1": float(np.mean(ratio < 1.25)),
        "a2": float(np.mean(ratio < 1.25**2)),
        "a3": float(np.mean(ratio < 1.25**3)),
    }


def garg_crop_mask(height: int, width: int) -> np.ndarray:
    """Garg et al.'s evaluation crop (rows 40.8 %..99.2 %, columns 3.6 %..96.4 %) as a bool (H, W) mask."""
    top, bottom = int(0.40810811 * height), int(0.99189189 * height)
    left, right = int(0.03594771 * width), int(0.96405229 * width)
    mask = np.zeros((height, width), bool)
    mask[top:bottom, left:right] = True
    return mask


def evaluate_depth(gt: np.ndarray, pred: np.ndarray, max_depth: float = 80.0, min_depth: float = 1e-3,
                   garg_crop: bool = False, median_scaling: bool = False) -> dict[str, float] | None:
    """Metrics of one image. gt, pred: (H, W) metres (gt 0 = no measurement). None if no valid pixel."""
    if gt.shape != pred.shape or gt.ndim != 2:
        raise ValueError(f"expected gt and pred (H,W) of one shape, got {gt.shape} and {pred.shape}")
    mask = (gt > min_depth) & (gt < max_depth) & np.isfinite(gt)
    if garg_crop:
        mask &= garg_crop_mask(*gt.shape)
    if not mask.any():
        return None
    gt_valid = gt[mask].astype(np.float64)
    pred_valid = np.nan_to_num(pred[mask].astype(np.float64), nan=max_depth, posinf=max_depth, neginf=min_depth)
    if median_scaling:
        pred_valid = pred_valid * (np.median(gt_valid) / max(np.median(pred_valid), 1e-12))
    return depth_errors(gt_valid, np.clip(pred_valid, min_depth, max_depth))


def mean_metrics(per_image: list[dict[str, float]]) -> dict[str, float]:
    """Average of per-image metric dicts (the images without valid pixels are left out beforehand)."""
    if not per_image:
        raise ValueError("no image with valid ground truth to average")
    return {name: float(np.mean([m[name] for m in per_image])) for name in METRIC_NAMES}

