"""What `advo run` writes at the top of its output folder, and how it publishes it.

The outputs are written into a staging folder ``OUT/.run.<pid>.tmp/`` and moved over together at the end
(`publish_run`, `advo.pipeline.data.outputs.publish_outputs`): a run that fails leaves the previous run's outputs
untouched, and one that succeeds never leaves another run's metrics.json or cloud.ply beside its trajectory (a file
no run wrote is kept). summary.json is moved last: it marks a complete set.
"""
from __future__ import annotations

import json
import shutil
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Callable

import numpy as np

from advo.depth.engine.atomic import atomic_write_text, remove_stale_temps, temp_prefix
from advo.depth.engine.config import save_config
from advo.pipeline.cloud.build import build_cloud
from advo.pipeline.cloud.build import write_cloud as write_ply
from advo.pipeline.cloud.config import CloudConfig
from advo.pipeline.cloud.picture import picture_sample, save_cloud_picture
from advo.pipeline.data.kitti import CameraImages
from advo.pipeline.data.outputs import publish_outputs
from advo.pipeline.plots.odometry import plot_estimate, plot_trajectory
from advo.pipeline.stages.evaluate import metrics_json
from advo.vo import devkit
from advo.vo.pose_io import write_kitti_poses, write_tum

# Every file `advo run` writes at the top of OUT (the cache and decoded frames live in subfolders).
CLOUD_READERS = 2  # the cloud's reader threads: it runs last, when the depth net and the tracker have left both cores
RUN_OUTPUTS = ("trajectory.txt", "trajectory_tum.txt", "trajectory.png", "metrics.json", "cloud.ply", "cloud.png", "mesh.ply",
               "run_config.yaml", "summary.json")


def publish_run(out: Path, seq, cam: int, poses: np.ndarray, disparity, baseline: float, conf, summary: dict) -> list[Path]:
    """Write every output of a run of ``conf`` (a `RunConfig`) on ``seq`` into a staging folder, then move them into
    ``out``; ``summary`` (a dict, its ``timings`` completed here) becomes summary.json. poses (N, 4, 4) T_w_cam0;
    disparity: the N maps of camera ``cam``. Returns the published paths."""
    stage = staging_dir(out)
    # The pictures are drawn in one thread (one matplotlib figure at a time) from the end of the cloud's build on,
    # beside the writing of cloud.ply: not beside the build, whose readers and accumulation need the interpreter's
    # lock that matplotlib's import holds for most of its half second.
    pool = ThreadPoolExecutor(1, thread_name_prefix="plot")
    plotted: list = []
    try:
        def draw_trajectory() -> None:
            if conf.plot:
                plotted.append(pool.submit(plot_xz, stage / "trajectory.png", seq, poses))

        written = write_trajectory(stage, seq, poses)
        if seq.poses is not None:
            written.append(write_metrics(stage, seq, poses))
        if conf.write_cloud:
            t0 = time.perf_counter()
            written += write_cloud(stage, seq, cam, poses, disparity, conf.cloud, baseline, pool if conf.plot else None,
                                   after_build=draw_trajectory)
            summary["timings"]["cloud_s"] = round(time.perf_counter() - t0, 3)
        else:
            draw_trajectory()
        if plotted:
            written.insert(2, plotted[0].result())  # after trajectory.txt and trajectory_tum.txt, as always
        finals = [out / p.name for p in written] + [out / "run_config.yaml", out / "summary.json"]
        summary["outputs"] = [str(p) for p in finals[:-2]]
        save_config(conf, stage / "run_config.yaml")
        atomic_write_text(stage / "summary.json", json.dumps(summary, indent=2) + "\n")
        publish_outputs(stage, out, RUN_OUTPUTS)  # summary.json last; only the previous run's files removed
    finally:
        pool.shutdown(wait=True)  # a failed cloud still waits for the picture before the staging folder goes
        shutil.rmtree(stage, ignore_errors=True)
    return finals


def staging_dir(out: Path) -> Path:
    """``OUT/.run.<pid>.tmp/``, after removing the staging folders of runs killed mid-write."""
    remove_stale_temps(out / "run")
    stage = out / f"{temp_prefix(out / 'run')}tmp"
    shutil.rmtree(stage, ignore_errors=True)
    stage.mkdir(parents=True)
    return stage


def path_length(poses: np.ndarray) -> float:
    """Length (m) of the path through the positions of poses (N, 4, 4)."""
    return float(np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1).sum())


def write_trajectory(out: Path, seq, poses: np.ndarray) -> list[Path]:
    """trajectory.txt (KITTI) and trajectory_tum.txt (trajectory.png: `plot_xz`, drawn beside the cloud)."""
    written = [write_kitti_poses(out / "trajectory.txt", poses)]
    stamps = seq.timestamps if seq.timestamps is not None else np.arange(len(poses)) * 0.1  # KITTI's 10 Hz
    written.append(write_tum(out / "trajectory_tum.txt", poses, stamps))
    return written


def plot_xz(path: Path, seq, poses: np.ndarray) -> Path:
    if seq.poses is not None:
        gt = np.linalg.inv(seq.poses[0]) @ seq.poses  # the estimate starts at the identity
        return plot_trajectory(path, seq.name, gt, {"advo": poses})
    return plot_estimate(path, seq.name, poses)  # no ground truth: the estimate alone, labelled as such


def write_metrics(out: Path, seq, poses: np.ndarray) -> Path:
    """metrics.json in `advo eval --json`'s schema, against the sequence's ground truth."""
    gt = np.linalg.inv(seq.poses[0]) @ seq.poses  # the estimate starts at the identity
    doc = metrics_json({seq.name: devkit.evaluate_sequence(gt, poses)})
    path = out / "metrics.json"
    atomic_write_text(path, json.dumps(doc, indent=2, allow_nan=False) + "\n")
    return path


def write_cloud(out: Path, seq, cam: int, poses: np.ndarray, disparity, conf: CloudConfig, baseline: float,
                pictures: ThreadPoolExecutor | None = None, after_build: Callable[[], None] | None = None) -> list[Path]:
    """cloud.ply (+ mesh.ply) and, with ``pictures`` (the executor that draws, after what it was given before),
    cloud.png; returns the paths written. ``baseline``: the one the disparity encodes (the rule of `advo.depth.rig`);
    ``after_build``: called once the cloud is built, before anything is written."""
    calib = seq.calib
    # the run's frames (image files) and maps (a memmapped cache) may be read from two threads at once
    # kept as its grid and streamed into the file: a long drive's points are never held whole beside it
    result = build_cloud(CameraImages(seq, cam), poses, calib.K(cam), disparities=disparity, baseline=baseline,
                         T_cam_cam0=calib.T_cam_cam0(cam), conf=conf, readers=CLOUD_READERS, materialise=False)
    if after_build is not None:
        after_build()
    drawn = None
    if pictures is not None:  # drawn beside the writing of the file
        grid = result.grid
        sample = picture_sample(len(grid))  # the points the picture draws, and only those, taken out of the grid
        # poses are T_w_cam0, so their translations are the camera-0 centres in the cloud's world frame
        drawn = pictures.submit(save_cloud_picture, out / "cloud.png", grid.means("xyz", sample), grid.means("rgb", sample),
                                poses[:, :3, 3], title=f"advo run: {seq.name}", total=len(grid))
    mesh_path = out / "mesh.ply" if conf.mesh else None
    written = [write_ply(result, out / "cloud.ply", mesh_path)] + ([mesh_path] if result.mesh is not None else [])
    if drawn is not None:
        written.append(drawn.result())
    return written
