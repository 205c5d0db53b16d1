"""Small robust least squares: Levenberg-Marquardt over a handful of parameters and IRLS-style Huber weights
(the two-view refinement and the joint PnP refinement share them)."""
from __future__ import annotations

import numpy as np


def levenberg_marquardt(residuals, x: np.ndarray, iters: int = 20, jacobian=None, xtol: float = 1e-9) -> tuple[np.ndarray, float]:
    """Minimise |residuals(x)|^2 from ``x`` (P,) by Levenberg-Marquardt; returns (x, cost). ``jacobian(x)``
    -> (M, P) if given, else forward differences (P more residual evaluations per step: small P only). Stops
    after ``iters`` steps, or once a step moves no parameter by more than ``xtol``."""
    lam = 1e-3
    r = residuals(x)
    cost = r @ r
    for _ in range(iters):
        if jacobian is not None:
            J = jacobian(x)
        else:
            J = np.empty((len(r), len(x)))
            for j in range(len(x)):
                dx = np.zeros(len(x))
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
        if np.abs(step).max() < xtol:
            break
    return x, cost


def huber_weights(r: np.ndarray, k: float) -> np.ndarray:
    """IRLS-style Huber weights of residuals r: 1 within k, sqrt(k / |r|) beyond (the weighted square grows linearly)."""
    a = np.abs(r)
    return np.where(a <= k, 1.0, np.sqrt(k / np.maximum(a, 1e-12)))


def huber_slope(r: np.ndarray, k: float) -> np.ndarray:
    """d(r * huber_weights(r, k)) / dr: 1 within k, sqrt(k / |r|) / 2 beyond (the robust residual sign(r) sqrt(k |r|))."""
    a = np.abs(r)
    return np.where(a <= k, 1.0, 0.5 * np.sqrt(k / np.maximum(a, 1e-12)))
