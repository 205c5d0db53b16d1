"""The pure combine of the classical fallback: AD-VO's relative motions with the classical tracker's.

Arrays in, motions and counts out; nothing here tracks, reads depth or chains poses (`advo.pipeline.classical.fallback`
does). A pair the tracker read (status "ok") takes the classical rotation whole where the gate opens
(`fallback_mask`), else AD-VO's rotation moved ``blend`` of the way toward it (`blend_rotations`); its step keeps
AD-VO's direction of travel, its length moved ``length_blend`` of the way toward the metric one where there is one
(`blend_lengths`), and its direction is the tracker's where AD-VO's lies more than ``max_direction_deg`` from it
(`redirect_steps`). Every other pair keeps AD-VO's motion. With the road's scale the combined steps then take the
road's directions where it read the pair (`redirect_steps` onto them) and its lengths where it gives one
(`onto_road`), and elsewhere the scale of a running median of the two (`road_calibration`).
"""
from __future__ import annotations

import cv2
import numpy as np

from advo.pipeline.classical.fallback_config import RotationFallbackConfig
from advo.vo.geometry import matrix_to_euler

STATUSES = ("ok", "failed", "static", "untracked")  # what the tracker made of a pair ("untracked": outside its spans)


def fallback_mask(facing_m: np.ndarray, classical: np.ndarray, conf: RotationFallbackConfig) -> np.ndarray:
    """facing_m (N,) facing depth of every frame (metres), classical (N-1, 4, 4) classical motions -> (N-1,) bool:
    the pairs (t-1, t) whose frame t-1 faces a surface nearer than ``conf.near_m`` and whose classical rotation
    turns at least ``conf.min_yaw_deg`` in yaw."""
    facing_m, classical = np.asarray(facing_m, dtype=np.float64), np.asarray(classical, dtype=np.float64)
    if facing_m.ndim != 1 or classical.shape != (len(facing_m) - 1, 4, 4):
        raise ValueError(f"fallback_mask: expected facing (N,) and motions (N-1, 4, 4), got {facing_m.shape} and {classical.shape}")
    yaw_deg = np.degrees(np.abs(matrix_to_euler(classical[:, :3, :3])[:, 1]))
    return (facing_m[:-1] < conf.near_m) & (yaw_deg >= conf.min_yaw_deg)


def blend_rotations(R_from: np.ndarray, R_to: np.ndarray, weight: float) -> np.ndarray:
    """Rotations (N, 3, 3) moved ``weight`` of the way along the geodesic to R_to (N, 3, 3):
    R_from @ exp(weight * log(R_from^T R_to)); 0 gives R_from, 1 R_to, 0.5 the midpoint."""
    R_from, R_to = np.asarray(R_from, dtype=np.float64), np.asarray(R_to, dtype=np.float64)
    if R_from.shape != R_to.shape or R_from.shape[1:] != (3, 3):
        raise ValueError(f"blend_rotations: expected two (N, 3, 3) stacks, got {R_from.shape} and {R_to.shape}")
    out = np.empty_like(R_from)
    for k, (A, B) in enumerate(zip(R_from, R_to)):
        log_AB = cv2.Rodrigues(A.T @ B)[0]
        out[k] = A @ cv2.Rodrigues(weight * log_AB)[0]
    return out


def blend_lengths(steps: np.ndarray, lengths: np.ndarray, weight: float) -> np.ndarray:
    """Steps (N, 3) with their lengths moved ``weight`` of the way toward ``lengths`` (N,), their directions kept;
    a step whose length is NaN there, or which does not move, is kept as it is."""
    steps, lengths = np.asarray(steps, dtype=np.float64), np.asarray(lengths, dtype=np.float64)
    if steps.ndim != 2 or steps.shape[1] != 3 or lengths.shape != (len(steps),):
        raise ValueError(f"blend_lengths: expected (N, 3) steps and (N,) lengths, got {steps.shape} and {lengths.shape}")
    own = np.linalg.norm(steps, axis=1)
    use = np.isfinite(lengths) & (own > 1e-12)
    out = steps.copy()
    out[use] *= ((1.0 - weight) + weight * (lengths[use] / own[use]))[:, None]
    return out


def redirect_steps(steps: np.ndarray, directions: np.ndarray, max_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Steps (N, 3) whose direction lies more than ``max_deg`` from ``directions`` (N, 3) (NaN rows: none) turned onto
    them, their lengths kept; and the (N,) mask of those turned. A step that does not move is kept."""
    steps, directions = np.asarray(steps, dtype=np.float64), np.asarray(directions, dtype=np.float64)
    if steps.ndim != 2 or steps.shape[1] != 3 or directions.shape != steps.shape:
        raise ValueError(f"redirect_steps: expected two (N, 3) arrays, got {steps.shape} and {directions.shape}")
    own, ref = np.linalg.norm(steps, axis=1), np.linalg.norm(directions, axis=1)
    use = (own > 1e-12) & np.isfinite(ref) & (ref > 1e-12)
    cos = np.full(len(steps), 1.0)
    cos[use] = np.einsum("ij,ij->i", steps[use], directions[use]) / (own[use] * ref[use])
    turn = use & (cos < np.cos(np.radians(max_deg)))
    out = steps.copy()
    out[turn] = directions[turn] * (own[turn] / ref[turn])[:, None]
    return out, turn


def road_calibration(own: np.ndarray, road: np.ndarray, window: int, min_pairs: int) -> np.ndarray:
    """Scale factors (N,) that carry the step lengths ``own`` (N,) onto the road's ``road`` (N,) (NaN: the road was not
    seen): each the median of road / own over the pairs within ``window`` // 2 of it that have both; the drive's
    median where fewer than ``min_pairs`` lie that near; 1 everywhere where the drive has fewer. A net's scale
    error changes with the scene, slowly, while the road's single-pair noise does not: the factors move the
    trajectory's scale onto the road and keep its own step-to-step shape."""
    own, road = np.asarray(own, dtype=np.float64), np.asarray(road, dtype=np.float64)
    if own.ndim != 1 or road.shape != own.shape or window < 1 or min_pairs < 1:
        raise ValueError(f"road_calibration: expected two (N,) arrays, window and min_pairs >= 1, got {own.shape}, "
                         f"{road.shape}, {window}, {min_pairs}")
    both = np.flatnonzero(np.isfinite(own) & np.isfinite(road) & (own > 1e-12) & (road > 0))
    if len(both) < min_pairs:
        return np.ones(len(own))
    ratio = road[both] / own[both]
    whole = float(np.median(ratio))
    out = np.empty(len(own))
    for k in range(len(own)):
        near = np.abs(both - k) <= window // 2
        out[k] = np.median(ratio[near]) if near.sum() >= min_pairs else whole
    return out


def onto_road(own: np.ndarray, road: np.ndarray, calibration: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Factors (N,) that carry the step lengths ``own`` (N,) onto the road's ``road`` (N,) wherever the road gives one
    (road / own there: the pair takes the road's length) and by ``calibration`` (N,) elsewhere (`road_calibration`:
    the net's slowly changing scale error, where the road is not seen), and the (N,) mask of the pairs that took the
    road's length. A standing step (own 0) keeps factor 1."""
    own, road, calibration = (np.asarray(a, dtype=np.float64) for a in (own, road, calibration))
    if own.ndim != 1 or road.shape != own.shape or calibration.shape != own.shape:
        raise ValueError(f"onto_road: expected three (N,) arrays, got {own.shape}, {road.shape} and {calibration.shape}")
    moving = own > 1e-12
    use = moving & np.isfinite(road) & (road > 0)
    return np.where(use, road / np.where(use, own, 1.0), np.where(moving, calibration, 1.0)), use


def combine_motions(advo: np.ndarray, classical: np.ndarray, status: np.ndarray, lengths: np.ndarray,
                    facing_m: np.ndarray, conf: RotationFallbackConfig) -> tuple[np.ndarray, dict[str, int]]:
    """AD-VO's relative motions with the tracker's.

    advo (N-1, 4, 4): AD-VO's motion of each pair (t-1, t); classical (N-1, 4, 4): the tracker's (only those with
    status "ok" are read); status (N-1,) of `STATUSES`; lengths (N-1,): the metric step length of each pair (NaN:
    none); facing_m (N,): the facing depth of every frame. Returns the combined motions (N-1, 4, 4) and the counts
    ``rotation_fallback_pairs`` (classical rotation whole), ``rotation_blended_pairs``, ``redirected_pairs`` (the
    tracker's direction of travel), ``length_blended_pairs``,
    ``tracked_pairs``, ``tracker_failed_pairs``, ``tracker_static_pairs`` (standing still: nothing to read).
    """
    advo, classical = np.asarray(advo, dtype=np.float64), np.asarray(classical, dtype=np.float64)
    status, lengths = np.asarray(status), np.asarray(lengths, dtype=np.float64)
    n = len(advo)
    if advo.shape != (n, 4, 4) or classical.shape != (n, 4, 4) or status.shape != (n,) or lengths.shape != (n,):
        raise ValueError(f"combine_motions: expected (N-1, 4, 4) motions twice and (N-1,) status and lengths, got "
                         f"{advo.shape}, {classical.shape}, {status.shape} and {lengths.shape}")
    if not np.isin(status, STATUSES).all():
        raise ValueError(f"combine_motions: status must be one of {STATUSES}, got {sorted(set(status.tolist()) - set(STATUSES))}")
    read = status == "ok"
    classical = np.where(read[:, None, None], classical, np.eye(4))  # an unread pair's motion is never used
    gated = fallback_mask(facing_m, classical, conf) & read
    blended = read & ~gated if conf.blend > 0 else np.zeros(n, bool)
    own_length = np.linalg.norm(advo[:, :3, 3], axis=1)
    # a standing step has no direction to keep (blend_lengths leaves it): not counted
    relength = read & np.isfinite(lengths) & (own_length > 1e-12) if conf.length_blend > 0 else np.zeros(n, bool)
    R = np.where(gated[:, None, None], classical[:, :3, :3], advo[:, :3, :3])
    if blended.any():
        R[blended] = blend_rotations(advo[blended, :3, :3], classical[blended, :3, :3], conf.blend)
    t, redirected = redirect_steps(advo[:, :3, 3], np.where(read[:, None], classical[:, :3, 3], np.nan), conf.max_direction_deg)
    if relength.any():
        t = blend_lengths(t, np.where(relength, lengths, np.nan), conf.length_blend)
    out = np.tile(np.eye(4), (n, 1, 1))
    out[:, :3, :3], out[:, :3, 3] = R, t
    counts = {"rotation_fallback_pairs": int(gated.sum()), "rotation_blended_pairs": int(blended.sum()),
              "redirected_pairs": int(redirected.sum()),
              "length_blended_pairs": int(relength.sum()), "tracked_pairs": int((status != "untracked").sum()),
              "tracker_failed_pairs": int((status == "failed").sum()), "tracker_static_pairs": int((status == "static").sum())}
    return out, counts
