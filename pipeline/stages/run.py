"""The full pipeline, `advo run`: RGB frames -> disparity (cached) -> AD-VO -> trajectory, plots, cloud.

    out = main(RunConfig(input="data/sequences/09", out="runs/09"))

Writes under ``out`` (`advo.pipeline.stages.run_outputs`): ``trajectory.txt`` (KITTI 12 columns, one row per frame),
``trajectory_tum.txt``, ``trajectory.png`` (x-z, with ground truth when the sequence has poses), ``cloud.ply``
(binary, coloured), ``cloud.png`` (a top and a perspective view of the cloud), ``metrics.json`` (``advo eval
--json`` schema) when there is ground truth, ``run_config.yaml``, ``summary.json`` and the disparity cache under
``cache/`` (reused by a later run with the same depth checkpoint and the same input; a sequence cached from another
input, by its fingerprint, is recomputed). With ``rotation_fallback="classical"`` (the default) AD-VO's motions are
combined with the classical tracker's (`advo.pipeline.classical.fallback`), and ``summary.json`` counts what the
fallback did (``rotation_fallback_pairs``, ``rotation_blended_pairs``, ``redirected_pairs``, ``length_blended_pairs``,
``tracked_pairs``, ``tracker_failed_pairs``, ``tracker_static_pairs``: `advo.pipeline.classical.fallback_combine.combine_motions`);
``"none"`` keeps AD-VO's alone (the paper's method).
"""
from __future__ import annotations

import logging
import os
import time
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path

import numpy as np

from advo.depth.engine.checkpoint import load_checkpoint
from advo.depth.engine.device import resolve_device
from advo.depth.engine.precision import resolve_precision
from advo.depth.engine.ranges import check_ranges
from advo.depth.errors import InputError
from advo.depth.inference import DisparityPredictor
from advo.depth.rig import training_rig
from advo.pipeline.cache import CacheConfig, DisparityCache
from advo.pipeline.cache import main as cache_main
from advo.pipeline.cache.provenance import warn_mismatches
from advo.pipeline.classical import background
from advo.pipeline.classical.fallback import classical_fallback, read_road
from advo.pipeline.classical.fallback_config import RotationFallbackConfig
from advo.pipeline.classical.fallback_tracking import spans_to_track
from advo.pipeline.cloud.config import CloudConfig
from advo.pipeline.data.camera_height import camera_height
from advo.pipeline.data.inputs import open_input
from advo.pipeline.data.kitti import CameraImages
from advo.pipeline.plots import import_ahead
from advo.pipeline.stages.run_outputs import path_length, publish_run
from advo.pipeline.weights import shipped
from advo.vo.inference import PosePredictor

log = logging.getLogger(__name__)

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
    # Godard's flip-and-blend, as in the cache the shipped AD-VO is trained on: the depth net twice per frame
    post_process: bool = True
    # read each frame pair both ways and average (time-symmetric AD-VO nets, `advo.vo.inference`); None: as the VO
    # checkpoint was trained
    vo_symmetric: bool | None = None
    # "classical": AD-VO's motions combined with the classical tracker's (`advo.pipeline.classical.fallback`);
    # "none": AD-VO alone
    rotation_fallback: str = "classical"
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
    if not conf.input:
        raise InputError("run: no input given")
    device = resolve_device(conf.device)  # a bad --device or --precision fails before any work
    precision = resolve_precision(conf.precision, device, inference=True)  # int8: the depth net; AD-VO stays float
    out = Path(conf.out)
    # Both checkpoints are checked before anything is written: a broken one must not cost the depth stage.
    depth_ckpt = Path(conf.depth_ckpt) if conf.depth_ckpt else shipped("depth.pt")
    # read once here; its net is built (finite weights checked) once the tracker's worker runs, then handed to the cache
    depth_state = load_checkpoint(depth_ckpt, kind="depth")
    # The rig (depth.rig): the disparity encodes the depth net's TRAINING baseline, so metric depth is
    # (fx / W of this input's camera) * (--baseline, else the checkpoint's training rig, else the input's
    # own stereo pair) / disparity. Image folders and videos get that baseline as their virtual camera 3.
    meta = depth_state.get("meta")
    trained = training_rig(meta if isinstance(meta, dict) else None)
    seq = open_input(conf.input, seq=conf.seq, intrinsics=conf.intrinsics,
                     baseline=conf.baseline if conf.baseline is not None else (trained or {}).get("baseline_m"),
                     calib_file=conf.calib, work_dir=out, max_frames=conf.max_frames)
    if len(seq) < 2:
        raise InputError(f"{conf.input}: {len(seq)} frame(s); the trajectory needs at least 2")
    cam = seq.camera(conf.cam)
    if conf.rotation_fallback == "classical":  # the road scale's height, recorded in run_config.yaml and summary.json
        g = conf.fallback.ground
        try:
            height, source = camera_height(getattr(seq, "path", conf.input), g.camera_height,
                                           g.camera_height_source or "fallback.ground.camera_height")
        except InputError as exc:
            if conf.fallback.scale_source != "depth":
                raise
            height, source = None, None  # only the summary's road/depth ratio needs it: that one is left out
            log.warning("%s; summary.json gets no road-to-depth scale ratio", exc)
        conf = replace(conf, fallback=replace(conf.fallback, ground=replace(g, camera_height=height,
                                                                           camera_height_source=source)))
    baseline, baseline_from = seq.calib.disparity_baseline(cam, conf.baseline, trained, str(depth_ckpt))
    log.info("metric scale: stereo baseline %.4f m (%s)", baseline, baseline_from)
    vo_ckpt = Path(conf.vo_ckpt) if conf.vo_ckpt else shipped("vo.pt")
    # int8 is the depth net's; AD-VO (a small share of the arithmetic) runs in the float precision auto picks here
    vo_precision = resolve_precision("auto", device) if precision.name == "int8" else precision
    predictor = PosePredictor.from_checkpoint(vo_ckpt, device=device, precision=vo_precision, symmetric=conf.vo_symmetric)
    conf = replace(conf, depth_ckpt=str(depth_ckpt), vo_ckpt=str(vo_ckpt), cam=cam, precision=precision.name,
                   vo_symmetric=predictor.symmetric)  # saved resolved
    if predictor.input_kind != "disparity":
        raise InputError(f"{vo_ckpt}: a {predictor.input_kind!r}-input VO checkpoint; `advo run` needs a disparity-input (AD-VO / D-VO) one")
    frames, calib = CameraImages(seq, cam), seq.calib
    timings: dict[str, float] = {}
    counts: dict[str, int] = {}
    depth_scale = None
    with _background_tracking(conf, seq, cam) as tracking:  # the tracker starts here, the net is built beside it
        depth_net = DisparityPredictor.from_state(depth_state, depth_ckpt, device, conf.post_process, precision)
        del depth_state
        if conf.write_cloud:  # cloud settings that cannot work at the net's size fail before the depth stage
            conf.cloud.check_input(depth_net.input_size)
        out.mkdir(parents=True, exist_ok=True)  # both checkpoints checked: nothing was written before
        # Stage 1+2: disparity of every frame, cached on disk under the output (reused when present).
        t0 = time.perf_counter()
        cache_conf = CacheConfig(ckpt=str(depth_ckpt), data=str(seq.path), seqs=(seq.name,), out=str(out / "cache"),
                                 cams=(cam,), post_process=conf.post_process, batch_size=conf.batch_size, device=conf.device,
                                 precision=precision.name, workers=_decode_workers())
        shared = background.SharedCores(depth_net, tracking)  # one net thread fewer while the tracker runs
        try:
            cache_dir = cache_main(cache_conf, predictor=shared, sequences=[seq], on_changed_input="recompute",  # the run owns OUT/cache
                                   worker_start="spawn" if tracking is not None else None)  # no fork beside the tracker's thread
        finally:
            shared.restore()
        del shared, depth_net  # the net's memory (an int8 net's runtime: a few hundred MB) back before the cloud's peak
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
        if conf.rotation_fallback == "classical":
            t0 = time.perf_counter()
            if tracking is not None and tracking.running:  # the run waits for it (a cached or fast depth stage):
                tracking.widen(os.cpu_count() or 1)  # it takes every core from here on
                if conf.plot:
                    import_ahead()  # and the pictures' import is done meanwhile
            whole_drive = tracking.steps() if tracking is not None else None  # waits for the worker thread
            poses, counts, depth_scale = classical_fallback(poses, frames, disparity, K=calib.K(cam), T_cam_cam0=calib.T_cam_cam0(cam),
                                               image_size=calib.image_size(cam), fx_over_width=calib.fx_over_width(cam),
                                               baseline=baseline, conf=conf.fallback, whole_drive=whole_drive,
                                               road=tracking.then_result if tracking is not None else None)
            del whole_drive  # the tracks of every pair: not kept through the cloud's peak
            _timed(timings, "fallback_s", t0)  # beyond the depth and VO stages: the wait for the tracker included
            if tracking is not None:
                timings["tracking_s"] = tracking.seconds  # the worker's own time, beside the depth net

    summary = {"input": str(conf.input), "frames": len(seq), "precision": precision.name,
               "vo_precision": predictor.precision.name, "device": str(device),
               "baseline_m": baseline, "baseline_from": baseline_from, "path_length_m": path_length(poses),
               "timings": timings, "outputs": [], "cache": str(cache_dir), "vo_input_mismatches": input_mismatches,
               **counts}
    disparity.release_pages()  # the fallback read every map; the cloud reads a third of them again
    # the cloud at the trajectory's scale: with the road's, each frame's depth times the factor its steps took
    if depth_scale is not None:
        disparity = ScaledMaps(disparity, 1.0 / depth_scale)
    finals = publish_run(out, seq, cam, poses, disparity, baseline, conf, summary)
    log.info("advo run: %d frames, %.1f m estimated path; wrote %s", len(seq), summary["path_length_m"],
             ", ".join(p.name for p in finals))
    return out


class ScaledMaps:
    """N lazy maps (``len()`` and ``[i]``), map i times ``factors[i]``: disparity over a depth factor."""

    def __init__(self, maps, factors: np.ndarray):
        if len(factors) != len(maps):
            raise ValueError(f"ScaledMaps: {len(maps)} maps and {len(factors)} factors")
        self.maps, self.factors = maps, np.asarray(factors, dtype=np.float64)

    def __len__(self) -> int:
        return len(self.maps)

    def __getitem__(self, i: int):
        m = self.maps[i]
        return m * m.dtype.type(self.factors[i]) if self.factors[i] != 1.0 else m


def _decode_workers() -> int:
    """Image-decoding workers for the run's cache: one where a core is left beside the net's threads; none on two
    cores or fewer, where a worker process only contends with them."""
    return 1 if (os.cpu_count() or 1) > 2 else 0


@contextmanager
def _background_tracking(conf: RunConfig, seq, cam: int):
    """`advo.pipeline.classical.background.BackgroundSteps` (looked up when called) of camera ``cam`` over the whole
    drive when the fallback tracks every pair (known before the depth: `spans_to_track`), else None; stopped on
    leaving, so a failed stage leaves no worker behind."""
    early = spans_to_track(conf.fallback, len(seq)) if conf.rotation_fallback == "classical" else None
    tracking = None
    with background.opencv_threads():  # the worker tracks with one OpenCV thread
        if early is not None:  # the road read in the worker too, on the steps it tracked (beside the depth net)
            road = partial(read_road, K=seq.calib.K(cam), T_cam_cam0=seq.calib.T_cam_cam0(cam), conf=conf.fallback)
            tracking = background.BackgroundSteps(background.RecentFrames(CameraImages(seq, cam)), seq.calib.K(cam),
                                                  conf.fallback.tracker, then=road if conf.fallback.length_blend > 0 else None)
        try:
            yield tracking
        finally:
            if tracking is not None:
                tracking.cancel()
