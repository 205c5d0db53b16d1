"""The full pipeline, `advo run`: RGB frames -> disparity (cached) -> AD-VO -> trajectory, plots, cloud.

    out = main(RunConfig(input="data/sequences/09", out="runs/09"))

Writes under ``out``: ``trajectory.txt`` (KITTI 12 columns, one row per frame), ``trajectory_tum.txt``,
``trajectory.png`` (x-z, with ground truth when the sequence has poses), ``cloud.ply`` (binary, coloured),
``cloud.png`` (a top view and a perspective view of the cloud, `advo.pipeline.cloud.picture`),
``metrics.json`` (``advo eval --json`` schema) when there is ground truth, ``run_config.yaml`` and the
disparity cache under ``cache/`` (reused by a later run with the same depth checkpoint and the same input; a
sequence cached from another input, by its fingerprint, is recomputed). With ``rotation_fallback="classical"``
(the default) the pairs that turn in front of a near surface take the classical two-view rotation, every
other pair's rotation is blended halfway toward it, and every pair's step length halfway toward the tracker's
metric one (`advo.pipeline.classical.fallback`); ``summary.json`` counts all three; ``"none"`` keeps AD-VO's alone.
"""
from __future__ import annotations

import json
import logging
import os
import shutil
import time
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from advo.depth.engine.atomic import atomic_write_text
from advo.depth.engine.config import save_config
from advo.depth.engine.ranges import check_ranges
from advo.pipeline.classical.config import ClassicalVOConfig
from advo.pipeline.classical.fallback import RotationFallbackConfig
from advo.pipeline.cloud.config import CloudConfig
from advo.depth.errors import InputError

log = logging.getLogger(__name__)
# `advo baseline`'s classical VO defaults: the base of the fallback's tracker (`fallback_tracker`), which the worker
# thread and the inline path share
FALLBACK_CLASSICAL = ClassicalVOConfig()


def fallback_tracker(conf: RotationFallbackConfig) -> ClassicalVOConfig:
    """The classical tracker's settings under the fallback's ``conf``: `advo baseline`'s, with its heading prior
    coupled to the yaw by ``conf.heading_coupling``."""
    return replace(FALLBACK_CLASSICAL, heading_coupling=conf.heading_coupling)

ROTATION_FALLBACKS = ("classical", "none")


@dataclass(frozen=True)
class RunConfig:
    """``input``: KITTI sequence/drive, image folder or video (see `advo.pipeline.data.inputs`); ``seq`` picks a
    sequence under a KITTI root. Image folders/videos need ``intrinsics`` (fx fy cx cy, pixels of the
    given images) or ``calib``; ``baseline`` (metres) overrides the depth checkpoint's training rig, which
    sets the metric scale (the rule of `advo.depth.rig`); it is needed only for a checkpoint without that record.
    ``depth_ckpt``/``vo_ckpt`` default to the shipped synthetic-world weights."""

    input: str = ""
    out: str = "advo-run"
    seq: str | None = None
    depth_ckpt: str | None = None
    vo_ckpt: str | None = None
    intrinsics: tuple[float, ...] | None = None
    baseline: float | None = None
    calib: str | None = None
    max_frames: int | None = None
    cam: int | None = None  # None: colour camera 2, or grey camera 0 (promoted to RGB) when there is no 2
    device: str = "auto"
    precision: str = "auto"  # auto | fp32 | bf16 | fp16 (depth.engine.precision); saved resolved
    batch_size: int = 16
    # Godard's flip-and-blend, as in the cache the shipped AD-VO is trained on: the depth net twice per
    # frame, measured 1-2 points of t_err better on the validation windows (BENCHMARKS.md); off is ~1.4x faster
    post_process: bool = True
    # read each frame pair both ways and average (time-symmetric AD-VO nets, `advo.vo.inference`); None: as the
    # VO checkpoint was trained (net.time_symmetric)
    vo_symmetric: bool | None = None
    # also read each pair flipped left-right and average with the mirrored reading (`advo.vo.inference`); None: as
    # the VO checkpoint was trained (net.mirror_symmetric)
    vo_mirror: bool | None = None
    # "classical": in turns in front of a near surface, where a disparity-only net reads the least, take the
    # rotation of the classical two-view estimate, and move the rotation of every pair outside them
    # fallback.blend of the way toward it, and move every pair's step length fallback.length_blend of the way toward
    # the tracker's metric one (pipeline.classical.fallback; AD-VO's direction of travel is kept). Measured better
    # on the validation windows (BENCHMARKS.md); "none" is AD-VO alone.
    rotation_fallback: str = "classical"  # classical | none
    fallback: RotationFallbackConfig = field(default_factory=RotationFallbackConfig)
    cloud: CloudConfig = field(default_factory=lambda: CloudConfig(stride=3))
    write_cloud: bool = True
    plot: bool = True

    def __post_init__(self) -> None:
        check_ranges(self, {"max_frames": ">=1", "batch_size": ">=1", "baseline": ">0"})
        self.cloud.check()  # a bad cloud setting fails here, not after depth and VO have run
        if self.rotation_fallback not in ROTATION_FALLBACKS:
            raise InputError(f"rotation_fallback must be one of {', '.join(ROTATION_FALLBACKS)}, got {self.rotation_fallback!r}")


def _timed(timings: dict, key: str, start: float) -> None:
    timings[key] = round(time.perf_counter() - start, 3)


def main(conf: RunConfig) -> Path:
    """Run every stage on ``conf.input``; returns the output folder."""
    from advo.depth.engine.device import resolve_device
    from advo.depth.engine.precision import resolve_precision
    from advo.pipeline.data.inputs import open_input
    from advo.pipeline.weights import shipped

    if not conf.input:
        raise InputError("run: no input given")
    device = resolve_device(conf.device)  # a bad --device or --precision fails before any work
    precision = resolve_precision(conf.precision, device)
    out = Path(conf.out)
    # Both checkpoints are checked before anything is written: a broken one must not cost the depth stage.
    from advo.depth.inference import DisparityPredictor
    from advo.depth.rig import training_rig
    from advo.vo.inference import PosePredictor
    from advo.vo.mirror import principal_axis

    depth_ckpt = Path(conf.depth_ckpt) if conf.depth_ckpt else shipped("depth.pt")
    # loaded once (finite weights checked) and handed to the cache stage
    depth_net = DisparityPredictor.from_checkpoint(depth_ckpt, device, conf.post_process, precision)
    # The rig (depth.rig): the disparity encodes the depth net's TRAINING baseline, so metric depth is
    # (fx / W of this input's camera) * (--baseline, else the checkpoint's training rig, else the input's
    # own stereo pair) / disparity. Image folders and videos get that baseline as their virtual camera 3.
    trained = training_rig(depth_net.meta)
    seq = open_input(conf.input, seq=conf.seq, intrinsics=conf.intrinsics,
                     baseline=conf.baseline if conf.baseline is not None else (trained or {}).get("baseline_m"),
                     calib_file=conf.calib, work_dir=out, max_frames=conf.max_frames)
    if len(seq) < 2:
        raise InputError(f"{conf.input}: {len(seq)} frame(s); the trajectory needs at least 2")
    cam = seq.camera(conf.cam)
    baseline, baseline_from = seq.calib.disparity_baseline(cam, conf.baseline, trained, str(depth_ckpt))
    log.info("metric scale: stereo baseline %.4f m (%s)", baseline, baseline_from)
    vo_ckpt = Path(conf.vo_ckpt) if conf.vo_ckpt else shipped("vo.pt")
    # flipped frames are mirrored about this camera's principal point (`advo.vo.mirror`)
    mirror_axis = principal_axis(float(seq.calib.K(cam)[0, 2]), seq.calib.image_size(cam)[0])
    predictor = PosePredictor.from_checkpoint(vo_ckpt, device=device, precision=precision, symmetric=conf.vo_symmetric,
                                             mirror=conf.vo_mirror, mirror_axis=mirror_axis)
    conf = replace(conf, depth_ckpt=str(depth_ckpt), vo_ckpt=str(vo_ckpt), cam=cam, precision=precision.name,
                   vo_symmetric=predictor.symmetric, vo_mirror=predictor.mirror)  # saved resolved
    if predictor.input_kind != "disparity":
        raise InputError(f"{vo_ckpt}: a {predictor.input_kind!r}-input VO checkpoint; `advo run` needs a disparity-input (AD-VO / D-VO) one")
    out.mkdir(parents=True, exist_ok=True)
    # The classical tracker needs only the frames when it reads every one of them (a blend, the essential
    # matrix): it runs in a worker thread beside the depth net and AD-VO.
    with _background_tracking(conf, seq, cam) as tracking:
        timings: dict[str, float] = {}
        # Stage 1+2: disparity of every frame, cached on disk under the output (reused when present).
        from advo.pipeline.cache import CacheConfig, DisparityCache
        from advo.pipeline.cache import main as cache_main
        from advo.pipeline.cache.provenance import warn_mismatches

        t0 = time.perf_counter()
        cache_conf = CacheConfig(ckpt=str(depth_ckpt), data=str(seq.path), seqs=(seq.name,), out=str(out / "cache"),
                                 cams=(cam,), post_process=conf.post_process, batch_size=conf.batch_size, device=conf.device,
                                 precision=precision.name, workers=_decode_workers())
        cache_dir = cache_main(cache_conf, predictor=depth_net, sequences=[seq], on_changed_input="recompute",  # the run owns OUT/cache
                               worker_start="spawn" if tracking is not None else None)  # no fork beside the tracker's thread
        run_cache = DisparityCache(cache_dir)
        input_mismatches = warn_mismatches(predictor.trained_on, run_cache.identity, vo_ckpt, log)  # also kept in summary.json
        disparity = run_cache.sequence(seq.name, cam=cam)
        _timed(timings, "depth_s", t0)
        if tracking is not None:
            tracking.raise_if_failed()  # a tracker that already failed ends the run before AD-VO

        # Stage 3: AD-VO over consecutive pairs, integrated from the identity (paper Eq. 3).
        t0 = time.perf_counter()
        poses = predictor.run_sequence(disparity, batch_size=conf.batch_size, progress=True)
        _timed(timings, "vo_s", t0)
        fallback_pairs = blended_pairs = relength_pairs = None
        if conf.rotation_fallback == "classical":
            t0 = time.perf_counter()
            steps = tracking.steps() if tracking is not None else None  # waits for the worker thread
            poses, fallback_pairs, blended_pairs, relength_pairs = apply_classical_fallback(
                seq, cam, poses, disparity, baseline, conf.fallback, steps)
            _timed(timings, "fallback_s", t0)  # beyond the depth and VO stages: the wait for the tracker included
            if tracking is not None:
                timings["tracking_s"] = tracking.seconds  # the worker's own time, beside the depth net

    # The outputs are written into a staging folder and published together at the end: a run that
    # fails leaves the previous run's outputs untouched, and one that succeeds never leaves another
    # run's metrics.json or cloud.ply beside its trajectory.
    stage = _staging_dir(out)
    try:
        written = _write_trajectory(stage, seq, poses, conf.plot)
        if seq.poses is not None:
            written.append(_write_metrics(stage, seq, poses))
        if conf.write_cloud:
            t0 = time.perf_counter()
            written += _write_cloud(stage, seq, cam, poses, disparity, conf.cloud, baseline, conf.plot)
            _timed(timings, "cloud_s", t0)
        finals = [out / p.name for p in written] + [out / "run_config.yaml", out / "summary.json"]
        summary = {"input": str(conf.input), "frames": len(seq), "precision": precision.name, "device": str(device),
                   "baseline_m": baseline, "baseline_from": baseline_from,
                   "path_length_m": float(_path_length(poses)),
                   "timings": timings, "outputs": [str(p) for p in finals[:-2]], "cache": str(cache_dir),
                   "vo_input_mismatches": input_mismatches}
        if fallback_pairs is not None:
            summary["rotation_fallback_pairs"] = fallback_pairs
            summary["rotation_blended_pairs"] = blended_pairs
            summary["length_blended_pairs"] = relength_pairs
        save_config(conf, stage / "run_config.yaml")
        atomic_write_text(stage / "summary.json", json.dumps(summary, indent=2) + "\n")
        _publish(stage, out)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    log.info("advo run: %d frames, %.1f m estimated path; wrote %s", len(seq), summary["path_length_m"],
             ", ".join(p.name for p in finals))
    return out


# Every file `advo run` writes at the top of OUT (the cache and decoded frames live in subfolders).
RUN_OUTPUTS = ("trajectory.txt", "trajectory_tum.txt", "trajectory.png", "metrics.json", "cloud.ply", "cloud.png", "mesh.ply",
               "run_config.yaml", "summary.json")


def _staging_dir(out: Path) -> Path:
    """``OUT/.run.<pid>.tmp/``, after removing the staging folders of runs killed mid-write."""
    from advo.depth.engine.atomic import remove_stale_temps, temp_prefix

    remove_stale_temps(out / "run")
    stage = out / f"{temp_prefix(out / 'run')}tmp"
    shutil.rmtree(stage, ignore_errors=True)
    stage.mkdir(parents=True)
    return stage


def _publish(stage: Path, out: Path) -> None:
    """Drop OUT's outputs of an earlier run that this run does not write, move the staged ones over
    (renames within one file system), summary.json last: it marks a complete set."""
    staged = {name for name in RUN_OUTPUTS if (stage / name).exists()}
    for name in set(RUN_OUTPUTS) - staged:
        (out / name).unlink(missing_ok=True)
    for name in sorted(staged - {"summary.json"}) + ["summary.json"]:
        os.replace(stage / name, out / name)


def _decode_workers() -> int:
    """Image-decoding workers for the run's cache: one where a core is left beside the net's threads;
    none on two cores or fewer, where a worker process only contends with them (measured on 2 cores:
    the depth stage 6.7-6.8 s without one, 6.9-7.6 s with one, 300 frames at 640x192)."""
    return 1 if (os.cpu_count() or 1) > 2 else 0


def _path_length(poses: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1).sum())


@contextmanager
def _background_tracking(conf: RunConfig, seq, cam: int):
    """`advo.pipeline.classical.background.BackgroundSteps` of camera ``cam`` when the run's fallback reads every pair
    with the essential matrix (a blend, or the opposed steps' check), else None; stopped on leaving, so a failed stage leaves no worker behind."""
    from advo.pipeline.classical.background import BackgroundSteps
    from advo.pipeline.data.kitti import CameraImages

    wanted = conf.rotation_fallback == "classical" and conf.fallback.tracks_every_pair and conf.fallback.source == "essential"
    tracking = BackgroundSteps(CameraImages(seq, cam), seq.calib.K(cam), fallback_tracker(conf.fallback)) if wanted else None
    try:
        yield tracking
    finally:
        if tracking is not None:
            tracking.cancel()


def apply_classical_fallback(seq, cam: int, poses: np.ndarray, disparity, baseline: float, conf: RotationFallbackConfig,
                             all_steps: list | None = None) -> tuple[np.ndarray, int, int, int]:
    """AD-VO's poses with the classical two-view rotation in near-facade turns (`advo.pipeline.classical.fallback`),
    the rotation of every other read pair blended ``conf.blend`` of the way toward the classical one, and the step
    length of every read pair with enough tracked points on the cached depth blended ``conf.length_blend`` of the
    way toward that metric length (`advo.pipeline.classical.scale.step_scale`); returns the poses and how many pairs took
    the classical rotation, how many had their rotation blended and how many their length. With both blends 0 the
    tracker runs only over the spans that face a near surface (most drives have none), each from a few frames before
    (unless ``conf.opposed`` asks for every pair),
    else over every frame; a pair the tracker failed on (too few inliers) keeps AD-VO's motion. With
    ``conf.translation == "classical"`` a gated pair's step is the classical one at that metric length (AD-VO's
    length where too few points have depth); with ``conf.source`` "pnp" or "joint" the classical motions use the
    cached depth (`advo.pipeline.classical.pnp`) and are metric as they come. ``all_steps``: the essential-matrix steps
    of every pair, already computed by the tracker `fallback_tracker(conf)` gives (`BackgroundSteps`), used for a
    span over the whole drive."""
    from tqdm import tqdm

    from advo.pipeline.classical.fallback import (facing_depth, fallback_mask, opposed_steps, rotation_gap_deg,
                                             step_sources, tracked_spans, with_classical_motions)
    from advo.pipeline.classical.odometry import estimate_steps, to_cam0
    from advo.pipeline.classical.pnp import pnp_steps
    from advo.pipeline.data.kitti import CameraImages, FrameSpan
    from advo.vo.geometry import relative_poses, to_homogeneous

    calib = seq.calib
    fx_w = calib.fx_over_width(cam)
    facing = np.array([facing_depth(disparity[t], fx_w, baseline) for t in range(len(disparity))])
    spans = [(0, len(poses))] if conf.tracks_every_pair else tracked_spans(facing, conf.near_m)
    images, K = CameraImages(seq, cam), calib.K(cam)
    tracker = fallback_tracker(conf)
    T_cam_cam0 = calib.T_cam_cam0(cam)
    tracked = sum(b - a for a, b in spans)
    classical = np.tile(np.eye(4), (len(poses) - 1, 1, 1))  # identity where not tracked: no yaw, never gated
    read = np.zeros(len(poses) - 1, bool)  # pairs the tracker read (status ok): the ones a blend may use
    unit_steps: dict[int, object] = {}  # pair -> its unit-length essential-matrix Step, for the metric length below
    with tqdm(total=tracked, desc="classical rotations", unit="frame", disable=None if spans else True) as bar:
        for a, b in spans:
            span = FrameSpan(images, a, b)
            if all_steps is not None and conf.source == "essential" and (a, b) == (0, len(poses)):
                if len(all_steps) != b - a - 1:
                    raise RuntimeError(f"rotation fallback: {len(all_steps)} precomputed steps for {b - a} frames")
                steps = all_steps
            elif conf.source != "essential":  # metric steps from the cached depth of each pair's first frame
                steps = pnp_steps(span, _DepthMaps(disparity, a, b, fx_w, baseline), K, tracker,
                                  conf.pnp_threshold_px, conf.source, conf.depth_weight)
            else:
                steps = estimate_steps(span, K, tracker, progress=False)
            m_cam = to_homogeneous(np.stack([s.R for s in steps]), np.stack([s.t for s in steps]))
            ok = np.array([s.status == "ok" for s in steps])
            m_cam[~ok] = np.eye(4)  # a failed pair holds a stale motion: not used
            read[a:b - 1] = ok
            classical[a:b - 1] = to_cam0(m_cam, T_cam_cam0)  # camera c's motions as camera 0's
            if conf.source == "essential":
                unit_steps.update((a + j, step) for j, step in enumerate(steps) if step.status == "ok")
            bar.update(b - a)
    mask = fallback_mask(facing, classical, conf) & read  # from the rotations alone (the step lengths do not enter)
    own = relative_poses(poses)
    own_length = np.linalg.norm(own[:, :3, 3], axis=1)  # AD-VO's |step| per pair (a rotation keeps it)
    # read pairs whose AD-VO step points against the tracker's direction of travel (its sign set by cheirality)
    opposed = opposed_steps(own[:, :3, 3], classical[:, :3, 3]) & read if conf.opposed != "advo" else np.zeros_like(read)
    whole_steps = step_sources(mask, conf.translation, opposed, conf.opposed) == "classical"  # classical steps whole
    wanted = whole_steps | (read if conf.length_blend > 0 else np.zeros_like(read))
    if conf.source != "essential":  # PnP's steps are metric as they come
        lengths = np.where(wanted, np.linalg.norm(classical[:, :3, 3], axis=1), np.nan)
    else:
        metric = _metric_motions(unit_steps, np.flatnonzero(wanted), _DepthMaps(disparity, 0, len(disparity), fx_w, baseline),
                                 calib.image_size(cam), T_cam_cam0, tracker)
        lengths = np.full(len(read), np.nan)
        for k, motion in metric.items():
            lengths[k] = np.linalg.norm(motion[:3, 3])
        for k in np.flatnonzero(whole_steps):  # the classical step, at AD-VO's length where it has no metric one
            classical[k] = metric[k] if k in metric else _cam0_motion(unit_steps[k], own_length[k], T_cam_cam0)
    blended = read & ~mask if conf.blend > 0 else np.zeros_like(mask)
    if conf.blend_cap_deg is not None and blended.any():  # readings too far apart are left as AD-VO's
        blended &= rotation_gap_deg(own[:, :3, :3], classical[:, :3, :3]) <= conf.blend_cap_deg
    # a standing step has no direction to keep (blend_lengths leaves it): not counted
    relength = np.isfinite(lengths) & ~whole_steps & (own_length > 1e-12) if conf.length_blend > 0 else np.zeros_like(mask)
    log.info("rotation fallback: tracked %d of %d frames in %d span(s); %d pairs took the classical rotation "
             "(facing < %.1f m, |yaw| >= %.2f deg), %d were blended %.2f of the way toward it; %d step lengths were "
             "blended %.2f of the way toward the metric classical one", tracked, len(poses), len(spans), int(mask.sum()),
             conf.near_m, conf.min_yaw_deg, int(blended.sum()), conf.blend, int(relength.sum()), conf.length_blend)
    if opposed.any():
        log.info("rotation fallback: %d read pairs stepped against the tracker's direction of travel; their steps: %s",
                 int(opposed.sum()), conf.opposed)
    poses = with_classical_motions(poses, classical, mask, conf.translation, blended, conf.blend,
                                   np.where(relength, lengths, np.nan), conf.length_blend, opposed, conf.opposed,
                                   conf.length_outlier_ratio)
    return poses, int(mask.sum()), int(blended.sum()), int(relength.sum())


def _cam0_motion(step, length: float, T_cam_cam0: np.ndarray) -> np.ndarray:
    """A unit essential-matrix `Step` of camera c at ``length`` -> camera 0's motion (4, 4) (a turn moves camera 0 a
    little more or less than camera c)."""
    from advo.pipeline.classical.odometry import to_cam0
    from advo.vo.geometry import to_homogeneous

    return to_cam0(to_homogeneous(step.R[None], step.t[None] * length), T_cam_cam0)[0]


def _metric_motions(unit_steps: dict, pairs, depths, image_size, T_cam_cam0: np.ndarray,
                    tracker: ClassicalVOConfig) -> dict[int, np.ndarray]:
    """The metric camera-0 motions (4, 4) of those ``pairs`` whose unit `Step` (``unit_steps[k]``) has enough
    triangulated points on ``depths[k]`` (the depth map of the pair's first frame): the length is the median ratio
    of the measured to the unit-baseline depth (`advo.pipeline.classical.scale.step_scale`, with the depth range and
    point counts of ``tracker``, the settings that made the steps); pairs without are left out."""
    from advo.pipeline.classical.scale import step_scale

    out = {}
    for k in pairs:
        scale = step_scale(unit_steps[k], depths[k], image_size, tracker)
        if scale is not None:
            out[int(k)] = _cam0_motion(unit_steps[k], scale, T_cam_cam0)
    return out


class _DepthMaps:
    """Frames [a, b) of a disparity sequence as metric depth maps (h, w), converted when read: PnP over a whole
    drive needs one map at a time, not all of them in memory."""

    def __init__(self, disparity, a: int, b: int, fx_over_width: float, baseline: float):
        self.disparity, self.a, self.b, self.fx_over_width, self.baseline = disparity, a, b, fx_over_width, baseline

    def __len__(self) -> int:
        return self.b - self.a

    def __getitem__(self, i: int) -> np.ndarray:
        from advo.depth.rig import disparity_to_depth

        if not 0 <= i < len(self):
            raise IndexError(i)
        d = self.disparity[self.a + i]
        return disparity_to_depth(d, self.fx_over_width, self.baseline).reshape(d.shape[-2:])


def _write_trajectory(out: Path, seq, poses: np.ndarray, plot: bool) -> list[Path]:
    from advo.vo.pose_io import write_kitti_poses, write_tum

    written = [write_kitti_poses(out / "trajectory.txt", poses)]
    stamps = seq.timestamps if seq.timestamps is not None else np.arange(len(poses)) * 0.1  # KITTI's 10 Hz
    written.append(write_tum(out / "trajectory_tum.txt", poses, stamps))
    if plot:
        written.append(_plot_xz(out / "trajectory.png", seq, poses))
    return written


def _plot_xz(path: Path, seq, poses: np.ndarray) -> Path:
    from advo.pipeline.plots.odometry import plot_trajectory

    if seq.poses is not None:
        gt = np.linalg.inv(seq.poses[0]) @ seq.poses  # the estimate starts at the identity
        return plot_trajectory(path, seq.name, gt, {"advo": poses})
    return plot_trajectory(path, seq.name, poses, {})


def _write_metrics(out: Path, seq, poses: np.ndarray) -> Path:
    from advo.pipeline.stages.evaluate import metrics_json
    from advo.vo import devkit

    gt = np.linalg.inv(seq.poses[0]) @ seq.poses  # the estimate starts at the identity
    doc = metrics_json({seq.name: devkit.evaluate_sequence(gt, poses)})
    path = out / "metrics.json"
    atomic_write_text(path, json.dumps(doc, indent=2, allow_nan=False) + "\n")
    return path


def _write_cloud(out: Path, seq, cam: int, poses: np.ndarray, disparity, conf: CloudConfig, baseline: float,
                 picture: bool) -> list[Path]:
    """cloud.ply (+ mesh.ply) and, with ``picture``, cloud.png; returns the paths written."""
    from advo.pipeline.cloud.build import build_cloud, write_cloud
    from advo.pipeline.data.kitti import CameraImages

    calib = seq.calib
    # ``baseline``: the one the disparity encodes, chosen in `main` by the rule of depth.rig.
    result = build_cloud(CameraImages(seq, cam), poses, calib.K(cam), disparities=disparity,
                         baseline=baseline, T_cam_cam0=calib.T_cam_cam0(cam), conf=conf)
    mesh_path = out / "mesh.ply" if conf.mesh else None
    written = [write_cloud(result, out / "cloud.ply", mesh_path)] + ([mesh_path] if result.mesh is not None else [])
    if picture:
        from advo.pipeline.cloud.picture import save_cloud_picture

        # poses are T_w_cam0, so their translations are the camera-0 centres in the cloud's world frame
        written.append(save_cloud_picture(out / "cloud.png", np.asarray(result.cloud.points), np.asarray(result.cloud.colors),
                                          poses[:, :3, 3], title=f"advo run: {seq.name}"))
    return written

