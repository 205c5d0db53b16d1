"""Motion skill: does a learned VO net see motion, or does it output the training set's average motion?

The devkit's t_err / r_err say how far a trajectory drifts, not why. A frame-to-frame net that has not
learned to read motion from its inputs still scores a finite t_err by predicting roughly the mean
motion of its training pairs (about 1 m forward, no turn) for every pair. This module measures each
per-frame motion component against that constant predictor:

    skill = 1 - MSE(prediction) / MSE(constant reference)      (per component, over all pairs)

1 is perfect, 0 is no better than always predicting ``reference`` (the training mean), negative is
worse. For the heading (yaw, ``ry``) the reference is 0 when the training mean is used: the mean yaw
of a drive is close to 0. Correlation with the truth is reported too (nan when either side is constant).

    s = motion_skill(T_w_pred, T_w_gt, reference=mean_motion([T_w_train_a, T_w_train_b]))
    s["forward"]["skill"], s["yaw"]["skill"]
"""
from __future__ import annotations

import numpy as np

from advo.vo.geometry import pose_targets

# Components of a frame-to-frame motion (vo.geometry's Euler convention; camera x right, y down, z forward).
COMPONENTS = {"forward": ("trans", 2), "lateral": ("trans", 0), "yaw": ("euler", 1)}


def frame_motions(T_w_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 4, 4) poses -> (euler (N-1, 3) rad, translation (N-1, 3) m) of each frame relative to the previous.

    For a trajectory integrated from a net's outputs (paper Eq. 3) these are exactly the net's outputs.
    """
    T = np.asarray(T_w_cam, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4) or len(T) < 2:
        raise ValueError(f"frame_motions: expected (N >= 2, 4, 4) poses, got {T.shape}")
    return pose_targets(T[:-1], T[1:])


def mean_motion(trajectories) -> dict[str, np.ndarray]:
    """Mean frame-to-frame motion over several (N_k, 4, 4) trajectories: {"euler": (3,), "trans": (3,)}."""
    parts = [frame_motions(T) for T in trajectories]
    if not parts:
        raise ValueError("mean_motion: no trajectories")
    return {"euler": np.concatenate([e for e, _ in parts]).mean(0), "trans": np.concatenate([t for _, t in parts]).mean(0)}


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    if a.std() == 0 or b.std() == 0:
        return float("nan")
    return float(np.corrcoef(a, b)[0, 1])


def motion_skill(T_w_pred: np.ndarray, T_w_gt: np.ndarray, reference: dict[str, np.ndarray]) -> dict[str, dict[str, float]]:
    """Per component (forward, lateral translation in m; yaw in rad) of the frame-to-frame motions:
    {"rmse", "reference_rmse", "skill", "correlation", "mean_pred", "mean_gt"}; see the module docstring.

    T_w_pred, T_w_gt: (N, 4, 4) of one sequence; reference: `mean_motion` of the training trajectories.
    """
    if np.shape(T_w_pred) != np.shape(T_w_gt):
        raise ValueError(f"motion_skill: prediction {np.shape(T_w_pred)} and ground truth {np.shape(T_w_gt)} differ")
    pred = dict(zip(("euler", "trans"), frame_motions(T_w_pred)))
    gt = dict(zip(("euler", "trans"), frame_motions(T_w_gt)))
    out = {}
    for name, (kind, k) in COMPONENTS.items():
        p, g = pred[kind][:, k], gt[kind][:, k]
        ref = float(np.asarray(reference[kind], dtype=np.float64)[k])
        mse, ref_mse = float(np.mean((p - g) ** 2)), float(np.mean((ref - g) ** 2))
        out[name] = {"rmse": mse ** 0.5, "reference_rmse": ref_mse ** 0.5,
                     "skill": 1.0 - mse / ref_mse if ref_mse > 0 else float("nan"),
                     "correlation": _corr(p, g), "mean_pred": float(p.mean()), "mean_gt": float(g.mean())}
    return out


def pooled_skill(per_sequence: list[dict[str, dict[str, float]]], counts: list[int]) -> dict[str, float]:
    """Skill of each component over several sequences, their MSEs pooled by pair counts."""
    out = {}
    for name in COMPONENTS:
        mse = sum(s[name]["rmse"] ** 2 * n for s, n in zip(per_sequence, counts))
        ref = sum(s[name]["reference_rmse"] ** 2 * n for s, n in zip(per_sequence, counts))
        out[name] = 1.0 - mse / ref if ref > 0 else float("nan")
    return out


def masked_errors(pred_euler: np.ndarray, pred_trans: np.ndarray, gt_euler: np.ndarray, gt_trans: np.ndarray,
                  mask: np.ndarray) -> dict[str, float]:
    """Errors of the frame-to-frame motions where ``mask`` holds, e.g. only the frames of a sharp turn.

    pred_euler, pred_trans, gt_euler, gt_trans: (M, 3) (rad, m; `frame_motions` of several drives may be
    concatenated); mask: (M,) bool. Returns {"frames", "yaw_gain", "yaw_rmse_deg", "yaw_bias_deg",
    "forward_pred_m", "forward_gt_m", "forward_rmse_m"} (nan but "frames" when the mask selects nothing).
    yaw_gain is the least-squares slope of predicted on true yaw through 0: 1 reads turns at their size,
    below 1 under-reads them (what a net that regresses towards its zero-mean yaw prior does).
    """
    arrays = [np.asarray(a, dtype=np.float64) for a in (pred_euler, pred_trans, gt_euler, gt_trans)]
    mask = np.asarray(mask)
    m = len(mask)
    if mask.ndim != 1 or mask.dtype != bool or any(a.shape != (m, 3) for a in arrays):
        raise ValueError(f"masked_errors: expected four (M, 3) arrays and an (M,) bool mask, got "
                         f"{[a.shape for a in arrays]} and {mask.shape} {mask.dtype}")
    pe, pt, ge, gt = (a[mask] for a in arrays)
    n = int(mask.sum())
    if n == 0:
        nan = float("nan")
        return {"frames": 0, "yaw_gain": nan, "yaw_rmse_deg": nan, "yaw_bias_deg": nan,
                "forward_pred_m": nan, "forward_gt_m": nan, "forward_rmse_m": nan}
    (_, yaw_k), (_, fwd_k) = COMPONENTS["yaw"], COMPONENTS["forward"]
    yp, yg, fp, fg = pe[:, yaw_k], ge[:, yaw_k], pt[:, fwd_k], gt[:, fwd_k]
    denom = float(np.sum(yg ** 2))
    return {"frames": n, "yaw_gain": float(np.sum(yp * yg) / denom) if denom > 0 else float("nan"),
            "yaw_rmse_deg": float(np.degrees(np.sqrt(np.mean((yp - yg) ** 2)))),
            "yaw_bias_deg": float(np.degrees(np.mean(yp - yg))),
            "forward_pred_m": float(fp.mean()), "forward_gt_m": float(fg.mean()),
            "forward_rmse_m": float(np.sqrt(np.mean((fp - fg) ** 2)))}
