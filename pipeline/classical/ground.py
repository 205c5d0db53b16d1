"""The road plane of one frame pair, by the homography that carries the road's pixels from frame i onto frame i+1.

A car's camera rides at a known, constant height H over the road. Given the pair's rotation and unit translation
(the tracker's two-view step, where the fit starts), a plane n . X = d of frame i (n unit, X in camera coordinates,
x right, y down) maps pixel x of frame i to K (R + t m^T) K^-1 x in frame i+1, with m = n / d. The m whose
homography best carries the road region of frame i onto frame i+1 (photometrically, every pixel of it,
Huber-robust) gives the road's distance d = 1 / |m| in units of the step, so the step is H / d metres long
(`scale.ground_step_lengths`). Every pixel of the road votes, not just the few corners a tracker keeps on asphalt.

1. The road region: the pixels whose rays point at least ``min_depression_deg`` below the optical axis and at
   most ``max_lateral`` times their height below the camera to either side (``|x| <= max_lateral * y``: a
   trapezoid over the lane ahead; both ratios hold at any scale, so no metric depth is needed).
2. A coarse search over level planes (d log-spaced over ``search_range``), then Gauss-Newton over the three entries
   of m with Huber weights (``huber`` grey levels), both on a quarter of the region's pixels (`COARSE_STEP`): a
   parked car or a vehicle ahead in the region is down-weighted.
   With m, two gains of the image's fixed brightness falloff (a lens's vignetting: both frames read as divided by
   ``1 - c_x u^2 - c_y v^2``, u, v the pixel's offset from the principal point over half the image's width and height):
   a falloff that stays in the image while the road moves through it otherwise pulls the fit towards less motion
   (a third darker at the corners: an analytic road's step read 19 % short, rendered drives' 4-10 %).
3. From there Tukey's weights (zero beyond a few times the residuals' MAD) and the motion freed with the plane:
   K (R' + tau n^T) K^-1 over R' = exp([w]x) R, tau = t' / d and the normal n, the road's own reading of the pair's
   rotation, direction of travel and distance (d = 1 / |tau|). A tracker reading features 10-80 m out errs in a
   sharp turn by a fifth of a degree in rotation and degrees in direction, and a plane held to that motion bends to
   it: 15-25 % long on rendered drives, an analytic road 10 % short or no plane. A Gaussian prior of the tracker's
   usual accuracy (``ROTATION_SIGMA_DEG``) holds the rotation where the road cannot tell it from the plane's tilt.
4. The plane stands only where it is the road: its normal within ``max_tilt_deg`` of the camera's down axis (a small
   pitch, roll or grade passes, a wall across the road does not), at least ``min_share`` of the region's pixels
   that stay in view within ``huber`` of their match, and the road explaining the motion: its cost at most ``max_cost_ratio`` times
   that of a plane at infinity (the fitted rotation alone; a textureless region or a crest's sky fails it). Otherwise the
   pair reports no plane (None) and its step length falls back.

Pure: arrays in, a `RoadPlane` or None out; deterministic.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from advo.depth.engine.ranges import check_ranges
from advo.depth.errors import InputError


@dataclass(frozen=True)
class GroundConfig:
    """Settings of the road-plane scale (``advo baseline --scale ground``; keys ``ground.*``)."""

    camera_height: float | None = None  # metres of the tracked camera over the road (None: the stage reads the input's own)
    camera_height_source: str | None = None  # where camera_height came from (the stage fills it in)
    # the road region starts this far below the optical axis: the near road (within about 10 camera heights), the
    # car's own lane and flat over a crest or a sag, where further rows reach the verge and bend
    min_depression_deg: float = 6.0
    max_lateral: float = 1.5  # and reaches this many times the camera's height to either side (the lane ahead)
    blur_px: float = 1.0  # Gaussian sigma of the images before matching
    huber: float = 4.0  # grey levels (0-255): residuals beyond it are down-weighted
    search_range: tuple[float, float] = (0.4, 30.0)  # road distances in step units the coarse search spans
    search_steps: int = 24
    stride: int = 2  # every stride-th pixel of the region in each direction is matched
    iterations: int = 15  # Gauss-Newton
    max_tilt_deg: float = 10.0  # the plane's normal within this of the camera's down axis
    min_share: float = 0.5  # share of the region's pixels in view in frame i+1 within `huber` of their match
    max_cost_ratio: float = 0.8  # the plane's cost over that of a plane at infinity
    window: int = 9  # running median of the per-pair step lengths over this many pairs, odd (1: none)

    def __post_init__(self) -> None:
        check_ranges(self, {"max_lateral": ">0", "blur_px": ">=0", "huber": ">0", "search_steps": ">=2", "stride": ">=1",
                            "iterations": ">=1", "max_tilt_deg": ">0", "max_cost_ratio": ">0", "window": ">=1"},
                     "ground.")
        if self.camera_height is not None and not (np.isfinite(self.camera_height) and self.camera_height > 0):
            raise InputError(f"camera height (--camera-height, ground.camera_height) must be a finite number of metres "
                             f"> 0, got {self.camera_height}")
        depression = self.min_depression_deg
        if not (isinstance(depression, (int, float)) and 0 <= depression < 90):  # also NaN; at 90 the region is empty
            raise InputError(f"ground.min_depression_deg must lie in [0, 90) degrees, got {self.min_depression_deg}")
        if self.window % 2 == 0:  # the running median is centred on its pair: an even count has no centre
            raise InputError(f"ground.window must be odd, got {self.window}")
        if not 0 < self.min_share <= 1:
            raise InputError(f"ground.min_share must lie in (0, 1], got {self.min_share}")
        if len(self.search_range) != 2:
            raise InputError(f"ground.search_range must be two distances 0 < near < far, got {self.search_range}")
        lo, hi = self.search_range
        if not 0 < lo < hi:
            raise InputError(f"ground.search_range must be two distances 0 < near < far, got {self.search_range}")


@dataclass(frozen=True)
class RoadPlane:
    """A plane n . X = distance in frame i's camera coordinates: ``normal`` (3,) unit, towards the road (near +y);
    ``distance`` > 0 in units of the step; ``direction`` (3,) unit and ``rotation`` (3, 3): the t and R of the pair's
    [R | t] as the road reads them; ``share`` of the region's pixels matched within ``huber``; ``cost_ratio`` of its
    cost over a plane at infinity's; ``confidence`` in (0, 1]."""

    normal: np.ndarray
    distance: float
    direction: np.ndarray
    rotation: np.ndarray
    share: float
    cost_ratio: float
    confidence: float


def road_region(K: np.ndarray, size: tuple[int, int], conf: GroundConfig) -> np.ndarray:
    """Intrinsics K (3, 3) of images of ``size`` (W, H) -> the road region's pixel coordinates (M, 2), every
    ``stride``-th row and column, 2 px clear of the border (read-only: one array serves every pair of a drive)."""
    K = np.asarray(K, dtype=np.float64)
    return _region(K.tobytes(), int(size[0]), int(size[1]), conf.min_depression_deg, conf.max_lateral, conf.stride)


@lru_cache(maxsize=8)
def _region(K_bytes: bytes, W: int, H: int, min_depression_deg: float, max_lateral: float, stride: int) -> np.ndarray:
    K = np.frombuffer(K_bytes, dtype=np.float64).reshape(3, 3)
    v, u = np.mgrid[2:H - 2:stride, 2:W - 2:stride].astype(np.float64)
    rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T
    x, y = rays[..., 0], rays[..., 1]
    inside = (y >= np.tan(np.radians(min_depression_deg))) & (np.abs(x) <= max_lateral * y)
    pixels = np.stack([u[inside], v[inside]], -1)
    pixels.flags.writeable = False
    return pixels


_ROW = 1024


def _map_buffers(n: int) -> tuple[np.ndarray, np.ndarray]:
    """cv2.remap's two maps for n points, rows of `_ROW`, filled in place at every warp (their tail stays 0)."""
    rows = -(-n // _ROW)
    return np.zeros((rows, _ROW), np.float32), np.zeros((rows, _ROW), np.float32)
ROT, U, V, GAINS = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 11)  # the parts of a matcher's parameters p (11,)


class _Matcher:
    """Frame i's road pixels against frame i+1 under plane homographies K (R + u v^T) K^-1: ``cost(p)`` and
    ``normal_equations(p, basis)``. Parameters p (11,): w (3) a rotation vector, R = exp([w]x) R0 (R0 the pair's
    rotation); u (3) the translation's part (the unit step, or tau = t / d); v (3) the plane's (m = n / d, or its
    normal); the falloff's two gains. ``basis`` (11, k): the k directions of p a fit moves."""

    def __init__(self, I0: np.ndarray, I1: np.ndarray, K: np.ndarray, R: np.ndarray, pixels: np.ndarray, huber: float):
        import cv2

        self.I1 = I1
        self.gx = cv2.Sobel(I1, cv2.CV_32F, 1, 0, ksize=3) / 8
        self.gy = cv2.Sobel(I1, cv2.CV_32F, 0, 1, ksize=3) / 8
        self.K = np.asarray(K, dtype=np.float64)
        self.q = np.c_[pixels, np.ones(len(pixels))] @ np.linalg.inv(self.K).T  # rays of frame i (M, 3)
        self.R0 = np.asarray(R, dtype=np.float64)
        self._rotation = (None, None, None)  # the last rotation vector, its rays R q and K R q (by column)
        self._map = _map_buffers(len(pixels))
        self.ref = self._sample(I0, self._maps(pixels[:, 0], pixels[:, 1])).astype(np.float64)
        H, W = I1.shape
        self._centre = (float(self.K[0, 2]), float(self.K[1, 2]), 0.5 * W, 0.5 * H)
        self.ref_falloff = self._falloff(pixels[:, 0], pixels[:, 1])  # (M, 2)
        self._ref_times_falloff = self.ref[:, None] * self.ref_falloff  # the gains' Jacobian's frame-i part
        self.huber = huber

    def coarse(self, step: int) -> "_Matcher":
        """The same match on every ``step``-th of the region's pixels (in the region's order), sharing the images."""
        import copy

        sub = copy.copy(self)
        keep = slice(None, None, step)
        sub.q, sub.ref, sub.ref_falloff = self.q[keep], self.ref[keep], self.ref_falloff[keep]
        sub._ref_times_falloff, sub._rotation = self._ref_times_falloff[keep], (None, None, None)
        sub._map = _map_buffers(len(sub.q))
        return sub

    def _maps(self, x: np.ndarray, y: np.ndarray):
        """Coordinates (M,) and (M,) -> cv2.remap's two maps, rows of `_ROW` (remap takes fewer than 2^15 columns)."""
        for buffer, values in zip(self._map, (x, y)):
            buffer.reshape(-1)[:len(values)] = values
        return self._map

    def _sample(self, image: np.ndarray, maps) -> np.ndarray:
        """``image`` read bilinearly at the maps' points -> (M,)."""
        import cv2

        return cv2.remap(image, *maps, cv2.INTER_LINEAR).ravel()[:len(self.q)]

    def _falloff(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Pixels (M,), (M,) -> (M, 2): their squared offsets from the principal point over half the width, height."""
        cx, cy, half_w, half_h = self._centre
        out = np.empty((len(x), 2))
        np.square((x - cx) * (1.0 / half_w), out=out[:, 0])
        np.square((y - cy) * (1.0 / half_h), out=out[:, 1])
        return out

    def rotation(self, w: np.ndarray) -> np.ndarray:
        """Rotation vector w (3,) -> R (3, 3) = exp([w]x) R0."""
        import cv2

        return cv2.Rodrigues(np.asarray(w, dtype=np.float64))[0] @ self.R0

    def rotated(self, w: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Rotation vector w (3,) -> (the rays rotated, R q, and their homography's rotation part, K R q), each (M, 3)
        as three columns (a warp reads columns); kept for the last w: the plane's fit never moves it."""
        if self._rotation[0] is None or not np.array_equal(self._rotation[0], w):
            R = self.rotation(w) if w.any() else self.R0
            Rq = self.q @ R.T
            Rq = [np.ascontiguousarray(Rq[:, j]) for j in range(3)]
            KRq = [self.K[j, 0] * Rq[0] + self.K[j, 1] * Rq[1] + self.K[j, 2] * Rq[2] for j in range(3)]
            self._rotation = (w.copy(), Rq, KRq)
        return self._rotation[1], self._rotation[2]

    def _warp(self, p: np.ndarray):
        """Parameters p (11,) -> (the warped points' x, y (M,) and depth factor z (M,), 1 where not in front; in front
        (M,) bool; the rays' plane term s = q . v (M,); b = K u (3,))."""
        s, b = self.q @ p[V], self.K @ p[U]
        w = [a + s * bj for a, bj in zip(self.rotated(p[ROT])[1], b)]  # K R q + s K u, one column at a time
        ok = w[2] > 1e-9
        z = np.where(ok, w[2], 1.0)
        return w[0] / z, w[1] / z, z, ok, s, b

    def residuals(self, p: np.ndarray):
        """Parameters p (11,) -> (residuals (M,) grey levels, 0 where the match leaves frame i+1; valid (M,) bool; warp
        data). Both frames are read divided by the falloff, to first order: times ``1 + c . falloff``."""
        x, y, z, ok, s, b = self._warp(p)
        H, W = self.I1.shape
        ok &= (x >= 0) & (x <= W - 1) & (y >= 0) & (y <= H - 1)
        maps = self._maps(np.where(ok, x, 0.0), np.where(ok, y, 0.0))
        read, gains, falloff, gain = self._sample(self.I1, maps), p[GAINS], None, 1.0
        if gains.any():
            falloff = self._falloff(x, y)
            gain = 1.0 + falloff @ gains
            r = read * gain - self.ref * (1.0 + self.ref_falloff @ gains)
        else:  # the coarse search's level planes: no falloff yet, none to compute
            r = read - self.ref
        return np.where(ok, r, 0.0), ok, (x, y, z, s, b, maps, read, falloff, gain)

    def _weights(self, r: np.ndarray, ok: np.ndarray, tukey: float | None) -> np.ndarray:
        """Huber's weights, or Tukey's biweight of width ``tukey`` (grey levels: 0 beyond it)."""
        a = np.abs(r)
        if tukey is not None:
            return np.where(a < tukey, (1 - (a / tukey) ** 2) ** 2, 0.0) * ok
        return np.where(a <= self.huber, 1.0, self.huber / np.maximum(a, 1e-12)) * ok

    def cost(self, p: np.ndarray) -> float:
        """Mean Huber cost over the pixels that stay in frame i+1 (inf if fewer than half do)."""
        return self.huber_cost(*self.residuals(p)[:2])

    def huber_cost(self, r: np.ndarray, ok: np.ndarray) -> float:
        """`cost` of residuals already read: r (M,), valid (M,) bool."""
        if ok.sum() < 0.5 * len(ok):
            return np.inf
        a = np.abs(r[ok])
        return float(np.where(a <= self.huber, 0.5 * a ** 2, self.huber * (a - 0.5 * self.huber)).mean())

    def normal_equations(self, p: np.ndarray, basis: np.ndarray, tukey: float | None = None):
        """-> (J^T W J (k, k), J^T W r (k,), residuals (M,), valid (M,)) of the robustly weighted Gauss-Newton step
        along the k columns of ``basis`` (11, k) (Huber's weights, or Tukey's of width ``tukey``)."""
        r, ok, (x, y, z, s, b, maps, read, falloff, gain) = self.residuals(p)
        falloff = self._falloff(x, y) if falloff is None else falloff
        gx, gy = self._sample(self.gx, maps), self._sample(self.gy, maps)
        scale = gain / np.where(ok, z, 1.0)
        gx, gy = gx * scale, gy * scale
        J = np.zeros((len(r), 11))
        # the image gradient along d(pixel)/dh = [e_x - x e_z; e_y - y e_z] / z at h = K R q + s K u (the homogeneous
        # point), times dh/du = s K, dh/dv = K u q^T and, for a rotation exp([dw]x) R, dh/dw = -K [R q]x; only the
        # parts the basis moves
        moves = basis.any(1)
        if moves[ROT].any() or moves[U].any():
            K = self.K
            gxy = gx * x + gy * y
            g0, g1, g2 = (gx * K[0, j] + gy * K[1, j] - gxy * K[2, j] for j in range(3))  # the gradient times K
            for j, g in enumerate((g0, g1, g2)):
                np.multiply(g, s, out=J[:, U.start + j])
            a0, a1, a2 = self.rotated(p[ROT])[0]  # gK . (-[Rq]x dw) = dw . (Rq x gK)
            np.subtract(a1 * g2, a2 * g1, out=J[:, 0])
            np.subtract(a2 * g0, a0 * g2, out=J[:, 1])
            np.subtract(a0 * g1, a1 * g0, out=J[:, 2])
        np.multiply((gx * (b[0] - x * b[2]) + gy * (b[1] - y * b[2]))[:, None], self.q, out=J[:, V])
        np.subtract(read[:, None] * falloff, self._ref_times_falloff, out=J[:, GAINS])
        J = J[:, moves] @ basis[moves]
        Jw = J * self._weights(r, ok, tukey)[:, None]
        return Jw.T @ J, Jw.T @ r, r, ok


# the tracker's rotation is good to about this (its median error on the validation drives): the freed fit moves it
# only where the road's own evidence outweighs that (a sharp turn's), and holds it where the road cannot tell pitch
# from the plane's tilt and its length (a straight, a small or coarse road region)
ROTATION_SIGMA_DEG = 0.05
_PLANE = np.eye(11)[:, 6:]  # the plane's m and the gains move, the motion held
# the coarse search and Huber's plane fit read every this-many-th pixel of the region: they only find where Tukey's
# fit starts (and its width), which reads them all; the blurred road's neighbouring pixels carry much the same
COARSE_STEP = 4


def _gauss_newton(match: _Matcher, p: np.ndarray, basis: np.ndarray, iterations: int,
                  tukey: float | None, rotation_precision: float = 0.0) -> np.ndarray | None:
    """Robust Gauss-Newton of p (11,) along ``basis`` (11, k), from ``p``, with a Gaussian prior of
    ``rotation_precision`` (squared grey levels per squared radian) holding the rotation vector near 0, the pair's
    own rotation; None where the match leaves frame i+1 or degenerates."""
    B = basis[ROT]  # (3, k): how the fit's coordinates move the rotation
    prior = rotation_precision * (B.T @ B)
    for _ in range(iterations):
        A, g, _, ok = match.normal_equations(p, basis, tukey)
        if ok.sum() < 0.5 * len(ok):
            return None
        A, g = A + prior, g + rotation_precision * (B.T @ p[ROT])
        try:
            dp = basis @ -np.linalg.solve(A + np.diag(1e-9 * np.diag(A) + 1e-12), g)  # damped by each column's size
        except np.linalg.LinAlgError:
            return None
        p = p + dp
        if np.linalg.norm(dp[:9]) < 1e-5 * np.linalg.norm(p[:9]):  # lengths to 1e-4, directions to 1e-3 degrees
            break
    return p


def fit_road_plane(I0: np.ndarray, I1: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray,
                   conf: GroundConfig) -> RoadPlane | None:
    """Grey frames i and i+1 (H, W) (any dtype), intrinsics K (3, 3) at their size and the pair's motion: [R | t]
    (3, 3), (3,) maps frame-i coordinates to frame-(i+1) ones, |t| = 1 -> the road's plane in frame i in units of the
    step, or None where the road is not seen (see the module's checks)."""
    I0, I1 = _prepared(I0, I1, conf)
    return _fit(I0, I1, K, R, t, conf)


def _prepared(I0: np.ndarray, I1: np.ndarray, conf: GroundConfig) -> tuple[np.ndarray, np.ndarray]:
    """Two grey frames (H, W) -> float32 and blurred by ``conf.blur_px``, as the matcher reads them."""
    import cv2

    I0, I1 = (np.asarray(I, dtype=np.float32) for I in (I0, I1))
    if I0.ndim != 2 or I0.shape != I1.shape:
        raise ValueError(f"fit_road_plane: expected two grey images (H, W) of one size, got {I0.shape} and {I1.shape}")
    if conf.blur_px > 0:
        I0, I1 = (cv2.GaussianBlur(I, (0, 0), conf.blur_px) for I in (I0, I1))
    return I0, I1


def _joint(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A plane fit's p (11,) (the unit step u, the plane's m) -> (p with u as tau = u |m| and v the plane's unit
    normal; the basis (11, 10) of the joint fit: the rotation, tau, the normal's two tangent directions, the gains)."""
    p = p.copy()
    norm = np.linalg.norm(p[V])
    p[U], p[V] = p[U] * norm, p[V] / norm
    tangent = np.linalg.svd(p[V][None])[2][1:]  # (2, 3): orthonormal, orthogonal to the normal
    basis = np.zeros((11, 10))
    basis[:6, :6], basis[V, 6:8], basis[GAINS, 8:] = np.eye(6), tangent.T, np.eye(2)
    return p, basis


def _fit(I0: np.ndarray, I1: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray,
         conf: GroundConfig) -> RoadPlane | None:
    """`fit_road_plane` of frames already `_prepared`."""
    pixels = road_region(K, (I0.shape[1], I0.shape[0]), conf)
    if len(pixels) < 100:
        return None
    match = _Matcher(I0, I1, K, R, pixels, conf.huber)
    t = np.asarray(t, dtype=np.float64).ravel()
    lo, hi = conf.search_range
    candidates = [np.r_[0.0, 0.0, 0.0, t, 0.0, 1.0 / d, 0.0, 0.0, 0.0] for d in np.geomspace(lo, hi, conf.search_steps)]
    coarse = match.coarse(COARSE_STEP)
    p = _gauss_newton(coarse, min(candidates, key=coarse.cost), _PLANE, conf.iterations, None)
    if p is None or not np.linalg.norm(p[V]) > 0:
        return None
    # Huber's fit converged under the tracker's motion: Tukey's, whose weights reach 0, then drops what does not match,
    # the motion freed with the plane (the module's step 3)
    r, ok, _ = match.residuals(p)
    mad = 1.4826 * float(np.median(np.abs(r[ok]))) if ok.any() else 0.0
    p, basis = _joint(p)
    noise = max(mad, 0.25 * conf.huber)
    p = _gauss_newton(match, p, basis, conf.iterations, 4.685 * noise, (noise / np.radians(ROTATION_SIGMA_DEG)) ** 2)
    if p is None:
        return None
    tau = p[U] * np.linalg.norm(p[V])  # tau n^T = u v^T with n = v / |v|
    norm = float(np.linalg.norm(tau))
    if not np.isfinite(norm) or norm <= 0:
        return None
    normal, distance = p[V] / np.linalg.norm(p[V]), 1.0 / norm
    infinity = p.copy()
    infinity[U] = 0.0  # the plane at infinity: the rotation alone, under the same falloff
    r, ok, _ = match.residuals(p)
    cost, cost_inf = match.huber_cost(r, ok), match.cost(infinity)
    share = float((np.abs(r[ok]) <= conf.huber).mean()) if ok.any() else 0.0
    ratio = cost / cost_inf if cost_inf > 0 else np.inf
    if normal[1] < np.cos(np.radians(conf.max_tilt_deg)) or share < conf.min_share or not ratio <= conf.max_cost_ratio:
        return None
    return RoadPlane(normal, distance, tau / norm, match.rotation(p[ROT]), share, ratio, share * (1.0 - ratio))


def road_distance(I0: np.ndarray, I1: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray,
                  conf: GroundConfig, backward: bool = True) -> tuple[float, float, np.ndarray] | None:
    """The pair's road read one way (`_fit`): backward, frame i+1's region matched onto frame i under the inverse
    motion, or forward, frame i's onto frame i+1 -> (the camera's distance from the road in units of the step,
    confidence, the direction of travel as the road reads it: camera i+1's centre in frame i (3,), unit), or None
    where the road is not seen. Backward every pixel of the region stays in view (frame i sees the same road further
    ahead), forward the nearest rows leave the next frame; and each way matches a view of the road onto a finer or
    coarser one of itself, so their lengths err oppositely (about 1 % each way at 320x96). Callers alternate the ways
    over the pairs they read (`scale.ground_heights`): a running median over pairs then holds both, at one fit a
    reading."""
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64).ravel()
    I0, I1 = _prepared(I0, I1, conf)
    plane = _fit(I1, I0, K, R.T, -R.T @ t, conf) if backward else _fit(I0, I1, K, R, t, conf)
    if plane is None:
        return None
    # backward, the fit's [R | t] maps frame-(i+1) coordinates to frame-i ones: its t is camera i+1's centre in frame
    # i; forward, that centre is -R^T t of the fit's own motion
    centre = plane.direction if backward else -plane.rotation.T @ plane.direction
    return plane.distance, plane.confidence, centre / np.linalg.norm(centre)
