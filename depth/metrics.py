"""Monocular depth metrics of Eigen et al. as computed by Godard's ``evaluate_kitti.py``.

abs rel, sq rel, RMSE, RMSE log, and the fractions with max(gt/pred, pred/gt) < 1.25, 1.25^2, 1.25^3,
over pixels with ``min_depth < gt < max_depth`` (the cap: 80 m, or 50 m); predictions clamped to
[min_depth, max_depth]; optionally inside Garg's crop; optionally median-scaled (ratio of medians per
image, for scale-less models; stereo training gives metric depth, so it is off by default). Per-image
values are averaged over images, as Godard does.

By distance band (`abs_rel_by_band`, `pool_bands`): abs rel of the pixels whose true depth lies in each band
[edge_k, edge_k+1) of `DEPTH_BANDS` (0-10, 10-20, 20-40, 40-80 m), pooled over the pixels of all images (a band
few pixels of an image fall in does not weigh as much as a full image), so that far depth, which needs
pixels, is not hidden by the near road that fills most of a frame.

Reference (Godard et al. 2017, K-only training, Eigen split, 80 m cap, Garg crop) in
`GODARD_EIGEN_K`. Numbers measured on the synthetic world are NOT comparable with it.
"""
from __future__ import annotations

import numpy as np

from advo.depth.rig import disparity_to_depth  # noqa: F401  (re-exported: disparity -> metres lives in depth.rig)

METRIC_NAMES = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")
DEPTH_BANDS = (0.0, 10.0, 20.0, 40.0, 80.0)  # metres: the band edges of `abs_rel_by_band`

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


def valid_pairs(gt: np.ndarray, pred: np.ndarray, max_depth: float = 80.0, min_depth: float = 1e-3,
                garg_crop: bool = False, median_scaling: bool = False) -> tuple[np.ndarray, np.ndarray] | None:
    """The evaluated pixels of one image: gt, pred (H, W) metres (gt 0 = no measurement) -> two (P,) float64
    arrays, the true depths in (min_depth, max_depth) and their predictions (non-finite ones read as far,
    optionally median-scaled, clamped to [min_depth, max_depth]); None if no pixel is valid."""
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
    return gt_valid, np.clip(pred_valid, min_depth, max_depth)


def evaluate_depth(gt: np.ndarray, pred: np.ndarray, max_depth: float = 80.0, min_depth: float = 1e-3,
                   garg_crop: bool = False, median_scaling: bool = False) -> dict[str, float] | None:
    """Metrics of one image. gt, pred: (H, W) metres (gt 0 = no measurement). None if no valid pixel."""
    pairs = valid_pairs(gt, pred, max_depth, min_depth, garg_crop, median_scaling)
    return None if pairs is None else depth_errors(*pairs)


def band_names(edges: tuple[float, ...] = DEPTH_BANDS) -> list[str]:
    """["0-10", "10-20", ...]: the keys of `abs_rel_by_band` for increasing band edges (metres)."""
    if len(edges) < 2 or any(b <= a for a, b in zip(edges, edges[1:])):
        raise ValueError(f"band edges must be at least two increasing depths, got {list(edges)}")
    return [f"{a:g}-{b:g}" for a, b in zip(edges, edges[1:])]


def abs_rel_by_band(gt: np.ndarray, pred: np.ndarray, edges: tuple[float, ...] = DEPTH_BANDS) -> dict[str, dict]:
    """abs rel per distance band over matching 1-D arrays of positive depths (metres): {"A-B": {"abs_rel",
    "pixels"}} for the pixels with A <= gt < B (abs_rel None where the band holds no pixel)."""
    gt = np.asarray(gt, np.float64)
    pred = np.asarray(pred, np.float64)
    if gt.shape != pred.shape or gt.ndim != 1:
        raise ValueError(f"expected two 1-D arrays of one length, got {gt.shape} and {pred.shape}")
    names = band_names(edges)
    rel = np.abs(gt - pred) / gt
    out = {}
    for name, lo, hi in zip(names, edges, edges[1:]):
        inside = (gt >= lo) & (gt < hi)
        n = int(inside.sum())
        out[name] = {"abs_rel": float(rel[inside].mean()) if n else None, "pixels": n}
    return out


def pool_bands(per_image: list[dict[str, dict]]) -> dict[str, dict]:
    """Pixel-weighted pooling of `abs_rel_by_band` results of several images (one set of band names):
    each band's abs rel over all its pixels, as if the images were one."""
    if not per_image:
        raise ValueError("no image with valid ground truth to pool")
    out = {}
    for name in per_image[0]:
        n = sum(b[name]["pixels"] for b in per_image)
        total = sum(b[name]["abs_rel"] * b[name]["pixels"] for b in per_image if b[name]["pixels"])
        out[name] = {"abs_rel": total / n if n else None, "pixels": n}
    return out


def mean_metrics(per_image: list[dict[str, float]]) -> dict[str, float]:
    """Average of per-image metric dicts (the images without valid pixels are left out beforehand)."""
    if not per_image:
        raise ValueError("no image with valid ground truth to average")
    return {name: float(np.mean([m[name] for m in per_image])) for name in METRIC_NAMES}

