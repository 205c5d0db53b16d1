"""Metric frame-to-frame motion from tracks that have depth: PnP (``fallback.source="pnp"``), or the
essential matrix's epipolar errors refined together with PnP's reprojection errors (``"joint"``).

The essential matrix sees only the tracks, so in a slow turn in front of one flat facade it is nearly
degenerate: a planar scene and a short baseline leave the rotation-translation ambiguity open, and the
two-view estimate trades yaw for sideways translation. Where each track of frame i also has a metric depth
(the run's cached disparity), the tracks are 3-D points, and their view in frame i+1 fixes the whole motion,
with its metric length, by perspective-n-point. DF-VO (Zhan et al., ICRA 2020) takes the PnP motion from
predicted depth for the same reason where its essential matrix is poorly conditioned.

But PnP is only as good as the depth, and a depth net errs most on the near surfaces that make the essential
matrix ambiguous: on validation window 41's near-facade turn PnP reads the yaw to 0.017 deg/frame (rmse) on the
exact depth and to 0.27 on the cached one, where the essential matrix gets 0.15. `joint_step` keeps both:
the tracks' Sampson errors (depth-free, good to a fraction of a pixel) decide what they can, and the lifted
tracks' reprojection errors, down-weighted by ``depth_weight`` because a depth error of a few per cent moves
them by a pixel, decide the metric length and the direction the epipolar errors leave open (yaw rmse 0.046
there).

Pure: arrays in, `Step` out (the two-view module's type: R_ji, T_ji of frame i+1 in frame i, here metric).
"""
from __future__ import annotations

from typing import Sequence as Seq

import numpy as np

from advo.pipeline.classical.config import ClassicalVOConfig
from advo.pipeline.classical.scale import sample_depth
from advo.pipeline.classical.least_squares import huber_weights, levenberg_marquardt
from advo.pipeline.classical.two_view import Step, heading_angles, sampson_px, two_view, yaw_angle

PNP_METHODS = ("pnp", "joint")  # `pnp_steps`' method: PnP alone, or refined with the epipolar errors


def lift(pixels: np.ndarray, depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pixels (M, 2), their depths (M,) metres (z, not range) and intrinsics K (3, 3) -> points (M, 3) in the camera frame."""
    pixels, depth = np.asarray(pixels, dtype=np.float64), np.asarray(depth, dtype=np.float64)
    if pixels.ndim != 2 or pixels.shape[1] != 2 or depth.shape != (len(pixels),):
        raise ValueError(f"lift: expected pixels (M, 2) and depths (M,), got {pixels.shape} and {depth.shape}")
    rays = np.c_[pixels, np.ones(len(pixels))] @ np.linalg.inv(K).T
    return rays * depth[:, None]


def _points_with_depth(p0: np.ndarray, p1: np.ndarray, depth0: np.ndarray, image_size, K: np.ndarray,
                       conf: ClassicalVOConfig):
    """The tracks whose frame-i depth lies in [min_depth, max_depth]: their pixels (L, 2) and depths (L,) in
    frame i, their points (L, 3) and their pixels (L, 2) in frame i+1."""
    D = sample_depth(depth0, p0, image_size, conf.max_depth_spread)
    ok = (D >= conf.min_depth) & (D <= conf.max_depth)
    return p0[ok], D[ok], lift(p0[ok], D[ok], K), p1[ok]


def _pnp(pixels, depths, X, uv, K, conf: ClassicalVOConfig, threshold_px: float) -> Step | None:
    """`pnp_step` on tracks that already have their points (`_points_with_depth`)."""
    import cv2

    need = max(6, conf.min_inliers)
    if len(X) < need:
        return None
    found, rvec, tvec, inliers = cv2.solvePnPRansac(X, uv, K, None, reprojectionError=threshold_px,
                                                    confidence=conf.ransac_prob, iterationsCount=200,
                                                    flags=cv2.SOLVEPNP_EPNP)
    if not found or inliers is None or len(inliers) < need:
        return None
    inl = inliers.ravel()
    rvec, tvec = cv2.solvePnPRefineLM(X[inl], uv[inl], K, None, rvec, tvec)
    R = cv2.Rodrigues(rvec)[0]  # [R|t] maps frame-i coordinates to frame-(i+1) ones
    R_ji, T_ji = R.T, (-R.T @ tvec).ravel()
    if not (np.isfinite(R_ji).all() and np.isfinite(T_ji).all()):
        return None
    return Step(R_ji, T_ji, "ok", pixels[inl], depths[inl])


def _tracks(p0, p1, caller: str) -> tuple[np.ndarray, np.ndarray]:
    p0, p1 = np.asarray(p0, dtype=np.float64), np.asarray(p1, dtype=np.float64)
    if p0.shape != p1.shape or p0.ndim != 2 or p0.shape[1] != 2:
        raise ValueError(f"{caller}: expected two (M, 2) track arrays, got {p0.shape} and {p1.shape}")
    return p0, p1


def pnp_step(p0: np.ndarray, p1: np.ndarray, depth0: np.ndarray, image_size: tuple[int, int], K: np.ndarray,
             conf: ClassicalVOConfig, threshold_px: float = 1.0) -> Step | None:
    """Tracks of frame i (p0) and i+1 (p1), (M, 2) px in an image of ``image_size`` (W, H) with intrinsics K
    (3, 3) at that size; depth0 (h, w) metres of frame i at any size (0 = none) -> the metric Step, or None
    where fewer than ``conf.min_inliers`` tracks have depth in [min_depth, max_depth] or agree with one motion
    to within ``threshold_px`` of reprojection error. The motion is cv2.solvePnPRansac's, refined by
    Levenberg-Marquardt on its inliers."""
    p0, p1 = _tracks(p0, p1, "pnp_step")
    return _pnp(*_points_with_depth(p0, p1, depth0, image_size, K, conf), K, conf, threshold_px)


def joint_refine(p0: np.ndarray, p1: np.ndarray, X: np.ndarray, uv: np.ndarray, K: np.ndarray, R: np.ndarray,
                 t: np.ndarray, depth_weight: float, epipolar_huber_px: float, reprojection_huber_px: float,
                 iters: int = 30) -> tuple[np.ndarray, np.ndarray, float]:
    """Refine the metric motion [R|t] (frame i -> i+1 coordinates; R (3, 3), t (3,)) on the tracks p0 -> p1
    (M, 2) px and the points X (L, 3) of frame i seen at uv (L, 2) px in frame i+1, by Levenberg-Marquardt on
    the Huber-robust Sampson errors of the tracks plus ``depth_weight`` times the Huber-robust reprojection
    errors of the points; returns (R, t, cost)."""
    import cv2

    Ki = np.linalg.inv(K)
    x0, x1 = np.c_[p0, np.ones(len(p0))] @ Ki.T, np.c_[p1, np.ones(len(p1))] @ Ki.T

    def residuals(x):
        Rm, tv = cv2.Rodrigues(x[:3].reshape(3, 1))[0], x[3:]
        epipolar = sampson_px(Rm, tv, x0, x1, K[0, 0])  # scale-free in t: the metric length comes from the points
        proj = (X @ Rm.T + tv) @ K.T
        reprojection = (proj[:, :2] / proj[:, 2:] - uv).ravel()
        return np.concatenate([epipolar * huber_weights(epipolar, epipolar_huber_px),
                               depth_weight * reprojection * huber_weights(reprojection, reprojection_huber_px)])

    x, cost = levenberg_marquardt(residuals, np.r_[cv2.Rodrigues(R)[0].ravel(), np.ravel(t)], iters)
    return cv2.Rodrigues(x[:3].reshape(3, 1))[0], x[3:], cost


def joint_step(p0: np.ndarray, p1: np.ndarray, depth0: np.ndarray, image_size: tuple[int, int], K: np.ndarray,
               conf: ClassicalVOConfig, prior_heading=(0.0, 0.0), threshold_px: float = 1.0,
               depth_weight: float = 0.1, reprojection_huber_px: float = 2.0, prior_yaw: float = 0.0) -> Step | None:
    """`pnp_step`'s inputs -> the metric Step of `joint_refine` over every track and every track with depth,
    started from PnP's motion and from the essential matrix's (`two_view`, its unit step at PnP's length), the
    lower cost kept; None where either estimate fails (a standing camera: the identity, "static")."""
    p0, p1 = _tracks(p0, p1, "joint_step")
    pixels, depths, X, uv = _points_with_depth(p0, p1, depth0, image_size, K, conf)
    pnp = _pnp(pixels, depths, X, uv, K, conf, threshold_px)
    essential = two_view(p0, p1, K, conf, prior_heading, prior_yaw) if pnp is not None else None
    if essential is None or essential.status != "ok":
        return essential if essential is not None and essential.status == "static" else None
    length = np.linalg.norm(pnp.t)
    best = None
    for R_ji, T_ji in ((pnp.R, pnp.t), (essential.R, essential.t * length)):  # [R|t] = [R_ji^T | -R_ji^T T_ji]
        R, t, cost = joint_refine(p0, p1, X, uv, K, R_ji.T, -R_ji.T @ T_ji, depth_weight, conf.ransac_threshold,
                                  reprojection_huber_px)
        if best is None or cost < best[2]:
            best = (R, t, cost)
    R, t, _ = best
    R_ji, T_ji = R.T, -R.T @ t
    if not (np.isfinite(R_ji).all() and np.isfinite(T_ji).all()):
        return None
    return Step(R_ji, T_ji, "ok", pnp.pixels, pnp.depths)


def pnp_steps(images: Seq[np.ndarray], depths: Seq[np.ndarray], K: np.ndarray, conf: ClassicalVOConfig,
              threshold_px: float = 1.0, method: str = "pnp", depth_weight: float = 0.1) -> list[Step]:
    """N frames (H, W, 3) uint8 RGB or (H, W) grey of one camera, their metric depth maps (N of (h, w), any
    size, 0 = none), intrinsics K (3, 3) at the frames' size -> N-1 metric Steps, by `pnp_step` (``method``
    "pnp") or `joint_step` ("joint", the previous step's heading as the essential matrix's prior); a pair that
    failed holds the identity with status "failed" (its caller keeps its own motion there)."""
    from advo.pipeline.classical.tracking import tracked_pairs

    if len(depths) != len(images):
        raise ValueError(f"pnp_steps: {len(images)} frames but {len(depths)} depth maps")
    if method not in PNP_METHODS:
        raise ValueError(f"pnp_steps: method must be one of {PNP_METHODS}, got {method!r}")
    steps: list[Step] = []
    last = None  # the last good step: the heading prior of the next
    for i, p0, p1, Kt, small, _ in tracked_pairs(images, K, conf.tracker):
        if method == "joint":
            prior = heading_angles(last.t) if last is not None else (0.0, 0.0)
            step = joint_step(p0, p1, np.asarray(depths[i - 1]), small, Kt, conf, prior, threshold_px, depth_weight,
                              prior_yaw=yaw_angle(last.R) if last is not None else 0.0)
        else:
            step = pnp_step(p0, p1, np.asarray(depths[i - 1]), small, Kt, conf, threshold_px)
        if step is not None and step.status == "ok":
            last = step
        steps.append(step if step is not None else Step(np.eye(3), np.zeros(3), "failed"))
    return steps
