"""The classical rotation fallback of ``advo run --rotation-fallback classical``: two-view rotations where a
disparity-only net reads the least.

A net that sees only disparity has little to read while the camera turns in front of a near surface: a
frontal plane's disparity barely changes as it turns, and flat ground's not at all. Feature tracks on that
surface have the most parallax, and the essential matrix reads the turn well there. On the validation windows
of 00-07 the shipped AD-VO reads those frames at 0.72 of their yaw (rmse 1.02 deg/frame) and this module's
classical two-view estimate at 1.05 (rmse 0.17); elsewhere the classical rotation alone makes AD-VO's
trajectories worse (BENCHMARKS.md). So a pair (t-1, t) takes the classical rotation whole only when both hold:

- the surface camera ``cam`` faces at t-1 is nearer than ``near_m``: the median metric depth of the central
  half of its disparity map (`facing_depth`), and
- the classical estimate turns by at least ``min_yaw_deg`` in yaw.

Every pair outside those turns that the tracker reads takes AD-VO's rotation moved ``blend`` of the way (geodesic) toward the
classical one (`blend_rotations`; default 0.5). Two readings of one turn with partly independent errors,
averaged: on the validation and hard windows of 00-07 halfway lowered the mean t_err of each of six trained nets'
trajectories (BENCHMARKS.md, *Rotations blended*); 0 touches only the gated pairs. The blend was measured with
``source`` "essential";
with "pnp" or "joint" it moves toward their rotations, over the whole drive, unmeasured. ``blend_cap_deg`` leaves a
pair unblended where the two readings differ by more than that (off by default: measured no better).

The step length has two readings too: AD-VO's, and the metric length of the tracker's own step, the median
over its triangulated points of the run's cached depth against their depth at unit baseline
(`advo.pipeline.classical.scale.step_scale`, as ``advo baseline --scale disparity`` scales its steps). On the
validation windows of 00-07 the second errs by half as much (rmse 0.04-0.09 against 0.11-0.16 m/frame) and the
two errors hardly correlate, so every read pair's length is moved ``length_blend`` of the way toward it
(default 0.5; AD-VO's direction of travel kept, and AD-VO's length where too few points have depth; BENCHMARKS.md,
*Step lengths blended*). With "pnp" or "joint" the lengths move toward theirs, unmeasured. Either blend needs the
tracker over every frame (so does ``opposed``, below); with both at 0 and ``opposed`` off it runs only over the
spans that face a near surface.

The tracker's heading prior (`advo.pipeline.classical.two_view.refine_forward`) is coupled to the yaw
(``heading_coupling`` 1, as in `advo baseline`): a camera ahead of the rear axle swings sideways as the car yaws,
so a prior fixed at the previous step's heading over-reads turns through the rotation-translation ambiguity (3 % on
exact tracks of a validation window). Coupled, the validation and hard means at two world seeds all fall
(BENCHMARKS.md, *The tracker's heading prior follows the yaw*).

Two options are off by default, measured on the validation windows (with the uncoupled tracker of then) and not
adopted (BENCHMARKS.md, *Steps read backwards*): ``opposed`` gives a read pair whose AD-VO step points more than 90 degrees from the tracker's
direction of travel (whose sign cheirality fixes) the tracker's direction or step (`opposed_steps`), and
``length_outlier_ratio`` gives a pair whose two lengths differ by more than that factor the metric length whole.

A gated pair keeps AD-VO's direction of travel by default. ``translation`` (`FALLBACK_TRANSLATIONS`)
can also take the classical step there: its direction at AD-VO's step length ("direction"), or at the metric
length the run's own disparity gives its tracked points ("classical", `advo.pipeline.classical.scale.step_scale`;
AD-VO's length where too few points have depth). ``source`` says where the classical motion comes from:
the essential matrix of the tracks ("essential", the default), or PnP on the tracks of frame t-1 lifted by the
run's cached depth ("pnp", `advo.pipeline.classical.pnp`: metric, and free of the essential matrix's ambiguity in
front of one flat surface, but only as good as the depth), or the essential matrix's epipolar errors refined
together with PnP's reprojection errors at ``depth_weight`` ("joint"). Their steps are metric and used as they
are under "classical". The defaults are the shipped training set's own
quantiles, not values fitted to a test drive: 11 m is the 95th percentile of facing disparity there (0.028
of the width at the world's f*B/W of 0.311), and 0.42 deg/frame is the 80th percentile of |yaw|. These are
the thresholds ``near_turn_copies`` uses to pick its triples.

Pure: arrays in, arrays out.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from advo.depth.engine.ranges import check_ranges


FALLBACK_TRANSLATIONS = ("advo", "direction", "classical")  # what a gated pair's step is (module docstring)
FALLBACK_SOURCES = ("essential", "pnp", "joint")  # where the classical motion comes from (module docstring)


@dataclass(frozen=True)
class RotationFallbackConfig:
    near_m: float = 11.0  # the faced surface must be nearer than this (metres, median of the central half)
    min_yaw_deg: float = 0.42  # and the classical estimate must turn at least this much per frame
    translation: str = "advo"  # a gated pair's step: AD-VO's (advo), the classical direction at AD-VO's length, or classical
    source: str = "essential"  # the classical motion: the essential matrix, PnP on the cached depth (pnp), or both (joint)
    pnp_threshold_px: float = 1.0  # PnP's RANSAC reprojection threshold (px at the tracked size)
    depth_weight: float = 0.1  # "joint": weight of the reprojection errors (depth-borne) beside the epipolar ones
    # each pair the tracker reads outside the gated ones: AD-VO's rotation moved this far toward the classical
    # one (geodesic); 0 = only the gated pairs (with length_blend 0 too, the tracker runs only over the near spans)
    blend: float = 0.5
    # no blend where AD-VO's and the classical rotation of a pair differ by more than this (degrees; None: every
    # read pair is blended): two readings that far apart are not one turn with small independent errors
    blend_cap_deg: float | None = None
    # each read pair's step length (AD-VO's direction kept) moved this far toward the metric length the tracker's
    # triangulated points give against the run's cached depth (`advo.pipeline.classical.scale.step_scale`); 0 = AD-VO's
    length_blend: float = 0.5
    # a read pair whose AD-VO step points more than 90 degrees from the tracker's direction of travel (AD-VO reading
    # a creep as backing off): its step as FALLBACK_TRANSLATIONS says ("advo" = kept as AD-VO's)
    opposed: str = "advo"
    # a read pair whose AD-VO length and metric length differ by more than this factor (either way) takes the metric
    # length whole instead of the blend (None: every pair blended by length_blend)
    length_outlier_ratio: float | None = None
    # the tracker's heading prior: its sideways centre moves k times the change of yaw from the previous step
    # (`ClassicalVOConfig.heading_coupling`, `advo baseline`'s default too; 0 = the previous step's heading)
    heading_coupling: float = 1.0

    def __post_init__(self) -> None:
        from advo.depth.errors import InputError

        check_ranges(self, {"near_m": ">0", "min_yaw_deg": ">=0", "pnp_threshold_px": ">0", "depth_weight": ">0",
                            "blend_cap_deg": ">0", "heading_coupling": ">=0"}, "fallback.")
        if self.length_outlier_ratio is not None and not self.length_outlier_ratio > 1.0:  # also refuses NaN
            raise InputError(f"fallback.length_outlier_ratio must be > 1, got {self.length_outlier_ratio}")
        if self.length_outlier_ratio is not None and self.length_blend == 0:  # it would silently do nothing
            raise InputError("fallback.length_outlier_ratio needs fallback.length_blend > 0 (it changes the length blend)")
        for key in ("blend", "length_blend"):
            if not 0.0 <= getattr(self, key) <= 1.0:  # also refuses NaN
                raise InputError(f"fallback.{key} must lie in [0, 1], got {getattr(self, key)}")
        for key in ("translation", "opposed"):
            if getattr(self, key) not in FALLBACK_TRANSLATIONS:
                raise InputError(f"fallback.{key} must be one of {', '.join(FALLBACK_TRANSLATIONS)}, got {getattr(self, key)!r}")
        if self.source not in FALLBACK_SOURCES:
            raise InputError(f"fallback.source must be one of {', '.join(FALLBACK_SOURCES)}, got {self.source!r}")

    @property
    def tracks_every_pair(self) -> bool:
        """Whether the tracker must read every pair (a rotation or length blend, or the opposed steps' check), not only
        the near spans."""
        return self.blend > 0 or self.length_blend > 0 or self.opposed != "advo"


def facing_depth(disparity: np.ndarray, fx_over_width: float, baseline_m: float) -> float:
    """Metric depth (m) of the surface a camera faces: from one disparity map (H, W) or (C, H, W) as a fraction
    of width, its central half's median (`advo.vo.dataset.facing_disparity`); inf where that is not positive (sky)."""
    from advo.vo.dataset import facing_disparity

    median = facing_disparity(disparity)
    return fx_over_width * baseline_m / median if median > 0 else float("inf")


def fallback_mask(facing_m: np.ndarray, classical: np.ndarray, conf: RotationFallbackConfig) -> np.ndarray:
    """facing_m (N,) facing depth of every frame, classical (N-1, 4, 4) classical motions -> (N-1,) bool:
    which pairs take the classical rotation."""
    from advo.vo.geometry import matrix_to_euler

    facing_m, classical = np.asarray(facing_m, dtype=np.float64), np.asarray(classical, dtype=np.float64)
    if facing_m.ndim != 1 or classical.shape != (len(facing_m) - 1, 4, 4):
        raise ValueError(f"fallback_mask: expected facing (N,) and motions (N-1, 4, 4), got {facing_m.shape} and {classical.shape}")
    yaw_deg = np.degrees(np.abs(matrix_to_euler(classical[:, :3, :3])[:, 1]))
    return (facing_m[:-1] < conf.near_m) & (yaw_deg >= conf.min_yaw_deg)


def tracked_spans(facing_m: np.ndarray, near_m: float, warmup: int = 3) -> list[tuple[int, int]]:
    """Frame spans ``[a, b)`` the classical tracker must run over so that every pair (t-1, t) whose frame t-1
    faces a surface nearer than ``near_m`` has a classical motion, each span starting ``warmup`` frames early
    (the tracker's tracks and heading prior settle); overlapping or touching spans are merged. facing_m (N,)."""
    facing_m = np.asarray(facing_m, dtype=np.float64)
    spans: list[tuple[int, int]] = []
    for k in np.flatnonzero(facing_m[:-1] < near_m):  # pair k = frames (k, k+1)
        a, b = max(0, int(k) - warmup), int(k) + 2
        if spans and a <= spans[-1][1]:
            spans[-1] = (spans[-1][0], max(spans[-1][1], b))
        else:
            spans.append((a, b))
    return spans


def blend_rotations(R_from: np.ndarray, R_to: np.ndarray, weight: float) -> np.ndarray:
    """Rotations (N, 3, 3) moved ``weight`` of the way along the geodesic to R_to (N, 3, 3):
    R_from @ exp(weight * log(R_from^T R_to)); 0 gives R_from, 1 R_to, 0.5 the midpoint."""
    import cv2

    R_from, R_to = np.asarray(R_from, dtype=np.float64), np.asarray(R_to, dtype=np.float64)
    if R_from.shape != R_to.shape or R_from.shape[1:] != (3, 3):
        raise ValueError(f"blend_rotations: expected two (N, 3, 3) stacks, got {R_from.shape} and {R_to.shape}")
    out = np.empty_like(R_from)
    for k, (A, B) in enumerate(zip(R_from, R_to)):
        log_AB = cv2.Rodrigues(A.T @ B)[0]
        out[k] = A @ cv2.Rodrigues(weight * log_AB)[0]
    return out


def rotation_gap_deg(R_a: np.ndarray, R_b: np.ndarray) -> np.ndarray:
    """Angles (N,) in degrees of the rotations R_a^T R_b between two stacks (N, 3, 3): how far apart two readings
    of the same N turns are."""
    R_a, R_b = np.asarray(R_a, dtype=np.float64), np.asarray(R_b, dtype=np.float64)
    if R_a.shape != R_b.shape or R_a.shape[1:] != (3, 3):
        raise ValueError(f"rotation_gap_deg: expected two (N, 3, 3) stacks, got {R_a.shape} and {R_b.shape}")
    cos = (np.einsum("nij,nij->n", R_a, R_b) - 1.0) / 2.0  # trace(R_a^T R_b) = sum of the entrywise product
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def blend_lengths(steps: np.ndarray, lengths: np.ndarray, weight: float, outlier_ratio: float | None = None) -> np.ndarray:
    """Steps (N, 3) with their lengths moved ``weight`` of the way toward ``lengths`` (N,), their directions kept;
    a step whose length is NaN there, or which does not move, is kept as it is. With ``outlier_ratio``, a step longer
    or shorter than its length there by more than that factor takes that length whole."""
    steps, lengths = np.asarray(steps, dtype=np.float64), np.asarray(lengths, dtype=np.float64)
    if steps.ndim != 2 or steps.shape[1] != 3 or lengths.shape != (len(steps),):
        raise ValueError(f"blend_lengths: expected (N, 3) steps and (N,) lengths, got {steps.shape} and {lengths.shape}")
    own = np.linalg.norm(steps, axis=1)
    use = np.isfinite(lengths) & (own > 1e-12)
    out = steps.copy()
    ratio = lengths[use] / own[use]
    w = np.full(len(ratio), float(weight))
    if outlier_ratio is not None:
        w[(ratio > outlier_ratio) | (ratio < 1.0 / outlier_ratio)] = 1.0
    out[use] *= ((1.0 - w) + w * ratio)[:, None]
    return out


def opposed_steps(own: np.ndarray, classical: np.ndarray) -> np.ndarray:
    """Steps own (N, 3) and classical (N, 3) -> (N,) bool: where they point more than 90 degrees apart (neither
    standing still)."""
    own, classical = np.asarray(own, dtype=np.float64), np.asarray(classical, dtype=np.float64)
    if own.shape != classical.shape or own.ndim != 2 or own.shape[1] != 3:
        raise ValueError(f"opposed_steps: expected two (N, 3) step stacks, got {own.shape} and {classical.shape}")
    moving = (np.linalg.norm(own, axis=1) > 1e-12) & (np.linalg.norm(classical, axis=1) > 1e-12)
    return moving & ((own * classical).sum(1) < 0)


def step_sources(mask: np.ndarray, translation: str, opposed: np.ndarray, opposed_translation: str) -> np.ndarray:
    """Which step each pair takes, (N-1,) of `FALLBACK_TRANSLATIONS`: the gated pairs (``mask``) as ``translation``
    says, the ``opposed`` pairs whose step would stay AD-VO's as ``opposed_translation`` says, every other "advo"."""
    step_as = np.where(mask, translation, "advo")
    return np.where(opposed & (step_as == "advo"), opposed_translation, step_as)


def with_classical_motions(poses: np.ndarray, classical: np.ndarray, mask: np.ndarray, translation: str = "advo",
                           blend_mask: np.ndarray | None = None, blend: float = 0.0, lengths: np.ndarray | None = None,
                           length_blend: float = 0.0, opposed: np.ndarray | None = None,
                           opposed_translation: str = "advo", length_outlier_ratio: float | None = None) -> np.ndarray:
    """Poses (N, 4, 4) chained again from their own motions, where ``mask`` (N-1,) holds with the rotation of
    the classical motion (N-1, 4, 4) instead, and with its step as ``translation`` says (`FALLBACK_TRANSLATIONS`):
    "advo" keeps the poses' own step, "direction" takes the classical step's direction at the own step's length,
    "classical" the classical step as it is (metric: scaled by the caller). Where ``blend_mask`` (N-1,) holds and
    ``mask`` does not, the own rotation is moved ``blend`` of the way toward the classical one (`blend_rotations`)
    and the own step kept. Where ``lengths`` ((N-1,) metric step lengths, NaN = none) is finite, a step of the own
    length (every pair but the gated ones under "classical") has its length moved ``length_blend`` of the way toward
    it (`blend_lengths`). Where ``opposed`` (N-1,) holds, a step that would stay the own one (outside the gated pairs,
    or inside them under "advo") is as ``opposed_translation`` says instead, in the same three ways.
    ``length_outlier_ratio``: as `blend_lengths`' ``outlier_ratio``. The first pose
    and every other motion are kept; with nothing to change, ``poses`` is returned unchanged."""
    from advo.vo.geometry import integrate, relative_poses

    poses, classical = np.asarray(poses, dtype=np.float64), np.asarray(classical, dtype=np.float64)
    mask = np.asarray(mask, dtype=bool)
    if poses.ndim != 3 or classical.shape != (len(poses) - 1, 4, 4) or mask.shape != (len(poses) - 1,):
        raise ValueError(f"with_classical_motions: expected (N, 4, 4) poses, (N-1, 4, 4) motions and an (N-1,) mask, got "
                         f"{poses.shape}, {classical.shape} and {mask.shape}")
    for name, value in (("translation", translation), ("opposed_translation", opposed_translation)):
        if value not in FALLBACK_TRANSLATIONS:
            raise ValueError(f"with_classical_motions: {name} must be one of {FALLBACK_TRANSLATIONS}, got {value!r}")
    blend_mask = np.zeros_like(mask) if blend_mask is None else np.asarray(blend_mask, dtype=bool)
    if blend_mask.shape != mask.shape:  # before combining: a (1,) mask would broadcast to every pair
        raise ValueError(f"with_classical_motions: expected an (N-1,) blend mask, got {blend_mask.shape}")
    lengths = np.full(len(mask), np.nan) if lengths is None else np.asarray(lengths, dtype=np.float64)
    if lengths.shape != mask.shape:
        raise ValueError(f"with_classical_motions: expected (N-1,) lengths, got {lengths.shape}")
    if not (0.0 <= blend <= 1.0 and 0.0 <= length_blend <= 1.0):
        raise ValueError(f"with_classical_motions: blend and length_blend must lie in [0, 1], got {blend}, {length_blend}")
    opposed = np.zeros_like(mask) if opposed is None else np.asarray(opposed, dtype=bool)
    if opposed.shape != mask.shape:
        raise ValueError(f"with_classical_motions: expected an (N-1,) opposed mask, got {opposed.shape}")
    blend_mask = blend_mask & ~mask
    step_as = step_sources(mask, translation, opposed, opposed_translation)
    lengths = np.where(step_as == "classical", np.nan, lengths)  # those steps come whole
    relength = length_blend > 0 and bool(np.isfinite(lengths).any())
    if not mask.any() and not (blend > 0 and blend_mask.any()) and not relength and not (step_as != "advo").any():
        return poses.copy()  # nothing changed: the trajectory as it was, not re-chained
    own = relative_poses(poses)
    R = np.where(mask[:, None, None], classical[:, :3, :3], own[:, :3, :3])
    if blend > 0 and blend_mask.any():
        R[blend_mask] = blend_rotations(own[blend_mask, :3, :3], classical[blend_mask, :3, :3], blend)
    t = own[:, :3, 3].copy()
    whole, direction = step_as == "classical", step_as == "direction"
    t[whole] = classical[whole, :3, 3]
    if direction.any():
        step = classical[direction, :3, 3]
        t[direction] = step / np.maximum(np.linalg.norm(step, axis=1, keepdims=True), 1e-12) * \
            np.linalg.norm(t[direction], axis=1, keepdims=True)
    if relength:
        t = blend_lengths(t, lengths, length_blend, length_outlier_ratio)
    return integrate(R, t, poses[0, :3, :3], poses[0, :3, 3])
