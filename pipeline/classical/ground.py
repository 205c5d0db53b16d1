"""The road plane of one frame pair, from the tracker's triangulated points: its distance from the camera.

A car's camera rides at a known, constant height H over the road. The tracker's inlier points of a pair, triangulated
at unit baseline (`two_view.Step`: pixels of frame i and their depths), lie on the road wherever they see it, so a
plane fitted to the road's points sits at a distance ``h_unit`` from the camera in units of the step: the step is
H / h_unit metres long (the baseline's ``--scale ground``; `scale.ground_step_lengths`).

The road is found, not assumed (a parked car's hood, a wall across the road or a hill crest must not pass for it):

1. The road region: rays at least ``min_depression_deg`` below the optical axis and at most ``max_lateral`` camera
   heights to either side per unit of height below the camera (``|x| <= max_lateral * y``: a trapezoid over the
   lanes ahead; both ratios hold at any scale, so no metric depth is needed to choose the points).
2. RANSAC over planes through three of those points whose normal lies within ``max_tilt_deg`` of the camera's
   down axis (a small pitch or roll passes, a wall does not); a point is an inlier within ``inlier_tol`` of the
   plane's distance (a relative tolerance: the unit-step scene has no metres). The plane with the most inliers is
   refitted to them by weighted total least squares (weights 1 / depth^2: a far point's triangulated depth is the
   noisier), twice.
3. The plane stands only with ``min_inliers`` inliers that are at least ``min_share`` of the region's points and a
   refitted normal still within the tilt bound; otherwise the pair reports no plane (None) and its step length falls
   back (`scale.ground_step_lengths`).

Pure: arrays in, a `RoadPlane` or None out; deterministic (its own seeded generator per call).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from advo.depth.engine.ranges import check_ranges
from advo.depth.errors import InputError

KITTI_CAMERA_HEIGHT = 1.65  # metres of KITTI's cameras over the road: the default where an input does not say


@dataclass(frozen=True)
class GroundConfig:
    """Settings of the road-plane scale (``advo baseline --scale ground``; keys ``ground.*``)."""

    camera_height: float | None = None  # metres of the tracked camera over the road (None: the input's own, else 1.65)
    camera_height_source: str | None = None  # where camera_height came from (the stage fills it in)
    min_depression_deg: float = 3.0  # road points lie at least this far below the optical axis
    max_lateral: float = 2.0  # and at most this many times their height below the camera to either side
    max_tilt_deg: float = 10.0  # the plane's normal within this of the camera's down axis (pitch, roll, grade)
    inlier_tol: float = 0.03  # inlier within this fraction of the plane's distance
    min_inliers: int = 15
    min_share: float = 0.5  # inliers / road-region points
    iterations: int = 300  # RANSAC samples
    window: int = 9  # running median of the per-pair step lengths over this many pairs (1: none)
    seed: int = 0

    def __post_init__(self) -> None:
        check_ranges(self, {"min_inliers": ">=1", "iterations": ">=1", "window": ">=1", "max_lateral": ">0",
                            "inlier_tol": ">0", "max_tilt_deg": ">0"}, "ground.")
        if self.camera_height is not None and not (np.isfinite(self.camera_height) and self.camera_height > 0):
            raise InputError(f"camera height (--camera-height, ground.camera_height) must be a finite number of metres > 0, "
                             f"got {self.camera_height}")
        if not 0 < self.min_share <= 1:
            raise InputError(f"ground.min_share must lie in (0, 1], got {self.min_share}")


@dataclass(frozen=True)
class RoadPlane:
    """A plane n . X = distance in the camera's frame (x right, y down, z forward): ``normal`` (3,) unit, pointing
    from the camera towards the road (near +y); ``distance`` > 0 in the points' units; ``inliers`` count, ``share`` of
    the road region's points, ``confidence`` in (0, 1] (the share, lowered where inliers are few)."""

    normal: np.ndarray
    distance: float
    inliers: int
    share: float
    confidence: float


def back_project(pixels: np.ndarray, depths: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pixels (M, 2) and their depths along z (M,), intrinsics K (3, 3) at the pixels' size -> points (M, 3)."""
    pixels, depths = np.asarray(pixels, dtype=np.float64), np.asarray(depths, dtype=np.float64)
    if pixels.ndim != 2 or pixels.shape[1] != 2 or depths.shape != (len(pixels),):
        raise ValueError(f"back_project: expected pixels (M, 2) and depths (M,), got {pixels.shape} and {depths.shape}")
    rays = np.c_[pixels, np.ones(len(pixels))] @ np.linalg.inv(K).T
    return rays * depths[:, None]


def road_region(X: np.ndarray, conf: GroundConfig) -> np.ndarray:
    """Points (M, 3) -> (M,) bool: those in front whose rays point into the road's trapezoid (scale-free)."""
    y, z = X[:, 1], X[:, 2]
    below = y > np.tan(np.radians(conf.min_depression_deg)) * z
    return (z > 0) & below & (np.abs(X[:, 0]) <= conf.max_lateral * y)


def _planes_through(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Triples of points (I, 3) each -> (unit normals (I, 3) oriented to +y, distances (I,)); a (nearly) collinear or
    repeated triple: distance 0 (no plane)."""
    n = np.cross(B - A, C - A)
    norm = np.linalg.norm(n, axis=1)
    flat = norm <= 1e-6 * np.linalg.norm(B - A, axis=1) * np.linalg.norm(C - A, axis=1)  # (nearly) collinear
    n = n / np.maximum(norm, 1e-300)[:, None]
    n *= np.where(n[:, 1] < 0, -1.0, 1.0)[:, None]
    d = np.where(flat, 0.0, (n * A).sum(1))
    return n, d


def _refit(X: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, float]:
    """Weighted total least squares plane through points (M, 3) with weights (M,) -> (unit normal (3,) to +y, distance)."""
    c = (w[:, None] * X).sum(0) / w.sum()
    D = (X - c) * np.sqrt(w)[:, None]
    n = np.linalg.svd(D, full_matrices=False)[2][-1]
    n = -n if n[1] < 0 else n
    return n, float(n @ c)


def fit_road_plane(X: np.ndarray, conf: GroundConfig) -> RoadPlane | None:
    """The road's plane through points (M, 3) of one frame (camera frame, any scale), or None where it is not seen:
    too few points in the road region, no near-horizontal plane holding enough of them, or a refitted normal out of
    the tilt bound."""
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != 3:
        raise ValueError(f"fit_road_plane: expected points (M, 3), got {X.shape}")
    P = X[road_region(X, conf)]
    if len(P) < conf.min_inliers:
        return None
    cos_tilt = np.cos(np.radians(conf.max_tilt_deg))
    rng = np.random.default_rng(conf.seed)
    idx = rng.integers(0, len(P), (conf.iterations, 3))  # a repeated point makes a degenerate plane, dropped below
    n, d = _planes_through(P[idx[:, 0]], P[idx[:, 1]], P[idx[:, 2]])
    good = (d > 0) & (n[:, 1] >= cos_tilt)
    if not good.any():
        return None
    n, d = n[good], d[good]
    inl = np.abs(P @ n.T - d) < conf.inlier_tol * d  # (M, I)
    best = int(np.argmax(inl.sum(0)))
    mask = inl[:, best]
    weights = 1.0 / P[:, 2] ** 2
    normal, distance = n[best], d[best]
    for _ in range(2):
        if mask.sum() < 3:
            return None
        normal, distance = _refit(P[mask], weights[mask])
        if distance <= 0:
            return None
        mask = np.abs(P @ normal - distance) < conf.inlier_tol * distance
    count, share = int(mask.sum()), float(mask.mean())
    if count < conf.min_inliers or share < conf.min_share or normal[1] < cos_tilt:
        return None
    return RoadPlane(normal, distance, count, share, share * min(1.0, count / (2.0 * conf.min_inliers)))
