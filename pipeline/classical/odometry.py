"""The whole classical VO: frames -> steps -> scaled, chained poses of camera 0 (`classical_vo`)."""
from __future__ import annotations

import logging
from typing import Callable, Iterator, Sequence as Seq

import numpy as np

from advo.depth.errors import InputError
from advo.pipeline.classical.config import ClassicalVOConfig
from advo.pipeline.classical.read_ahead import read_ahead
from advo.pipeline.classical.scale import ground_scales, gt_range_scale, step_scale
from advo.pipeline.classical.tracking import tracked_pairs
from advo.pipeline.classical.two_view import Step, heading_angles, two_view, yaw_angle

log = logging.getLogger(__name__)

TRACKS_AHEAD = 4  # tracked pairs waiting for their two-view estimate, at most


def estimate_steps(images: Seq[np.ndarray], K: np.ndarray, conf: ClassicalVOConfig, progress: bool = True) -> list[Step]:
    """N frames (H, W, 3) uint8 RGB or (H, W) grey, intrinsics K (3, 3) -> N-1 Steps (failed ones hold
    the previous motion, status "failed")."""
    return list(iter_steps(images, K, conf, progress))


def iter_steps(images: Seq[np.ndarray], K: np.ndarray, conf: ClassicalVOConfig, progress: bool = True,
               cores_free: Callable[[], bool] | None = None) -> Iterator[Step]:
    """`estimate_steps`, each Step yielded as soon as it is made (a consumer can start on the first pairs).

    The frames are read and tracked in a second thread, a few pairs ahead of the two-view estimates made here (the
    tracks do not depend on the estimates, and both stages release the interpreter's lock in OpenCV and numpy): from
    the start, or with ``cores_free`` from the first pair after it returns True. Two threads of work cost more CPU
    than one (a fifth more here) and pay only where a core would idle: not beside a depth net that takes the other."""
    from advo.depth.rig import map_pixels

    last = Step(np.eye(3), np.zeros(3), "static")
    pairs = tracked_pairs(images, K, conf.tracker, progress, desc="baseline")
    for _, p0, p1, Kt, small, full in _tracks(pairs, cores_free):
        ok = last.status == "ok"
        step = two_view(p0, p1, Kt, conf, heading_angles(last.t) if ok else (0.0, 0.0), yaw_angle(last.R) if ok else 0.0)
        if step is None:
            step = Step(last.R, last.t, "failed")
        else:
            if small != full:  # pixels back to full size for the depth lookup
                step.pixels = map_pixels(step.pixels, small, full)
            last = step
        yield step


def _tracks(pairs: Iterator, cores_free: Callable[[], bool] | None) -> Iterator:
    """``pairs`` (one `tracked_pairs` generator) made here until ``cores_free()`` (None: at once), then in a thread."""
    if cores_free is not None:
        for pair in pairs:
            yield pair
            if cores_free():
                break
        else:
            return
    yield from read_ahead(pairs, TRACKS_AHEAD, "advo-tracks")


def chain(steps: list[Step], scales: np.ndarray) -> np.ndarray:
    """Steps and per-step scales (N-1,) -> (N, 4, 4) poses of the tracked camera in its first frame."""
    from advo.vo.geometry import integrate

    R = np.stack([s.R for s in steps]) if steps else np.zeros((0, 3, 3))
    t = np.stack([s.t for s in steps]) * scales[:, None] if steps else np.zeros((0, 3))
    return integrate(R, t)


def to_cam0(poses_cam: np.ndarray, T_cam_cam0: np.ndarray) -> np.ndarray:
    """Poses of camera c relative to its first frame (N, 4, 4) -> T_w_cam0 (world = first camera-0 frame):
    T_w_cam0(i) = inv(T_cam_cam0) @ T_c0_ci @ T_cam_cam0."""
    return np.linalg.inv(T_cam_cam0) @ poses_cam @ T_cam_cam0


def classical_vo(images, K: np.ndarray, conf: ClassicalVOConfig, *, T_cam_cam0: np.ndarray | None = None,
                 gt_poses: np.ndarray | None = None, depths=None, progress: bool = True) -> tuple[np.ndarray, dict]:
    """The pure core. images: N frames of camera c; K (3, 3) at their size; T_cam_cam0 (4, 4) of camera c
    (identity: camera 0). scale "gt" needs gt_poses (N, 4, 4) T_w_cam0; "disparity" needs depths: N
    metric depth maps (h, w) metres, 0 = none (any h, w; len() and [i]); "ground" needs
    ``conf.ground.camera_height`` (the road plane, `scale.ground_scales`).
    Returns (T_w_cam0 (N, 4, 4), stats dict)."""
    conf.check()
    n = len(images)
    if n < 2:
        raise InputError(f"classical VO needs at least 2 frames, got {n}")
    T_cc0 = np.eye(4) if T_cam_cam0 is None else np.asarray(T_cam_cam0, dtype=np.float64)
    if conf.scale == "gt":
        if gt_poses is None:
            raise InputError("scale 'gt' needs ground-truth poses (the sequence has none)")
        gt_poses = np.asarray(gt_poses, dtype=np.float64)
        if gt_poses.shape != (n, 4, 4):
            raise InputError(f"ground truth has {len(gt_poses)} poses for {n} frames")
    elif conf.scale == "disparity" and (depths is None or len(depths) != n):
        raise InputError(f"scale 'disparity' needs one depth map per frame ({n}), got {None if depths is None else len(depths)}")
    elif conf.scale == "ground" and conf.ground.camera_height is None:
        raise InputError("scale 'ground' needs the camera's height over the road (--camera-height, ground.camera_height)")
    steps = estimate_steps(images, K, conf, progress)
    status = [s.status for s in steps]
    stats = {"frames": n, "ok": status.count("ok"), "static": status.count("static"), "failed": status.count("failed")}
    if conf.scale == "gt":
        unit = chain(steps, np.ones(len(steps)))
        gt_cam = T_cc0 @ np.linalg.inv(gt_poses[0]) @ gt_poses @ np.linalg.inv(T_cc0)  # camera c in its first frame
        s = gt_range_scale(unit[:, :3, 3], gt_cam[:, :3, 3])
        scales = np.full(len(steps), s)
        stats["scale_factor"] = s
    elif conf.scale == "ground":
        scales, ground_stats = ground_scales(images, steps, K, conf.ground)
        stats.update(ground_stats)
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
