"""One frame pair: essential matrix with RANSAC, recoverPose, the forward-prior refinement, triangulation."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from advo.pipeline.classical.config import RANSAC_METHODS, ClassicalVOConfig
from advo.pipeline.classical.least_squares import huber_slope, huber_weights, levenberg_marquardt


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
    """(..., 3) -> (..., 3, 3) cross-product matrices."""
    t = np.asarray(t, dtype=np.float64)
    S = np.zeros(t.shape + (3,))
    S[..., 0, 1], S[..., 0, 2], S[..., 1, 2] = -t[..., 2], t[..., 1], -t[..., 0]
    S[..., 1, 0], S[..., 2, 0], S[..., 2, 1] = t[..., 2], -t[..., 1], t[..., 0]
    return S


def _motion(x: np.ndarray, sign: float):
    """5 parameters (rotation vector of R_ji, angles a, b of the heading) -> (R, t) mapping frame-i
    coordinates to frame-(i+1) ones; the heading T_ji = sign * (sin a cos b, sin b, cos a cos b)."""
    import cv2

    R_ji = cv2.Rodrigues(x[:3].reshape(3, 1))[0]
    a, b = x[3], x[4]
    T_ji = sign * np.array([np.sin(a) * np.cos(b), np.sin(b), np.cos(a) * np.cos(b)])
    return R_ji.T, -R_ji.T @ T_ji


def sampson_px(R, t, x0, x1, fx):
    """Sampson distances (..., M) in pixels of normalised homogeneous points x0, x1 (M, 3) under E = [t]x R,
    R (..., 3, 3) and t (..., 3) (a batch of motions broadcasts)."""
    E = _skew(t) @ R
    Ex0, Etx1 = x0 @ np.swapaxes(E, -1, -2), x1 @ E
    num = (x1 * Ex0).sum(-1)
    den = np.sqrt(Ex0[..., 0] ** 2 + Ex0[..., 1] ** 2 + Etx1[..., 0] ** 2 + Etx1[..., 1] ** 2) + 1e-15
    return fx * num / den


def _essential_and_derivatives(x: np.ndarray, sign: float, derivatives: bool = True):
    """`_motion`'s 5 parameters (5,) -> its essential matrix E = [t]x R = -R_ji^T [T_ji]x (3, 3) and dE/dx (5, 3, 3):
    the rotation's part from cv2.Rodrigues' own Jacobian, the heading's from dT/da and dT/db; E alone without
    ``derivatives``."""
    import cv2

    R_ji, dR = cv2.Rodrigues(x[:3].reshape(3, 1))  # dR (3, 9): d vec(R_ji) / d rvec, row-major
    a, b = x[3], x[4]
    T = sign * np.array([np.sin(a) * np.cos(b), np.sin(b), np.cos(a) * np.cos(b)])
    S = _skew(T)
    if not derivatives:
        return -R_ji.T @ S
    dT_da = sign * np.array([np.cos(a) * np.cos(b), 0.0, -np.sin(a) * np.cos(b)])
    dT_db = sign * np.array([-np.sin(a) * np.sin(b), np.cos(b), -np.cos(a) * np.sin(b)])
    dE = np.empty((5, 3, 3))
    dE[:3] = -np.swapaxes(dR.reshape(3, 3, 3), -1, -2) @ S
    dE[3], dE[4] = -R_ji.T @ _skew(dT_da), -R_ji.T @ _skew(dT_db)
    return -R_ji.T @ S, dE


class SampsonTerms:
    """`sampson_px` of fixed tracks x0, x1 (M, 3) (normalised homogeneous) under essential matrices that vary, with
    their derivatives. The Sampson error's numerator x1^T E x0 and the four entries of its denominator ((E x0)_0,
    (E x0)_1, (E^T x1)_0, (E^T x1)_1) are linear in vec(E): one (5M, 9) matrix, made once, maps E and its
    derivatives to all of them in one product (a refinement evaluates them dozens of times per pair)."""

    def __init__(self, x0: np.ndarray, x1: np.ndarray, fx: float):
        x0, x1 = np.asarray(x0, dtype=np.float64), np.asarray(x1, dtype=np.float64)
        if x0.shape != x1.shape or x0.ndim != 2 or x0.shape[1] != 3:
            raise ValueError(f"SampsonTerms: expected two (M, 3) point sets, got {x0.shape} and {x1.shape}")
        M = len(x0)
        Q = np.zeros((M, 5, 3, 3))
        Q[:, 0] = x1[:, :, None] * x0[:, None, :]  # n = sum_ij x1_i E_ij x0_j
        Q[:, 1, 0, :], Q[:, 2, 1, :] = x0, x0  # (E x0)_0, (E x0)_1
        Q[:, 3, :, 0], Q[:, 4, :, 1] = x1, x1  # (E^T x1)_0, (E^T x1)_1
        self.Q, self.M, self.fx = Q.reshape(5 * M, 9), M, float(fx)

    def residuals(self, E: np.ndarray) -> np.ndarray:
        """E (3, 3) -> Sampson distances (M,) in pixels."""
        v = (self.Q @ E.reshape(9)).reshape(self.M, 5)
        d = np.sqrt((v[:, 1:] ** 2).sum(1)) + 1e-15
        return self.fx * v[:, 0] / d

    def residuals_and_jacobian(self, E: np.ndarray, dE: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """E (3, 3) and dE/dx (P, 3, 3) -> (r (M,), dr/dx (M, P)): r = fx n / d, dr = fx (dn / d - n dd / d^2), with
        dd = (v . dv) / d over the denominator's four entries v."""
        V = (self.Q @ np.concatenate([E.reshape(1, 9), dE.reshape(-1, 9)]).T).reshape(self.M, 5, -1)
        v, dv = V[:, :, 0], V[:, :, 1:]
        d = np.sqrt((v[:, 1:] ** 2).sum(1)) + 1e-15
        n = v[:, 0]
        dd = np.einsum("mk,mkp->mp", v[:, 1:], dv[:, 1:]) / d[:, None]
        return self.fx * n / d, self.fx * (dv[:, 0] / d[:, None] - (n / d ** 2)[:, None] * dd)


def forward_cost(terms: SampsonTerms, sign: float, huber_px: float, w_prior: float, centre: np.ndarray,
                 coupling: float = 0.0, prior_yaw: float = 0.0):
    """`refine_forward`'s least squares over `_motion`'s 5 parameters x: (residuals(x) -> (M + 2,), jacobian(x) ->
    (M + 2, 5), prior_centre(x) -> (2,)). The residuals are the Huber-weighted Sampson errors of ``terms`` and the
    two heading angles' deviations from the prior's centre, ``centre`` (2,) moved by ``coupling`` times the yaw
    x[1] less ``prior_yaw``, times ``w_prior``; the Jacobian is analytic (one pass where forward differences took
    five residual evaluations)."""

    def prior_centre(x):
        return centre + np.array([coupling * (x[1] - prior_yaw), 0.0])

    def residuals(x):
        r = terms.residuals(_essential_and_derivatives(x, sign, derivatives=False))
        return np.concatenate([r * huber_weights(r, huber_px), w_prior * (x[3:5] - prior_centre(x))])

    prior_rows = np.zeros((2, 5))
    prior_rows[0, 3] = prior_rows[1, 4] = w_prior
    prior_rows[0, 1] = -w_prior * coupling

    def jacobian(x):
        r, dr_dx = terms.residuals_and_jacobian(*_essential_and_derivatives(x, sign))
        return np.vstack([huber_slope(r, huber_px)[:, None] * dr_dx, prior_rows])

    return residuals, jacobian, prior_centre


def refine_forward(p0, p1, K, R, t, huber_px: float, prior_deg: float, prior_heading=(0.0, 0.0), iters: int = 20,
                   coupling: float = 0.0, prior_yaw: float = 0.0):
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
    prior's heading; the lower total cost wins.

    ``coupling`` k moves the sideways angle's centre with the yaw: a_centre = a_prev + k (yaw - ``prior_yaw``), the
    previous step's yaw (the y entry of its rotation vector, radians). A car's camera, ahead of the rear axle, swings
    sideways as the car yaws, so in a turn's onset and end the heading changes with the yaw, not as it did a step
    before (k = 0: the centre stays the previous step's heading). The swing's share grows as the car slows (about
    1/2 + L/d for a lever L and a step d), so one k is a compromise. Reversing, the swing turns the other way; a step
    read backwards is coupled all the same (the tracker's rare backward readings are mostly wrong, so they get no
    special case)."""
    import cv2

    Ki = np.linalg.inv(K)
    x0 = np.c_[p0, np.ones(len(p0))] @ Ki.T
    x1 = np.c_[p1, np.ones(len(p1))] @ Ki.T
    T_ji = -R.T @ t.ravel()
    sign = 1.0 if T_ji[2] >= 0 else -1.0
    w_prior = 1.0 / np.radians(prior_deg)
    centre = np.asarray(prior_heading, dtype=np.float64)

    residuals, jacobian, prior_centre = forward_cost(SampsonTerms(x0, x1, K[0, 0]), sign, huber_px, w_prior, centre,
                                                    coupling, prior_yaw)
    rvec = cv2.Rodrigues(R.T)[0].ravel()
    starts = [np.r_[rvec, heading_angles(T_ji)], np.r_[rvec, prior_centre(np.r_[rvec, 0.0, 0.0])]]
    # xtol 1e-7 rad (6e-6 deg) lies far below what ~0.15 px tracks resolve: a third fewer evaluations than 1e-9,
    # the same steps within 1e-8 (299 pairs of validation window 41)
    x, _ = min((levenberg_marquardt(residuals, x, iters, jacobian, xtol=1e-7) for x in starts), key=lambda xc: xc[1])
    R2, t2 = _motion(x, sign)
    return R2, t2.reshape(3, 1)


def heading_angles(T_ji: np.ndarray) -> tuple[float, float]:
    """Unit heading (3,) -> its angles to the optical axis (towards x, towards y), radians."""
    sign = 1.0 if T_ji[2] >= 0 else -1.0
    h = sign * T_ji / max(np.linalg.norm(T_ji), 1e-12)
    return float(np.arctan2(h[0], h[2])), float(np.arcsin(np.clip(h[1], -1, 1)))


def yaw_angle(R_ji: np.ndarray) -> float:
    """A step's rotation R_ji (3, 3) -> the y entry of its rotation vector (radians): the yaw `refine_forward`'s
    parameters hold."""
    import cv2

    return float(cv2.Rodrigues(np.asarray(R_ji, dtype=np.float64))[0][1, 0])


def two_view(p0: np.ndarray, p1: np.ndarray, K: np.ndarray, conf: ClassicalVOConfig, prior_heading=(0.0, 0.0),
             prior_yaw: float = 0.0) -> Step | None:
    """Tracks of frame i (p0) and i+1 (p1), (M, 2) px, intrinsics K (3, 3) -> Step, or None if it failed.
    ``prior_heading``: the previous step's `heading_angles` (the forward prior's centre); ``prior_yaw``: its
    `yaw_angle` (for ``conf.heading_coupling``)."""
    import cv2

    if len(p0) < max(5, conf.min_inliers):
        return None
    if np.median(np.linalg.norm(p1 - p0, axis=1)) < conf.min_flow:
        return Step(np.eye(3), np.zeros(3), "static")
    method = getattr(cv2, RANSAC_METHODS[conf.ransac_method])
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
        R, t = refine_forward(p0[inl], p1[inl], K, R, t, conf.ransac_threshold, conf.forward_prior_deg, prior_heading,
                              coupling=conf.heading_coupling, prior_yaw=prior_yaw)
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
