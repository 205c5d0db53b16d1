"""The classical fallback of ``advo run --rotation-fallback classical``: AD-VO's motions combined with the classical
two-view tracker's.

A net that sees only disparity has little to read while the camera turns in front of a near surface: a frontal
plane's disparity barely changes as it turns, and flat ground's not at all, while feature tracks on that surface
have the most parallax, so the essential matrix reads the turn well there. So a pair (t-1, t) takes the classical
rotation whole where the surface its camera faces at t-1 is nearer than ``near_m`` and the classical estimate turns
by at least ``min_yaw_deg``; every other pair the tracker reads has AD-VO's rotation moved ``blend`` of the way
toward the classical one and its step length ``length_blend`` of the way toward the tracker's metric one on the
cached depth: two readings with partly independent errors, averaged. AD-VO's direction of travel is kept unless it
lies more than ``max_direction_deg`` from the tracker's: out of its training domain the net errs in direction by
large angles (even backwards), which the epipolar geometry and its cheirality do not. With
``scale_source`` "road" the steps then take the road plane's lengths (the camera's height over the near road, as
``advo baseline --scale ground``), which no depth net's error reaches: a net that reads a scene it never saw gets
its step lengths wrong stretch by stretch; and on the pairs the road was read on, its direction of travel (the
road's fit frees the motion, `ground`: in sharp turns the tracker's direction errs by degrees). Where the road is
not seen a running median of the two lengths' ratio carries the steps onto the road's scale. The summary reports the median
ratio of the road's lengths to the depth's either way. A pair the tracker failed on, or
where it stood still, keeps AD-VO's motion. The results behind these choices: docs/experiments.md.

The steps: the facing depth of every frame, the pairs to track (`fallback_tracking.spans_to_track`), their
classical motions and metric lengths (`fallback_tracking`), the pure combine (`fallback_combine.combine_motions`),
and the poses chained again from AD-VO's first pose.
"""
from __future__ import annotations

import itertools
import logging
from typing import Iterable, Iterator

import numpy as np

from advo.depth.errors import InputError
from advo.pipeline.classical.fallback_combine import combine_motions, onto_road, redirect_steps, road_calibration
from advo.pipeline.classical.fallback_config import RotationFallbackConfig
from advo.pipeline.classical.fallback_tracking import (RoadReadings, classical_motions, facing_depth,
                                                       ground_lengths, metric_lengths, scale_ratio, spans_to_track,
                                                       track_pairs)
from advo.pipeline.classical.scale import MetricDepths
from advo.pipeline.classical.two_view import Step
from advo.vo.geometry import integrate, relative_poses

__all__ = ["RotationFallbackConfig", "classical_fallback"]

log = logging.getLogger(__name__)
RATIO_EVERY = 10  # with the depth's lengths blended, every this-many-th read pair also gets the road's, for the summary
# scale_source "road": where the road gives no length, the steps' (and the cloud's depth's) scale follows the road over
# this many pairs (30 s of a 10 Hz drive: a net's scale error changes with the scene), from at least this many pairs
# that saw it
CALIBRATION_PAIRS = 301
CALIBRATION_MIN_PAIRS = 15
# and the road is read on every this-many-th read pair, one plane fit each, the two ways in turn: its lengths are
# running medians over `GroundConfig.window` pairs, which hold a few readings of each way (every pair in between
# takes their median, `fallback_tracking.ground_lengths`)
ROAD_EVERY = 2


def blended_pairs(statuses: Iterable[str | None], conf: RotationFallbackConfig) -> Iterator[bool]:
    """Per pair (its step's status, None for no step, as they come): whether the length blend moves its length."""
    return (conf.length_blend > 0 and status == "ok" for status in statuses)


def road_pairs(wanted: Iterable[bool], conf: RotationFallbackConfig) -> Iterator[bool]:
    """Of the read pairs that the length blend moves (``wanted``, one bool per pair, as they come), those whose road the
    run reads: every `ROAD_EVERY`-th with ``scale_source`` "road", every `RATIO_EVERY`-th with "depth" (the summary's
    ratio only); none without a camera height with "depth". One bool per pair, each as soon as its own is known."""
    every = ROAD_EVERY if conf.scale_source == "road" else RATIO_EVERY
    reads = not (conf.scale_source == "depth" and conf.ground.camera_height is None)
    seen = 0
    for w in wanted:
        yield bool(reads and w and seen % every == 0)
        seen += bool(w)


def read_road(frames, steps: Iterable[Step | None], K: np.ndarray, T_cam_cam0: np.ndarray,
              conf: RotationFallbackConfig) -> RoadReadings:
    """The road's metric step lengths, confidences and directions on `road_pairs` of the pairs whose step is "ok"
    (`fallback_tracking.ground_lengths`). ``steps``: the N-1 steps, or an iterator giving them as the
    tracker makes them (the run's worker: each pair read beside the tracking); the same result either way."""
    if conf.ground.camera_height is None and conf.scale_source != "depth":
        raise InputError(f"fallback.scale_source {conf.scale_source!r} needs the camera's height (fallback.ground.camera_height)")
    steps, judged = itertools.tee(steps)
    wanted = blended_pairs((None if s is None else s.status for s in judged), conf)
    return ground_lengths(frames, steps, road_pairs(wanted, conf), K, T_cam_cam0, conf.ground)


def onto_road_directions(motions: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """The combined motions (N-1, 4, 4), their steps turned onto the road's ``directions`` (N-1, 3) (NaN rows: none),
    in place, their lengths kept -> the (N-1,) mask of those turned. In a sharp turn the tracker, reading features
    10-80 m out, errs in its direction of travel by degrees; the road, read with the motion free, by about one."""
    motions[:, :3, 3], turned = redirect_steps(motions[:, :3, 3], directions, 0.0)
    return turned


def road_scale(motions: np.ndarray, road: np.ndarray,
               calibration_pairs: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The combined motions (N-1, 4, 4) and the road's lengths (N-1,) (NaN: none) -> (the factor each step's length
    takes (N-1,): onto the road's where it gives one, else the calibration's; the (N-1,) mask of the steps that took
    the road's length (`fallback_combine.onto_road`); the calibration (N-1,): the running median of road / own over
    ``calibration_pairs`` (None: `CALIBRATION_PAIRS`), the depth's slow scale error, which the cloud's depth takes)."""
    own = np.linalg.norm(motions[:, :3, 3], axis=1)
    calibration = road_calibration(own, road, calibration_pairs or CALIBRATION_PAIRS, CALIBRATION_MIN_PAIRS)
    factors, taken = onto_road(own, road, calibration)
    return factors, taken, calibration


def onto_road_motions(motions: np.ndarray, lengths: np.ndarray, directions: np.ndarray,
                      calibration_pairs: int | None = None) -> dict[str, np.ndarray]:
    """The combined motions (N-1, 4, 4) carried onto the road, in place: turned onto its ``directions`` (N-1, 3)
    where it read the pair (`onto_road_directions`), then at its ``lengths`` (N-1,) and elsewhere its calibration's
    scale (`road_scale`). -> {"turned", "taken": (N-1,) masks; "factors", "calibration": (N-1,)}. One sequence for
    `classical_fallback` and the offline replay (tools/bench_fallback.py)."""
    turned = onto_road_directions(motions, directions)
    factors, taken, calibration = road_scale(motions, lengths, calibration_pairs)
    motions[:, :3, 3] *= factors[:, None]
    return {"turned": turned, "taken": taken, "factors": factors, "calibration": calibration}


def _road_report(depth: np.ndarray, road: RoadReadings, conf: RotationFallbackConfig) -> dict:
    """What the summary reports of the road: the camera height, its source, the pairs that saw the road and the
    median ratio of the road's lengths over the depth's; nothing with ``depth`` and no camera height (no road read)."""
    lengths, confidence = road.lengths, road.confidence
    g = conf.ground
    if conf.scale_source == "depth" and g.camera_height is None:
        return {}
    return {"scale_source": conf.scale_source, "camera_height_m": g.camera_height, "camera_height_source": g.camera_height_source,
            "road_seen_pairs": int((confidence > 0).sum()), "ground_to_depth_scale_median": scale_ratio(depth, lengths)}


def classical_fallback(poses: np.ndarray, frames, disparity, *, K: np.ndarray, T_cam_cam0: np.ndarray,
                       image_size: tuple[int, int], fx_over_width: float, baseline: float, conf: RotationFallbackConfig,
                       whole_drive: list[Step] | None = None,
                       road: RoadReadings | None = None) -> tuple[np.ndarray, dict, np.ndarray]:
    """AD-VO's poses (N, 4, 4) T_w_cam0 with the classical fallback, its counts (`combine_motions`) with the road's
    report (`_road_report`), and the factor (N,) each frame's depth takes to match the trajectory's scale (the road
    calibration's at the frame's pair onward, the last frame its last pair's; ones without the road's scale).

    frames: the N lazy frames of the camera c the disparity belongs to, with intrinsics K (3, 3), extrinsic
    T_cam_cam0 (4, 4) and size image_size (W, H); disparity: N lazy maps (fraction of width) of that camera, whose
    metric depth is fx_over_width * baseline / disparity. ``whole_drive``: the tracker's N-1 steps over every frame
    (with ``conf.tracker``), when already computed; ``road``: `read_road` of those steps, when already read.
    """
    poses = np.asarray(poses, dtype=np.float64)
    n = len(poses)
    if len(frames) != n or len(disparity) != n:
        raise ValueError(f"classical_fallback: {n} poses, {len(frames)} frames and {len(disparity)} disparity maps")
    facing = np.array([facing_depth(disparity[t], fx_over_width, baseline) for t in range(n)])
    spans = spans_to_track(conf, n, facing)
    steps = track_pairs(frames, K, spans, conf.tracker, whole_drive)
    classical, status = classical_motions(steps, T_cam_cam0)
    wanted = np.fromiter(blended_pairs(status, conf), bool, count=n - 1)
    lengths = metric_lengths(steps, wanted, MetricDepths(disparity, fx_over_width, baseline), image_size, T_cam_cam0,
                             conf.tracker)
    motions, counts = combine_motions(relative_poses(poses), classical, status, lengths, facing, conf)
    depth_scale = np.ones(n)
    if wanted.any():  # the road is read on the pairs the length blend reads
        if road is None or whole_drive is None:  # read here unless the worker read it on these very steps
            road = read_road(frames, steps, K, T_cam_cam0, conf)
        counts.update(_road_report(lengths, road, conf))
        if conf.scale_source == "road":  # the combined steps carried onto the road's directions and lengths
            carried = onto_road_motions(motions, road.lengths, road.directions)
            calibration = carried["calibration"]
            depth_scale[:-1], depth_scale[-1] = calibration, calibration[-1]
            counts["road_directed_pairs"] = int(carried["turned"].sum())
            counts["road_calibration_median"] = float(np.median(calibration))
            counts["road_length_pairs"] = int(carried["taken"].sum())
            counts["road_calibrated_pairs"] = int((carried["factors"] != 1.0).sum())
    log.info("rotation fallback: tracked %d of %d frames in %d span(s) (%d pairs failed, %d stood still); %d pairs "
             "took the classical rotation (facing < %.1f m, |yaw| >= %.2f deg), %d were blended %.2f of the way toward "
             "it; %d took the tracker's direction (AD-VO's > %.0f deg off); %d step lengths were blended %.2f of the way "
             "toward the metric classical one",
             sum(b - a for a, b in spans), n, len(spans), counts["tracker_failed_pairs"], counts["tracker_static_pairs"],
             counts["rotation_fallback_pairs"], conf.near_m, conf.min_yaw_deg, counts["rotation_blended_pairs"],
             conf.blend, counts["redirected_pairs"], conf.max_direction_deg, counts["length_blended_pairs"], conf.length_blend)
    if "road_length_pairs" in counts:
        log.info("road scale: %d of %d step lengths from the road plane (the camera %.2f m above it: %s); the rest "
                 "at the road's running scale (median factor %.3f); %d steps took the road's direction",
                 counts["road_length_pairs"], n - 1, conf.ground.camera_height, conf.ground.camera_height_source,
                 counts["road_calibration_median"], counts["road_directed_pairs"])
    changed = (counts["rotation_fallback_pairs"] + counts["rotation_blended_pairs"] + counts["redirected_pairs"]
               + counts["length_blended_pairs"]
               + counts.get("road_calibrated_pairs", 0) + counts.get("road_directed_pairs", 0))
    if not changed:
        return poses.copy(), counts, depth_scale  # nothing changed: AD-VO's trajectory, not re-chained
    return integrate(motions[:, :3, :3], motions[:, :3, 3], poses[0, :3, :3], poses[0, :3, 3]), counts, depth_scale
