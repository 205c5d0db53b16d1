"""What the classical fallback tracks, and the tracker's readings of those pairs.

`spans_to_track` is the one decision of which frames the tracker reads: every frame when a blend needs every pair
(known before any depth exists, so a caller may start the tracker early, `advo.pipeline.classical.background`), else
only the spans around the pairs that face a near surface (`tracked_spans`). `track_pairs` tracks them,
`classical_motions` turns the steps into camera 0's motions and statuses, `metric_lengths` gives the read pairs their
metric step length from the cached depth (`advo.pipeline.classical.scale.step_scale`, as ``advo baseline --scale
disparity`` scales its steps), `ground_lengths` from the road plane and the camera's height (as ``--scale ground``),
`scale_ratio` compares the two.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
from tqdm import tqdm

from advo.pipeline.classical import odometry  # odometry.estimate_steps looked up when called (tests replace it)
from advo.pipeline.classical.config import ClassicalVOConfig
from advo.pipeline.classical.fallback_config import RotationFallbackConfig
from advo.pipeline.classical.odometry import to_cam0
from advo.pipeline.classical.ground import GroundConfig
from advo.pipeline.classical.scale import ground_heights, ground_step_lengths, step_scale
from advo.pipeline.classical.two_view import Step
from advo.vo.dataset import facing_disparity
from advo.vo.geometry import to_homogeneous


def facing_depth(disparity: np.ndarray, fx_over_width: float, baseline_m: float) -> float:
    """Metric depth (m) of the surface a camera faces: from one disparity map (H, W) or (C, H, W) as a fraction
    of width, its central half's median (`advo.vo.dataset.facing_disparity`); inf where that is not positive (sky)."""
    median = facing_disparity(disparity)
    return fx_over_width * baseline_m / median if median > 0 else float("inf")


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


def spans_to_track(conf: RotationFallbackConfig, n_frames: int, facing_m: np.ndarray | None = None) -> list[tuple[int, int]] | None:
    """The frame spans ``[a, b)`` the tracker reads for a drive of ``n_frames``: the whole drive when a blend needs
    every pair; else the near spans of facing_m (N,), or None while the facing depth is not known yet."""
    if conf.tracks_every_pair:
        return [(0, n_frames)]
    return None if facing_m is None else tracked_spans(facing_m, conf.near_m)


class FrameSpan:
    """Frames ``[start, stop)`` of a lazy frame list (``len()`` and ``[i]``), itself a lazy list read from its frame 0."""

    def __init__(self, frames, start: int, stop: int):
        self.frames, self.start, self.stop = frames, start, stop

    def __len__(self) -> int:
        return self.stop - self.start

    def __getitem__(self, i: int):
        if not 0 <= i < len(self):
            raise IndexError(i)
        return self.frames[self.start + i]


def track_pairs(frames, K: np.ndarray, spans: list[tuple[int, int]], tracker: ClassicalVOConfig,
                whole_drive: list[Step] | None = None) -> list[Step | None]:
    """N lazy frames of one camera, intrinsics K (3, 3) -> N-1 entries: the `Step` of each pair inside ``spans``
    (each span tracked afresh from its first frame, `advo.pipeline.classical.odometry.estimate_steps`), None outside.
    ``whole_drive``: the N-1 steps of the whole drive with the same ``tracker``, already computed (a worker
    thread's); used for a span over the whole drive."""
    n = len(frames)
    steps: list[Step | None] = [None] * max(n - 1, 0)
    with tqdm(total=sum(b - a for a, b in spans), desc="classical rotations", unit="frame",
              disable=None if spans else True) as bar:
        for a, b in spans:
            if whole_drive is not None and (a, b) == (0, n):
                if len(whole_drive) != n - 1:
                    raise RuntimeError(f"rotation fallback: {len(whole_drive)} precomputed steps for {n} frames")
                span_steps = whole_drive
            else:
                span_steps = odometry.estimate_steps(FrameSpan(frames, a, b), K, tracker, progress=False)
            steps[a:b - 1] = span_steps
            bar.update(b - a)
    return steps


def classical_motions(steps: list[Step | None], T_cam_cam0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """N-1 steps of camera c (None: not tracked) -> (camera 0's unit-length motions (N-1, 4, 4), the identity where
    the step is not "ok"; statuses (N-1,) of `advo.pipeline.classical.fallback_combine.STATUSES`)."""
    status = np.array([s.status if s is not None else "untracked" for s in steps], dtype=object)
    m_cam = np.tile(np.eye(4), (len(steps), 1, 1))
    ok = np.flatnonzero(status == "ok")
    if len(ok):
        m_cam[ok] = to_homogeneous(np.stack([steps[k].R for k in ok]), np.stack([steps[k].t for k in ok]))
    return to_cam0(m_cam, T_cam_cam0), status.astype(str)


def cam0_motion(step: Step, length: float, T_cam_cam0: np.ndarray) -> np.ndarray:
    """A unit essential-matrix `Step` of camera c at ``length`` -> camera 0's motion (4, 4) (a turn moves camera 0 a
    little more or less than camera c)."""
    return to_cam0(to_homogeneous(step.R[None], step.t[None] * length), T_cam_cam0)[0]


def metric_lengths(steps: list[Step | None], pairs: np.ndarray, depths, image_size: tuple[int, int],
                   T_cam_cam0: np.ndarray, tracker: ClassicalVOConfig) -> np.ndarray:
    """(N-1,) camera 0's metric step lengths of the pairs where ``pairs`` (N-1,) bool holds and their step has
    enough triangulated points on ``depths[k]`` (metric depth of the pair's first frame; points and depth range as
    ``tracker``, the settings that made the steps); NaN elsewhere. image_size (W, H): the tracked frames' size."""
    out = np.full(len(steps), np.nan)
    for k in np.flatnonzero(pairs):
        scale = step_scale(steps[k], depths[k], image_size, tracker)
        if scale is not None:
            out[k] = np.linalg.norm(cam0_motion(steps[k], scale, T_cam_cam0)[:3, 3])
    return out


class RoadReadings(NamedTuple):
    """What the road gives a run's pairs: camera 0's metric step ``lengths`` (N-1,), the plane's ``confidence``
    (N-1,) (0: not read or not seen) and camera 0's ``directions`` of travel (N-1, 3) unit (NaN: not read or not seen)."""

    lengths: np.ndarray
    confidence: np.ndarray
    directions: np.ndarray


def ground_lengths(frames, steps: list[Step | None], pairs: np.ndarray, K: np.ndarray, T_cam_cam0: np.ndarray,
                   conf: GroundConfig) -> RoadReadings:
    """The road plane read on the pairs where ``pairs`` (N-1,) bool holds and their step is "ok"
    (`scale.ground_heights`, with ``conf.camera_height``): their confidences and directions of travel, and the
    lengths of every pair whose step is "ok" and which lies within ``conf.window`` // 2 of a pair that saw the road
    (the running median of those pairs', `scale.ground_step_lengths`; NaN elsewhere). frames: the N lazy frames the
    steps were tracked on, K (3, 3) at their size. ``steps`` and ``pairs`` may be iterables read together, once (a
    worker's steps as they come: each pair read as soon as its step is made)."""
    seen: list[Step | None] = []

    def todo():
        for s, use in zip(steps, pairs):
            seen.append(s)
            yield s if s is not None and use and s.status == "ok" else Step(np.eye(3), np.zeros(3), "untracked")

    heights, confidence, road_t = ground_heights(frames, todo(), K, conf)
    steps = seen
    out, directions = np.full(len(steps), np.nan), np.full((len(steps), 3), np.nan)
    along = ground_step_lengths(heights, conf.camera_height, conf.window, hold=False)  # none beyond the window
    if along is not None:
        for k, s in enumerate(steps):
            if s is not None and s.status == "ok" and np.isfinite(along[k]):
                read = np.isfinite(road_t[k]).all()  # the road's own direction where it read this pair
                t = cam0_motion(Step(s.R, road_t[k], s.status) if read else s, along[k], T_cam_cam0)[:3, 3]
                out[k] = np.linalg.norm(t)
                if read:
                    directions[k] = t / out[k]
    return RoadReadings(out, confidence, directions)


def scale_ratio(depth: np.ndarray, ground: np.ndarray) -> float | None:
    """Median of the road's over the depth's metric step length over the pairs that have both (None: no such pair):
    far from 1 where the depth net's scale disagrees with the road."""
    both = np.isfinite(depth) & np.isfinite(ground) & (depth > 0)
    return float(np.median(ground[both] / depth[both])) if both.any() else None
