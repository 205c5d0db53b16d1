"""Classical monocular VO, VISO2-M's role in the paper: feature tracks -> essential matrix -> pose.

Per frame pair (i, i+1) of one camera:
1. Shi-Tomasi corners (cv2.goodFeaturesToTrack) tracked by pyramidal Lucas-Kanade
   (cv2.calcOpticalFlowPyrLK) forward and backward; a track survives when it returns to within
   ``fb_max_error`` px of where it started. When fewer than ``min_tracks`` survive, new corners are
   detected away from the surviving ones.
2. Median flow below ``min_flow`` px: the camera stands still (identity motion, no RANSAC on noise).
3. Essential matrix with RANSAC (cv2.findEssentialMat, 5-point; by default OpenCV's USAC_ACCURATE,
   RANSAC with local optimisation: about 5x smaller rotation error than plain RANSAC on our synthetic
   street at 320x96), pose by cv2.recoverPose (the cheirality check picks R, t), refined on the
   inliers with a forward-motion prior (`refine_forward`: resolves the rotation-translation ambiguity
   of turns); fewer than ``min_inliers`` inliers = a failed frame: the last
   motion is held (one row per frame always) and counted.
4. Chaining with vo.geometry (paper Eq. 3). Each step is a unit translation, then scaled:

- ``scale="gt"`` ("scale from GT position range", as the paper treats VISO2-M): the unit-step
  trajectory is multiplied by ONE global factor s = |extent(GT)| / |extent(estimate)|, where
  extent = max - min of the camera positions per axis over the whole sequence (the diagonal of the
  bounding box). Only the size of the ground truth's range is used, no per-frame distances and no
  rotation alignment, so speed changes are not recovered: that is the method's weakness the
  benchmark shows.
- ``scale="disparity"`` (no ground truth): every step's inlier tracks are triangulated with the unit
  translation (cv2.triangulatePoints); the metric depth at the same pixels of frame i, from the cached
  disparity (depth = (fx / W) * baseline / disparity) or the synthetic world's exact depth
  (``oracle``), divided by the triangulated depth gives one ratio per point; the step's scale is the
  median ratio (points with depth in [min_depth, max_depth] and at least ``min_parallax_deg`` of
  triangulation angle; fewer than ``min_scale_points``: the previous scale is held, and counted).

Results are poses of camera 0 (KITTI convention, T_w_cam0, world = first camera-0 frame): the motion
of camera ``cam`` is conjugated by the calibration's extrinsic T_cam_cam0 after scaling.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence as Seq

import numpy as np

from depth.engine.ranges import check_ranges
from depth.errors import InputError

log = logging.getLogger(__name__)

# cv2 constants by name (cv2 is imported only when the method runs)
_METHODS = {"ransac": "RANSAC", "usac_accurate": "USAC_ACCURATE", "usac_magsac": "USAC_MAGSAC", "lmeds": "LMEDS"}


@dataclass(frozen=True)
class TrackerConfig:
    max_features: int = 1500  # corners detected per (re-)detection
    min_tracks: int = 600  # re-detect when fewer tracks survive
    quality: float = 0.01  # goodFeaturesToTrack qualityLevel
    min_distance: float = 0.01  # between corners, as a fraction of the image width (12 px on KITTI)
    lk_window: int = 21  # Lucas-Kanade window (px)
    lk_levels: int = 3  # pyramid levels
    fb_max_error: float = 1.0  # px, forward-backward consistency
    border: float = 0.01  # corners this close to the edge (fraction of the width) are not used
    max_width: int = 0  # track on images shrunk to at most this width (0 = full size)

    def __post_init__(self) -> None:
        check_ranges(self, {"max_features": ">=1", "min_tracks": ">=1", "lk_window": ">=2", "lk_levels": ">=0",
                            "max_width": ">=0"}, "tracker.")


@dataclass(frozen=True)
class BaselineConfig:
    data: str = ""  # KITTI root (odometry or raw layout) or a sequence folder; the synthetic world too
    seq: str | None = None
    out: str = "baseline"  # folder: OUT/<seq>.txt (KITTI), OUT/<seq>_tum.txt, OUT/<seq>_baseline.yaml/json
    scale: str = "gt"  # "gt" (global factor from the GT position range) or "disparity"
    cache: str | None = None  # disparity cache (scale="disparity")
    oracle: bool = False  # the synthetic world's exact depth (scale="disparity")
    cam: int | None = None  # camera (None: 2 when present, else 0)
    baseline: float | None = None  # metres the cached disparities encode (None: the cache's training rig, else the calib's pair; depth.rig)
    ransac_method: str = "usac_accurate"  # ransac | usac_accurate (RANSAC + local optimisation) | usac_magsac | lmeds
    ransac_threshold: float = 0.5  # px, Sampson distance in findEssentialMat
    ransac_prob: float = 0.999
    min_inliers: int = 20  # fewer after recoverPose: the frame failed, its motion is held
    forward_prior_deg: float = 1.0  # heading prior of the refinement: a change of heading from the previous
    # step's by this many degrees costs as much as 1 px of Sampson error on one track (0 = off)
    min_flow: float = 0.3  # px median track motion below which the camera is taken as standing still
    min_depth: float = 1.0  # metres, depth range used for the disparity scale
    max_depth: float = 40.0
    min_parallax_deg: float = 1.0  # triangulation angle a point needs to vote on the scale (small angles bias it)
    min_scale_points: int = 10
    max_depth_spread: float = 0.05  # a point votes only where the depth around it varies less (relative)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)

    def __post_init__(self) -> None:
        check_ranges(self, {"baseline": ">0", "min_inliers": ">=1", "min_scale_points": ">=1"})

    def check(self) -> "BaselineConfig":
        if self.scale not in ("gt", "disparity"):
            raise InputError(f"scale must be 'gt' or 'disparity', got {self.scale!r}")
        if self.scale == "disparity" and (self.cache is None) == (not self.oracle):
            raise InputError("scale 'disparity' needs exactly one of --cache DIR or --oracle")
        if self.scale == "gt" and (self.cache is not None or self.oracle):
            raise InputError("--cache/--oracle only apply to --scale disparity")
        if self.ransac_method not in _METHODS:
            raise InputError(f"ransac_method must be one of {', '.join(_METHODS)}, got {self.ransac_method!r}")
        if not 0 < self.min_depth < self.max_depth:
            raise InputError(f"need 0 < min_depth < max_depth, got {self.min_depth}, {self.max_depth}")
        return self


# ------------------------------------------------------------------------------- tracking, two views
def _gray(image: np.ndarray, max_width: int):
    import cv2

    g = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image
    if max_width and g.shape[1] > max_width:
        g = cv2.resize(g, (max_width, round(g.shape[0] * max_width / g.shape[1])), interpolation=cv2.INTER_AREA)
    return g


class Tracker:
    """Keeps a set of corners alive from frame to frame. ``step(gray) -> (p_prev (M, 2), p_cur (M, 2))``
    float32 pixel coordinates of the tracks that survived from the previous frame (empty at the first)."""

    def __init__(self, conf: TrackerConfig):
        self.conf = conf
        self.prev = None
        self.points = np.empty((0, 2), np.float32)

    def _detect(self, gray: np.ndarray, existing: np.ndarray) -> np.ndarray:
        import cv2

        c = self.conf
        h, w = gray.shape
        mind = max(2.0, c.min_distance * w)
        b = max(1, round(c.border * w))
        mask = np.zeros_like(gray)
        mask[b:h - b, b:w - b] = 255
        for x, y in existing:
            cv2.circle(mask, (int(round(x)), int(round(y))), int(mind), 0, -1)
        found = cv2.goodFeaturesToTrack(gray, maxCorners=c.max_features, qualityLevel=c.quality, minDistance=mind,
                                        mask=mask, blockSize=7)
        return np.empty((0, 2), np.float32) if found is None else found.reshape(-1, 2).astype(np.float32)

    def step(self, gray: np.ndarray):
        import cv2

        c = self.conf
        empty = np.empty((0, 2), np.float32)
        if self.prev is None or len(self.points) == 0:
            p0 = p1 = empty
        else:
            lk = dict(winSize=(c.lk_window, c.lk_window), maxLevel=c.lk_levels,
                      criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
            fwd, st1, _ = cv2.calcOpticalFlowPyrLK(self.prev, gray, self.points.reshape(-1, 1, 2), None, **lk)
            bwd, st2, _ = cv2.calcOpticalFlowPyrLK(gray, self.prev, fwd, None, **lk)
            fwd, bwd = fwd.reshape(-1, 2), bwd.reshape(-1, 2)
            h, w = gray.shape
            b = c.border * w
            ok = (st1.ravel() == 1) & (st2.ravel() == 1) & (np.linalg.norm(bwd - self.points, axis=1) < c.fb_max_error)
            ok &= (fwd[:, 0] >= b) & (fwd[:, 0] <= w - 1 - b) & (fwd[:, 1] >= b) & (fwd[:, 1] <= h - 1 - b)
            p0, p1 = self.points[ok], fwd[ok]
        keep = p1
        if len(keep) < c.min_tracks:
            keep = np.concatenate([keep, self._detect(gray, keep)])
        self.prev, self.points = gray, keep.astype(np.float32)
        return p0, p1


@dataclass
class Step:
    """Motion of frame i+1 relative to frame i (paper Eq. 1 form): R_ji (3, 3), unit T_ji (3,), the
    status ("ok", "static", "failed") and, for the disparity scale, the inlier pixels in frame i (M, 2)
    with their depths triangulated at unit baseline (M,)."""

    R: np.ndarray
    t: np.ndarray
    status: str
    pixels: np.ndarray = field(default_factory=lambda: np.empty((0, 2)))
    depths: np.ndarray = field(default_factory=lambda: np.empty(0))


def _skew(t: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])


def _motion(x: np.ndarray, sign: float):
    """5 parameters (rotation vector of R_ji, angles a, b of the heading) -> (R, t) mapping frame-i
    coordinates to frame-(i+1) ones; the heading T_ji = sign * (sin a cos b, sin b, cos a cos b)."""
    import cv2

    R_ji = cv2.Rodrigues(x[:3].reshape(3, 1))[0]
    a, b = x[3], x[4]
    T_ji = sign * np.array([np.sin(a) * np.cos(b), np.sin(b), np.cos(a) * np.cos(b)])
    return R_ji.T, -R_ji.T @ T_ji


def _sampson_px(R, t, x0, x1, fx):
    """Sampson distances (M,) in pixels of normalised homogeneous points x0, x1 (M, 3) under E = [t]x R."""
    E = _skew(t) @ R
    Ex0, Etx1 = x0 @ E.T, x1 @ E
    num = (x1 * Ex0).sum(1)
    den = np.sqrt(Ex0[:, 0] ** 2 + Ex0[:, 1] ** 2 + Etx1[:, 0] ** 2 + Etx1[:, 1] ** 2) + 1e-15
    return fx * num / den


def refine_forward(p0, p1, K, R, t, huber_px: float, prior_deg: float, prior_heading=(0.0, 0.0), iters: int = 20):
    """Refine (R, t) (frame i -> i+1, |t| = 1) on tracks p0 -> p1 (M, 2) by Levenberg-Marquardt: the
    squared Huber-robust Sampson errors (pixels) plus a prior on the heading: its two angles to the
    optical axis (a: towards x, b: towards y, radians) stay near ``prior_heading`` (the previous
    step's, so the camera's mounting pitch and the slow change of heading in turns pass); a deviation
    of ``prior_deg`` costs as much as one pixel of error on one track.

    Why: with tracks good to ~0.15 px, a turn seen by a narrow camera is explained equally well by the
    true motion and by one with a large sideways translation and extra yaw (the rotation-translation
    ambiguity); both pass RANSAC. A car's heading changes slowly, so the prior picks the steady one,
    and costs little where the data decide (on 300 synthetic frames along KITTI 09 at 320x96 the
    rotation error drops from 0.22 to 0.04 deg/m). Two starts: the RANSAC motion and the same rotation with the
    prior's heading; the lower total cost wins."""
    import cv2

    Ki = np.linalg.inv(K)
    x0 = np.c_[p0, np.ones(len(p0))] @ Ki.T
    x1 = np.c_[p1, np.ones(len(p1))] @ Ki.T
    T_ji = -R.T @ t.ravel()
    sign = 1.0 if T_ji[2] >= 0 else -1.0
    h = sign * T_ji / np.linalg.norm(T_ji)
    w_prior = 1.0 / np.radians(prior_deg)
    centre = np.asarray(prior_heading, dtype=np.float64)

    def residuals(x):
        r = _sampson_px(*_motion(x, sign), x0, x1, K[0, 0])
        a = np.abs(r)
        w = np.where(a <= huber_px, 1.0, np.sqrt(huber_px / np.maximum(a, 1e-12)))  # IRLS-style Huber
        return np.concatenate([r * w, w_prior * (x[3:5] - centre)])

    def solve(x):
        lam = 1e-3
        r = residuals(x)
        cost = r @ r
        for _ in range(iters):
            J = np.empty((len(r), 5))
            for j in range(5):
                dx = np.zeros(5)
                dx[j] = 1e-6
                J[:, j] = (residuals(x + dx) - r) / 1e-6
            A, g = J.T @ J, J.T @ r
            while lam < 1e8:
                step = np.linalg.solve(A + lam * np.diag(np.diag(A) + 1e-12), -g)
                r_new = residuals(x + step)
                if r_new @ r_new < cost:
                    x, r, cost, lam = x + step, r_new, r_new @ r_new, lam * 0.3
                    break
                lam *= 10
            else:
                break
            if np.abs(step).max() < 1e-9:
                break
        return x, cost

    rvec = cv2.Rodrigues(R.T)[0].ravel()
    starts = [np.r_[rvec, np.arctan2(h[0], h[2]), np.arcsin(np.clip(h[1], -1, 1))], np.r_[rvec, centre]]
    x, _ = min((solve(x) for x in starts), key=lambda xc: xc[1])
    R2, t2 = _motion(x, sign)
    return R2, t2.reshape(3, 1)


def heading_angles(T_ji: np.ndarray) -> tuple[float, float]:
    """Unit heading (3,) -> its angles to the optical axis (towards x, towards y), radians."""
    sign = 1.0 if T_ji[2] >= 0 else -1.0
    h = sign * T_ji / max(np.linalg.norm(T_ji), 1e-12)
    return float(np.arctan2(h[0], h[2])), float(np.arcsin(np.clip(h[1], -1, 1)))


def two_view(p0: np.ndarray, p1: np.ndarray, K: np.ndarray, conf: BaselineConfig, prior_heading=(0.0, 0.0)) -> Step | None:
    """Tracks of frame i (p0) and i+1 (p1), (M, 2) px, intrinsics K (3, 3) -> Step, or None if it failed.
    ``prior_heading``: the previous step's `heading_angles` (the forward prior's centre)."""
    import cv2

    if len(p0) < max(5, conf.min_inliers):
        return None
    if np.median(np.linalg.norm(p1 - p0, axis=1)) < conf.min_flow:
        return Step(np.eye(3), np.zeros(3), "static")
    method = getattr(cv2, _METHODS[conf.ransac_method])
    E, mask = cv2.findEssentialMat(p0, p1, K, method=method, prob=conf.ransac_prob, threshold=conf.ransac_threshold)
    if E is None or E.shape != (3, 3):  # several solutions stack to (3k, 3): degenerate, take none
        if E is None or E.shape[0] % 3:
            return None
        E = E[:3]
    n, R, t, mask = cv2.recoverPose(E, p0, p1, K, mask=mask)
    if n < conf.min_inliers:
        return None
    inl = mask.ravel() > 0
    if conf.forward_prior_deg > 0:
        R, t = refine_forward(p0[inl], p1[inl], K, R, t, conf.ransac_threshold, conf.forward_prior_deg, prior_heading)
    # [R|t] maps frame-i coordinates to frame-(i+1) ones; the pose of i+1 in frame i is its inverse
    R_ji, T_ji = R.T, (-R.T @ t).ravel()
    P0 = K @ np.hstack([np.eye(3), np.zeros((3, 1))])
    P1 = K @ np.hstack([R, t])
    X = cv2.triangulatePoints(P0, P1, p0[inl].T.astype(np.float64), p1[inl].T.astype(np.float64))
    X = X[:3] / X[3]
    # triangulation angle between the two rays to each point
    c1 = T_ji.reshape(3, 1)
    r0, r1 = X, X - c1
    cosang = (r0 * r1).sum(0) / (np.linalg.norm(r0, axis=0) * np.linalg.norm(r1, axis=0) + 1e-12)
    ok = (X[2] > 0) & (np.degrees(np.arccos(np.clip(cosang, -1, 1))) >= conf.min_parallax_deg)
    return Step(R_ji, T_ji, "ok", p0[inl][ok].astype(np.float64), X[2][ok])


def sample_depth(depth: np.ndarray, pixels: np.ndarray, image_size: tuple[int, int], max_spread: float = 0.0) -> np.ndarray:
    """Depth map (h, w) metres (0 = none) of any size; pixels (M, 2) in an image of ``image_size`` (W, H)
    -> (M,) metres, 0 where there is none. Inverse depth is interpolated bilinearly (exact on planes;
    nearest-pixel depth on a slanted road is biased long, since depth is convex in the image row);
    a point whose four neighbours do not all have depth gets 0, and so does one on a depth edge: the
    four depths differ by more than ``max_spread`` relative (> 0 to enable; corners tracked on an object's
    outline would otherwise read the background's depth)."""
    from depth.rig import map_pixels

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


def step_scale(step: Step, depth: np.ndarray, image_size, conf: BaselineConfig) -> float | None:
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


# ----------------------------------------------------------------------------------------- the method
def estimate_steps(images: Seq[np.ndarray], K: np.ndarray, conf: BaselineConfig, progress: bool = True) -> list[Step]:
    """N frames (H, W, 3) uint8 RGB or (H, W) grey, intrinsics K (3, 3) -> N-1 Steps (failed ones hold
    the previous motion, status "failed")."""
    from tqdm import tqdm

    from depth.rig import map_pixels, scale_intrinsics

    tracker = Tracker(conf.tracker)
    steps: list[Step] = []
    last = Step(np.eye(3), np.zeros(3), "static")
    Kt = None
    for i in tqdm(range(len(images)), desc="baseline", unit="frame", disable=None if progress else True):
        image = np.asarray(images[i])
        gray = _gray(image, conf.tracker.max_width)
        if Kt is None:
            full, small = (image.shape[1], image.shape[0]), (gray.shape[1], gray.shape[0])
            Kt = scale_intrinsics(K, full, small)
        p0, p1 = tracker.step(gray)
        if i == 0:
            continue
        step = two_view(p0, p1, Kt, conf, heading_angles(last.t) if last.status == "ok" else (0.0, 0.0))
        if step is None:
            step = Step(last.R, last.t, "failed")
        else:
            if small != full:  # pixels back to full size for the depth lookup
                step.pixels = map_pixels(step.pixels, small, full)
            last = step
        steps.append(step)
    return steps


def chain(steps: list[Step], scales: np.ndarray) -> np.ndarray:
    """Steps and per-step scales (N-1,) -> (N, 4, 4) poses of the tracked camera in its first frame."""
    from vo.geometry import integrate

    R = np.stack([s.R for s in steps]) if steps else np.zeros((0, 3, 3))
    t = np.stack([s.t for s in steps]) * scales[:, None] if steps else np.zeros((0, 3))
    return integrate(R, t)


def to_cam0(poses_cam: np.ndarray, T_cam_cam0: np.ndarray) -> np.ndarray:
    """Poses of camera c relative to its first frame (N, 4, 4) -> T_w_cam0 (world = first camera-0 frame):
    T_w_cam0(i) = inv(T_cam_cam0) @ T_c0_ci @ T_cam_cam0."""
    return np.linalg.inv(T_cam_cam0) @ poses_cam @ T_cam_cam0


def run_baseline(images, K: np.ndarray, conf: BaselineConfig, *, T_cam_cam0: np.ndarray | None = None,
                 gt_poses: np.ndarray | None = None, depths=None, progress: bool = True) -> tuple[np.ndarray, dict]:
    """The pure core. images: N frames of camera c; K (3, 3) at their size; T_cam_cam0 (4, 4) of camera c
    (identity: camera 0). scale "gt" needs gt_poses (N, 4, 4) T_w_cam0; "disparity" needs depths: N
    metric depth maps (h, w) metres, 0 = none (any h, w; len() and [i]).
    Returns (T_w_cam0 (N, 4, 4), stats dict)."""
    conf.check()
    n = len(images)
    if n < 2:
        raise InputError(f"the baseline needs at least 2 frames, got {n}")
    T_cc0 = np.eye(4) if T_cam_cam0 is None else np.asarray(T_cam_cam0, dtype=np.float64)
    if conf.scale == "gt":
        if gt_poses is None:
            raise InputError("scale 'gt' needs ground-truth poses (the sequence has none)")
        gt_poses = np.asarray(gt_poses, dtype=np.float64)
        if gt_poses.shape != (n, 4, 4):
            raise InputError(f"ground truth has {len(gt_poses)} poses for {n} frames")
    elif depths is None or len(depths) != n:
        raise InputError(f"scale 'disparity' needs one depth map per frame ({n}), got {None if depths is None else len(depths)}")
    steps = estimate_steps(images, K, conf, progress)
    status = [s.status for s in steps]
    stats = {"frames": n, "ok": status.count("ok"), "static": status.count("static"), "failed": status.count("failed")}
    if conf.scale == "gt":
        unit = chain(steps, np.ones(len(steps)))
        gt_cam = T_cc0 @ np.linalg.inv(gt_poses[0]) @ gt_poses @ np.linalg.inv(T_cc0)  # camera c in its first frame
        s = gt_range_scale(unit[:, :3, 3], gt_cam[:, :3, 3])
        scales = np.full(len(steps), s)
        stats["scale_factor"] = s
    else:
        image_size = (np.asarray(images[0]).shape[1], np.asarray(images[0]).shape[0])
        scales = np.zeros(len(steps))
        held, last = 0, None
        for k, step in enumerate(steps):
            sc = step_scale(step, np.asarray(depths[k], dtype=np.float32), image_size, conf) if step.status == "ok" else None
            if sc is None and step.status != "static":
                held += 1
                sc = last if last is not None else 1.0
            elif sc is not None:
                last = sc
            scales[k] = 0.0 if step.status == "static" else sc
        if last is None:
            log.warning("no step had enough points with depth for a metric scale: unit steps")
        stats["scale_held"] = held
        stats["scale_median"] = float(np.median(scales[scales > 0])) if (scales > 0).any() else None
    if stats["failed"]:
        log.warning("%d of %d frame pairs failed (too few inliers): their motion was held from the previous pair",
                    stats["failed"], n - 1)
    if stats.get("scale_held"):
        log.warning("%d of %d steps had too few points with depth: their scale was held", stats["scale_held"], n - 1)
    return to_cam0(chain(steps, scales), T_cc0), stats


# ---------------------------------------------------------------------------------- files on disk
class _Frames:
    def __init__(self, seq, cam: int, what: str = "image"):
        self.seq, self.cam, self.what = seq, cam, what

    def __len__(self) -> int:
        return len(self.seq)

    def __getitem__(self, i: int):
        if self.what == "image":
            return self.seq.image(i, self.cam)
        d = self.seq.depth(i, self.cam)
        if d is None:
            raise InputError(f"{self.seq.path}: no exact depth for frame {i} (depth_{self.cam}/); --oracle needs the synthetic world")
        return d


class _CachedDepth:
    """Disparity fraction of width -> metres, frame by frame."""

    def __init__(self, disp, fx_over_w: float, baseline: float):
        self.disp, self.fx_over_w, self.baseline = disp, fx_over_w, baseline

    def __len__(self) -> int:
        return len(self.disp)

    def __getitem__(self, i: int) -> np.ndarray:
        from depth.rig import disparity_to_depth

        return disparity_to_depth(self.disp[i], self.fx_over_w, self.baseline)


def main(conf: BaselineConfig) -> Path:
    """Run on a sequence on disk; writes OUT/<seq>.txt (KITTI rows), OUT/<seq>_tum.txt,
    OUT/<seq>_baseline.yaml (config) and OUT/<seq>_baseline.json (counts); returns the KITTI file."""
    import json

    from depth.engine.atomic import atomic_write_text
    from depth.engine.config import save_config
    from pipeline.data.kitti import open_sequence
    from vo.pose_io import write_kitti_poses, write_tum

    conf.check()
    if not conf.data:
        raise InputError("no --data given (a KITTI root or sequence folder)")
    seq = open_sequence(conf.data, conf.seq)
    cam = seq.camera(conf.cam)
    if not seq.has_camera(cam):
        raise InputError(f"{seq.path}: no images for camera {cam} (image_{cam})")
    K = seq.calib.K(cam)
    H, W = seq.image(0, cam).shape[:2]
    if seq.calib.image_size(cam) != (W, H):
        from depth.rig import scale_intrinsics

        K = scale_intrinsics(K, seq.calib.image_size(cam), (W, H))
    depths = None
    if conf.scale == "disparity":
        if conf.oracle:
            depths = _Frames(seq, cam, "depth")
        else:
            from depth.rig import fx_over_width
            from pipeline.cache import DisparityCache

            cache = DisparityCache(conf.cache)
            B, _ = seq.calib.disparity_baseline(cam, conf.baseline, cache.training_rig, str(cache.path))
            depths = _CachedDepth(cache.sequence(seq.name, cam), fx_over_width(K, W), B)
    elif seq.poses is None:
        raise InputError(f"{seq.path}: sequence {seq.name} has no ground-truth poses for --scale gt; use --scale disparity")
    poses, stats = run_baseline(_Frames(seq, cam), K, conf, T_cam_cam0=seq.calib.T_cam_cam0(cam),
                                gt_poses=seq.poses, depths=depths)
    out = Path(conf.out)
    path = write_kitti_poses(out / f"{seq.name}.txt", poses)
    times = seq.timestamps if seq.timestamps is not None and len(seq.timestamps) == len(poses) else 0.1 * np.arange(len(poses))
    write_tum(out / f"{seq.name}_tum.txt", poses, times)
    save_config(conf, out / f"{seq.name}_baseline.yaml")
    atomic_write_text(out / f"{seq.name}_baseline.json", json.dumps(stats, indent=2) + "\n")
    log.info("%s: %d frames, %d ok, %d static, %d failed -> %s", seq.name, stats["frames"], stats["ok"], stats["static"],
             stats["failed"], path)
    return path
