"""The KITTI odometry devkit (``evaluate_odometry.cpp``), vectorised in numpy, plus ATE and RPE.

Devkit algorithm, reproduced step by step (``calcSequenceErrors`` and helpers):

- ``trajectoryDistances``: cumulative ground-truth path length. Each step's dx, dy, dz are differences
  of the double poses stored in ``float``; squares, sum, sqrt and running sum are ``float`` too. Here:
  a float32 ``np.cumsum``, which adds sequentially in float32 exactly like the C++ loop.
- Sub-sequences start every ``STEP_SIZE`` = 10 frames and have the lengths ``LENGTHS`` = 100..800 m.
- ``lastFrameFromSegmentLength``: the first frame ``i >= first`` with ``dist[i] > dist[first] + len``
  (float32 comparison); the sub-sequence is skipped when there is none. Distances never decrease, so
  this is ``searchsorted(dist, dist[first] + len, side="right")``.
- ``pose_error = inv(delta_result) @ delta_gt`` with ``delta = inv(P[first]) @ P[last]``.
- rotation error: ``acos(max(min(d, 1), -1))`` with ``d = 0.5*(a+b+c-1.0)`` where ``a, b, c`` are the
  float diagonal of the error rotation (``a+b+c`` in float, the rest in double, ``d`` stored as float);
  translation error: float norm of the error translation; both divided by the length (float32).
- ``speed = len / (0.1 * (last - first + 1))`` in m/s (KITTI runs at 10 Hz).
- A result with a different number of poses than the ground truth is refused (devkit: "Couldn't read
  (all) poses").
- Averages (``saveStats``): sums of the float errors over all sub-sequences of all sequences, in float,
  divided by their count. So the mean over several sequences is pooled: a long sequence weighs more.

Units: `SegmentErrors` keeps the devkit's units (t_err in m/m, r_err in rad/m); `SequenceResult`
reports t_err in %, r_err in deg/m and deg/100m.

Beyond the devkit:
- `ate`: absolute trajectory error, RMSE of the camera positions after Umeyama alignment of the result
  onto the ground truth, ``align="se3"`` (rotation + translation) or ``"sim3"`` (also scale, for
  methods without metric scale).
- `rpe`: frame-to-frame relative pose error, ``E_i = inv(inv(G_i) G_i+1) inv(P_i) P_i+1``; RMSE of
  ``|t(E_i)|`` in metres and of the rotation angle of ``E_i`` in degrees (evo's ``evo_rpe`` with
  ``--delta 1 --delta_unit f``, RMSE statistic).
- `pooled_mean_std`: the tables' avg/std over sequences: avg = mean weighted by the sub-sequence
  counts (equal to the devkit's pooled mean), std = sqrt(sum_k n_k (e_k - avg)^2 / sum_k n_k).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from advo.depth.errors import InputError

LENGTHS = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)
STEP_SIZE = 10
FRAME_RATE_HZ = 10.0
# devkit plots: average over sub-sequences with |len - L| < 1 m, and |speed - s| < 2 m/s for
# s = 2, 4, ..., 24 m/s; a bin needs at least 3 sub-sequences.
SPEED_BINS = tuple(float(s) for s in range(2, 25, 2))

__all__ = [
    "LENGTHS", "STEP_SIZE", "SPEED_BINS", "SegmentErrors", "SequenceResult",
    "trajectory_distances", "last_frames", "sequence_errors", "mean_errors", "concat_errors",
    "umeyama", "ate", "rpe", "evaluate_sequence", "pooled_mean_std", "summarize",
    "errors_by_length", "errors_by_speed",
]


def _as_poses(poses: np.ndarray, name: str) -> np.ndarray:
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] not in ((4, 4), (3, 4)):
        raise ValueError(f"{name} must be (N,4,4) or (N,3,4), got {poses.shape}")
    if poses.shape[1] == 3:
        full = np.zeros((poses.shape[0], 4, 4))
        full[:, :3] = poses
        full[:, 3, 3] = 1.0
        poses = full
    return poses


@dataclass(frozen=True)
class SegmentErrors:
    """Errors of every evaluated sub-sequence, in the devkit's order and units (all (M,)).

    ``first_frame`` int64, ``last_frame`` int64, ``r_err`` rad/m, ``t_err`` m/m, ``length`` m,
    ``speed`` m/s; the float fields are float32 like the devkit's ``errors`` struct.
    """

    first_frame: np.ndarray
    last_frame: np.ndarray
    r_err: np.ndarray
    t_err: np.ndarray
    length: np.ndarray
    speed: np.ndarray

    def __len__(self) -> int:
        return int(self.first_frame.shape[0])


def trajectory_distances(poses: np.ndarray) -> np.ndarray:
    """Cumulative path length of (N,4,4) poses -> (N,) float32, ``dist[0] = 0`` (devkit float arithmetic)."""
    poses = _as_poses(poses, "poses")
    t = poses[:, :3, 3]
    d = (t[:-1] - t[1:]).astype(np.float32)  # float dx = P1 - P2 (double difference, stored as float)
    step = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2])
    dist = np.empty(poses.shape[0], dtype=np.float32)
    dist[0] = 0.0
    np.cumsum(step, dtype=np.float32, out=dist[1:])  # sequential float32 sum, like dist[i-1] + sqrt(...)
    return dist


def last_frames(dist: np.ndarray, first: np.ndarray, length: np.ndarray) -> np.ndarray:
    """``lastFrameFromSegmentLength`` for arrays of first frames and lengths (same shape) -> int64, -1 = none."""
    dist = np.asarray(dist, dtype=np.float32)
    threshold = dist[first] + np.asarray(length, dtype=np.float32)  # float + float, as in C++
    last = np.searchsorted(dist, threshold, side="right").astype(np.int64)
    last[last >= dist.shape[0]] = -1
    return last


def sequence_errors(poses_gt: np.ndarray, poses_result: np.ndarray,
                    lengths: tuple[float, ...] = LENGTHS, step_size: int = STEP_SIZE) -> SegmentErrors:
    """``calcSequenceErrors``: errors of all sub-sequences of one sequence.

    ``poses_gt``, ``poses_result``: (N,4,4) or (N,3,4) ``T_w_cam0`` of the same N frames.
    Raises `InputError` when the counts differ (the devkit refuses such a result).
    """
    gt = _as_poses(poses_gt, "poses_gt")
    res = _as_poses(poses_result, "poses_result")
    if gt.shape[0] == 0:
        raise InputError("ground truth has no poses")
    if res.shape[0] != gt.shape[0]:
        raise InputError(f"result has {res.shape[0]} poses, ground truth {gt.shape[0]}: lengths must agree")
    dist = trajectory_distances(gt)
    starts = np.arange(0, gt.shape[0], step_size, dtype=np.int64)
    lens = np.asarray(lengths, dtype=np.float32)
    first = np.repeat(starts, lens.shape[0])  # devkit order: for first_frame, for length
    length = np.tile(lens, starts.shape[0])
    last = last_frames(dist, first, length)
    keep = last >= 0
    first, last, length = first[keep], last[keep], length[keep]

    # general 4x4 inverses like the devkit's Matrix::inv, one per start frame
    k = first // step_size
    delta_gt = np.linalg.inv(gt[starts])[k] @ gt[last]
    delta_res = np.linalg.inv(res[starts])[k] @ res[last]
    err = np.linalg.inv(delta_res) @ delta_gt

    diag = err[:, [0, 1, 2], [0, 1, 2]].astype(np.float32)
    abc = (diag[:, 0] + diag[:, 1]) + diag[:, 2]  # float a+b+c
    d = (0.5 * (abc.astype(np.float64) - 1.0)).astype(np.float32)  # double 0.5*(... - 1.0) -> float d
    # acos of the float d, evaluated in double and rounded once: the correctly rounded acosf
    r = np.arccos(np.clip(d, np.float32(-1.0), np.float32(1.0)).astype(np.float64)).astype(np.float32)
    tv = err[:, :3, 3].astype(np.float32)
    t = np.sqrt(tv[:, 0] * tv[:, 0] + tv[:, 1] * tv[:, 1] + tv[:, 2] * tv[:, 2])
    num_frames = (last - first + 1).astype(np.float32)
    speed = (length.astype(np.float64) / (0.1 * num_frames.astype(np.float64))).astype(np.float32)
    return SegmentErrors(first_frame=first, last_frame=last, r_err=(r / length).astype(np.float32),
                         t_err=(t / length).astype(np.float32), length=length, speed=speed)


def concat_errors(parts: list[SegmentErrors]) -> SegmentErrors:
    """Sub-sequences of several sequences, in order (for the pooled average)."""
    if not parts:
        raise ValueError("no sequences")
    return SegmentErrors(*(np.concatenate([getattr(p, f) for p in parts]) for f in
                           ("first_frame", "last_frame", "r_err", "t_err", "length", "speed")))


def _float_sum(x: np.ndarray) -> np.float32:
    """Sequential float32 sum (the devkit's ``float t_err = 0; t_err += ...``)."""
    return np.cumsum(x, dtype=np.float32)[-1]


def mean_errors(seg: SegmentErrors) -> tuple[float, float]:
    """``saveStats``: (mean t_err [m/m], mean r_err [rad/m]) over the sub-sequences; NaN when none."""
    n = len(seg)
    if n == 0:
        return float("nan"), float("nan")
    num = np.float32(n)
    return float(_float_sum(seg.t_err) / num), float(_float_sum(seg.r_err) / num)


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = False) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares ``dst ~ s R src + t`` (Umeyama 1991) for (N,3) point sets -> (R (3,3), t (3,), s)."""
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3 or src.shape[0] < 1:
        raise ValueError(f"umeyama needs two (N,3) arrays of the same shape, got {src.shape} and {dst.shape}")
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    cov = xd.T @ xs / src.shape[0]
    U, D, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0
    R = U @ S @ Vt
    var_s = (xs * xs).sum() / src.shape[0]
    s = float(np.trace(np.diag(D) @ S) / var_s) if with_scale and var_s > 0 else 1.0
    t = mu_d - s * R @ mu_s
    return R, t, s


def ate(poses_gt: np.ndarray, poses_result: np.ndarray, align: str = "se3") -> float:
    """Absolute trajectory error [m]: RMSE of positions after aligning the result (``"se3"``/``"sim3"``)."""
    if align not in ("se3", "sim3"):
        raise ValueError(f"align must be 'se3' or 'sim3', got {align!r}")
    gt = _as_poses(poses_gt, "poses_gt")[:, :3, 3]
    res = _as_poses(poses_result, "poses_result")[:, :3, 3]
    if gt.shape != res.shape:
        raise InputError(f"result has {res.shape[0]} poses, ground truth {gt.shape[0]}: lengths must agree")
    R, t, s = umeyama(res, gt, with_scale=align == "sim3")
    diff = gt - (s * res @ R.T + t)
    return float(np.sqrt((diff * diff).sum(axis=1).mean()))


def _se3_inv(T: np.ndarray) -> np.ndarray:
    out = np.zeros_like(T)
    Rt = np.swapaxes(T[:, :3, :3], 1, 2)
    out[:, :3, :3] = Rt
    out[:, :3, 3] = -(Rt @ T[:, :3, 3:4])[..., 0]
    out[:, 3, 3] = 1.0
    return out


def rpe(poses_gt: np.ndarray, poses_result: np.ndarray, delta: int = 1) -> tuple[float, float]:
    """Relative pose error over ``delta`` frames -> (translation RMSE [m], rotation RMSE [deg])."""
    gt = _as_poses(poses_gt, "poses_gt")
    res = _as_poses(poses_result, "poses_result")
    if gt.shape != res.shape:
        raise InputError(f"result has {res.shape[0]} poses, ground truth {gt.shape[0]}: lengths must agree")
    if gt.shape[0] <= delta:
        return float("nan"), float("nan")
    rel_gt = _se3_inv(gt[:-delta]) @ gt[delta:]
    rel_res = _se3_inv(res[:-delta]) @ res[delta:]
    E = _se3_inv(rel_gt) @ rel_res
    t = np.linalg.norm(E[:, :3, 3], axis=1)
    c = np.clip((np.trace(E[:, :3, :3], axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    ang = np.degrees(np.arccos(c))
    return float(np.sqrt((t * t).mean())), float(np.sqrt((ang * ang).mean()))


@dataclass(frozen=True)
class SequenceResult:
    """Metrics of one sequence (``errors`` holds the per-sub-sequence devkit errors)."""

    frames: int
    segments: int
    t_err_pct: float
    r_err_deg_per_m: float
    r_err_deg_per_100m: float
    ate_m: float
    rpe_t_m: float
    rpe_r_deg: float
    errors: SegmentErrors = field(repr=False)

    def metrics(self) -> dict[str, float | int]:
        """The JSON fields of ``advo eval --json``."""
        return {"segments": self.segments, "t_err_pct": self.t_err_pct,
                "r_err_deg_per_m": self.r_err_deg_per_m, "r_err_deg_per_100m": self.r_err_deg_per_100m,
                "ate_m": self.ate_m, "rpe_t_m": self.rpe_t_m, "rpe_r_deg": self.rpe_r_deg}


def evaluate_sequence(poses_gt: np.ndarray, poses_result: np.ndarray, align: str = "se3") -> SequenceResult:
    """Devkit errors, ATE (with ``align``) and frame-to-frame RPE of one sequence."""
    seg = sequence_errors(poses_gt, poses_result)
    t, r = mean_errors(seg)
    r_deg = float(np.degrees(r))
    rpe_t, rpe_r = rpe(poses_gt, poses_result)
    return SequenceResult(frames=int(np.asarray(poses_gt).shape[0]), segments=len(seg), t_err_pct=100.0 * t,
                          r_err_deg_per_m=r_deg, r_err_deg_per_100m=100.0 * r_deg,
                          ate_m=ate(poses_gt, poses_result, align), rpe_t_m=rpe_t, rpe_r_deg=rpe_r, errors=seg)


def pooled_mean_std(values, counts, mean: float | None = None) -> tuple[float, float]:
    """Mean and spread of per-sequence values weighted by their sub-sequence counts (population form).

    ``avg = sum n_k v_k / sum n_k``, ``std = sqrt(sum n_k (v_k - avg)^2 / sum n_k)``; pass ``mean`` to
    take the spread around a given mean (the devkit's pooled one, equal up to float32 rounding).
    """
    v = np.asarray(values, dtype=np.float64)
    n = np.asarray(counts, dtype=np.float64)
    if v.shape != n.shape or v.ndim != 1 or v.size == 0:
        raise ValueError(f"values and counts must be equal-length 1-D, got {v.shape} and {n.shape}")
    keep = n > 0  # a sequence without sub-sequences (shorter than 100 m) has no error to weigh
    v, n = v[keep], n[keep]
    if n.size == 0:
        return float("nan"), float("nan")
    avg = float((n * v).sum() / n.sum()) if mean is None else float(mean)
    std = float(np.sqrt((n * (v - avg) ** 2).sum() / n.sum()))
    return avg, std


def summarize(results: list[SequenceResult]) -> dict[str, dict[str, float]]:
    """avg (devkit pooled mean over all sub-sequences) and std (count-weighted spread) of several sequences.

    Returns ``{"avg": {"t_err_pct", "r_err_deg_per_m"}, "std": {"t_err_pct", "r_err_deg_per_m"}}``.
    """
    t, r = mean_errors(concat_errors([x.errors for x in results]))
    avg_t, avg_r = 100.0 * t, float(np.degrees(r))
    counts = [x.segments for x in results]
    _, t_std = pooled_mean_std([x.t_err_pct for x in results], counts, mean=avg_t)
    _, r_std = pooled_mean_std([x.r_err_deg_per_m for x in results], counts, mean=avg_r)
    return {"avg": {"t_err_pct": avg_t, "r_err_deg_per_m": avg_r},
            "std": {"t_err_pct": t_std, "r_err_deg_per_m": r_std}}


def _binned(keys: np.ndarray, centres: tuple[float, ...], half_width: float, seg: SegmentErrors):
    c = np.asarray(centres, dtype=np.float64)[:, None]
    inside = np.abs(keys.astype(np.float64)[None, :] - c) < half_width  # (B, M)
    num = inside.sum(axis=1)
    ok = num > 2.5  # the devkit requires at least 3 values
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (inside * seg.t_err[None, :].astype(np.float64)).sum(axis=1) / num
        r = (inside * seg.r_err[None, :].astype(np.float64)).sum(axis=1) / num
    return c[ok, 0], t[ok], r[ok]


def errors_by_length(seg: SegmentErrors) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Devkit ``*_tl``/``*_rl`` plot data: (lengths [m], mean t_err [m/m], mean r_err [rad/m])."""
    return _binned(seg.length, LENGTHS, 1.0, seg)


def errors_by_speed(seg: SegmentErrors) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Devkit ``*_ts``/``*_rs`` plot data: (speeds [m/s], mean t_err [m/m], mean r_err [rad/m])."""
    return _binned(seg.speed, SPEED_BINS, 2.0, seg)
