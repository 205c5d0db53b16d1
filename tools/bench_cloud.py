#!/usr/bin/env python
"""Accuracy of a point cloud against the exact one on the synthetic world.

The reference is the cloud of the synthetic world's exact depth (depth_2/) under the ground-truth
poses. A cloud from predicted / noisy depth (or any PLY, e.g. the one `advo run` wrote) is compared
with it:

- ``p2s``: point-to-surface distance, |n . (p - q)| to the nearest reference point q with the
  reference's normal n (the reference is sampled at its voxel size, so point-to-point distances have a
  floor of about half a voxel even for a perfect cloud); points farther than ``gap`` metres from every
  reference point count with their full distance;
- ``p2p``: open3d's compute_point_cloud_distance (nearest reference point);
- ``completeness``: the same p2s the other way round (reference to cloud): holes show up there.
Each as median / mean / 90th percentile in metres.

    from advo.pipeline.cloud.accuracy import cloud_distance      # the metric (library)
    from tools.bench_cloud import exact_cloud                 # the reference of a synthetic sequence
    ref = exact_cloud("data/synth", "09")
    print(cloud_distance(my_cloud, ref))

Command line (prints one JSON object):
    python tools/bench_cloud.py --data data/synth --seq 09 --noise 0.05         # simulated net depth
    python tools/bench_cloud.py --data data/synth --seq 09 --cache cache        # cached predictions
    python tools/bench_cloud.py --data data/synth --seq 09 --cloud runs/09/cloud.ply --poses gt
Only frames ``--start .. --start + --frames`` are used (default: all), every ``--stride``-th.

``--time N`` times the stage instead (no reference, no accuracy): build_cloud + write_cloud as
`advo run` calls them, N times, min wall and CPU seconds; ``--against REV`` times pipeline/cloud of git
revision REV too, interleaved in the same process, and reports the ratio. E.g. what `advo run` does
on its own output (every 3rd frame, its cache and trajectory):
    python tools/bench_cloud.py --data D --seq 00 --cache runs/00/cache --poses runs/00/trajectory.txt \
        --stride 3 --time 3 --against HEAD
"""
from __future__ import annotations

import argparse
import importlib
import inspect
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


class NoisyDepth:
    """Exact depth made to look like a network's: disparity blurred over ``blur`` px (edges smear into
    the background, as Monodepth's do) and multiplied by (1 + N(0, sigma)) per frame-wide smooth field."""

    def __init__(self, depths, sigma: float = 0.05, blur: int = 5, seed: int = 0):
        self.depths, self.sigma, self.blur, self.seed = depths, sigma, blur, seed

    def __len__(self) -> int:
        return len(self.depths)

    def __getitem__(self, i: int) -> np.ndarray:
        import cv2

        d = np.asarray(self.depths[i], dtype=np.float32)
        inv = np.where(d > 0, 1.0 / np.maximum(d, 1e-6), 0).astype(np.float32)
        if self.blur > 1:
            inv = cv2.blur(inv, (self.blur, self.blur))
        rng = np.random.default_rng((self.seed, i))
        h, w = d.shape
        coarse = rng.normal(0, self.sigma, (max(2, h // 16), max(2, w // 16))).astype(np.float32)
        inv *= 1 + cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC)
        return np.where(inv > 0, 1.0 / np.maximum(inv, 1e-6), 0).astype(np.float32)


def _open(data: str, seq_name: str | None, cam: int):
    from advo.pipeline.stages.export_ply import _ExactDepth, _intrinsics
    from advo.pipeline.data.kitti import CameraImages as _Images
    from advo.pipeline.data.kitti import open_sequence

    seq = open_sequence(data, seq_name)
    return seq, _Images(seq, cam), _ExactDepth(seq, cam), _intrinsics(seq, cam)


# the reference's statistical outlier removal (Open3D): k neighbours, points beyond mean + std_ratio * std go
REFERENCE_OUTLIER_NEIGHBORS, REFERENCE_OUTLIER_STD = 20, 2.0


def exact_cloud(data: str, seq: str | None = None, conf=None, start: int = 0, frames: int | None = None, cam: int = 2,
                outlier_neighbors: int = 0):
    """The reference: exact depth + ground-truth poses of frames start..start+frames (CloudConfig ``conf``;
    default: every 2nd frame, 0.05 m voxels), then Open3D's statistical outlier removal with
    ``outlier_neighbors`` neighbours (0: none)."""
    from advo.pipeline.cloud import CloudConfig, build_cloud
    from advo.pipeline.data.kitti import FrameSpan

    conf = conf or CloudConfig(voxel_size=0.05)
    s, images, depths, K = _open(data, seq, cam)
    stop = len(s) if frames is None else min(len(s), start + frames)
    cloud = build_cloud(FrameSpan(images, start, stop), s.poses[start:stop], K, depths=FrameSpan(depths, start, stop),
                        T_cam_cam0=s.calib.T_cam_cam0(cam), conf=conf, progress=False).cloud
    if outlier_neighbors > 0 and len(cloud.points) > outlier_neighbors:
        cloud, _ = cloud.remove_statistical_outlier(nb_neighbors=outlier_neighbors, std_ratio=REFERENCE_OUTLIER_STD)
    return cloud


def renamed_source(src: str, name: str) -> str:
    """A `pipeline/cloud` module's source with its imports of its own package pointed at package ``name`` and
    the other rooms at the installed ``advo.*`` (sources from before the one namespace import ``pipeline.*``,
    ``depth.*`` and ``vo.*`` at the top level)."""
    import re

    src = re.sub(r"\b(?:advo\.)?pipeline\.cloud\b", name, src)
    return re.sub(r"^(\s*(?:from|import)\s+)(pipeline|depth|vo)\b", r"\1advo.\2", src, flags=re.M)


def cloud_at_revision(rev: str, into: Path):
    """pipeline/cloud as of git revision ``rev``, importable as its own package (a copy under ``into``
    with its ``advo.pipeline.cloud`` imports renamed): returns (build_cloud, write_cloud, CloudConfig)."""
    name = "cloud_" + "".join(c if c.isalnum() else "_" for c in rev)
    files = subprocess.run(["git", "ls-tree", "--name-only", f"{rev}:pipeline/cloud"], cwd=ROOT,
                           check=True, capture_output=True, text=True).stdout.split()
    (into / name).mkdir(parents=True, exist_ok=True)
    for f in (f for f in files if f.endswith(".py")):
        src = subprocess.run(["git", "show", f"{rev}:pipeline/cloud/{f}"], cwd=ROOT, check=True,
                             capture_output=True, text=True).stdout
        (into / name / f).write_text(renamed_source(src, name))
    sys.path.insert(0, str(into))
    build = importlib.import_module(f"{name}.build")
    return build.build_cloud, build.write_cloud, importlib.import_module(f"{name}.config").CloudConfig


def time_stage(impls: dict, images, poses, K, kw: dict, conf_fields: dict, repeat: int, out: Path) -> dict:
    """Min wall and CPU seconds (all threads) of build_cloud and write_cloud per implementation, runs
    interleaved (a shared machine's load then hits every implementation alike; CPU seconds vary less)."""
    keys = ("build_s", "write_s", "total_s", "total_cpu_s")
    best = {name: dict.fromkeys(keys, float("inf")) for name in impls}
    for _ in range(repeat):
        for name, (build_cloud, write_cloud, CloudConfig) in impls.items():
            # as advo run calls it: the grid streamed into the file, where the revision has that
            streamed = {"materialise": False} if "materialise" in inspect.signature(build_cloud).parameters else {}
            t0, c0 = time.perf_counter(), time.process_time()
            res = build_cloud(images, poses, K, conf=CloudConfig(**conf_fields), progress=False, **kw, **streamed)
            t1 = time.perf_counter()
            write_cloud(res, out / f"{name}.ply")
            t2, c2 = time.perf_counter(), time.process_time()
            b = best[name]
            for k, v in zip(keys, (t1 - t0, t2 - t1, t2 - t0, c2 - c0)):
                b[k] = min(b[k], v)
            b.update(res.stats)
    for b in best.values():
        b["frames_per_s"] = b["frames"] / b["total_s"]
        for k in (*keys, "frames_per_s"):
            b[k] = round(b[k], 3)
    return best


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True)
    ap.add_argument("--seq")
    ap.add_argument("--cam", type=int, default=2)
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--noise", type=float, help="simulate network depth: relative disparity noise (e.g. 0.05)")
    src.add_argument("--cache", help="disparity cache from `advo cache`")
    src.add_argument("--cloud", help="a PLY to measure (e.g. advo run's cloud.ply)")
    ap.add_argument("--poses", default="gt", help="trajectory for --noise/--cache clouds (default: gt)")
    ap.add_argument("--blur", type=int, default=5, help="--noise: disparity blur in px (default 5)")
    ap.add_argument("--start", type=int, default=0)
    ap.add_argument("--frames", type=int)
    ap.add_argument("--stride", type=int, default=2)
    ap.add_argument("--voxel", type=float, default=0.1, help="voxel of the measured cloud (reference: half)")
    ap.add_argument("--min-voxel-neighbors", type=int, default=1, help="isolated-voxel filter: occupied neighbours a voxel needs (0: off; default 1)")
    ap.add_argument("--time", type=int, metavar="N", help="time the stage N times (min) instead of measuring accuracy")
    ap.add_argument("--against", metavar="REV", help="--time: also time pipeline/cloud of git revision REV")
    args = ap.parse_args(argv)
    from advo.pipeline.cli import disable_numpy_hugepage_advice

    disable_numpy_hugepage_advice()  # as the advo command does: timings of what users run
    if args.time is not None and args.cloud:
        ap.error("--time builds the cloud: give --noise or --cache, not --cloud")

    import dataclasses

    import open3d as o3d

    from advo.pipeline.cloud import CloudConfig, build_cloud
    from advo.pipeline.cloud.accuracy import cloud_distance

    t0 = time.perf_counter()
    conf = CloudConfig(stride=args.stride, voxel_size=args.voxel, min_voxel_neighbors=args.min_voxel_neighbors)
    if args.time is not None:
        return _time_main(args, conf)
    # the reference has its own filters whatever the measured cloud uses: one yardstick for every setting
    ref_conf = dataclasses.replace(conf, voxel_size=args.voxel / 2, min_voxel_neighbors=0)
    ref = exact_cloud(args.data, args.seq, ref_conf, args.start, args.frames, args.cam, REFERENCE_OUTLIER_NEIGHBORS)
    s, images, depths, K = _open(args.data, args.seq, args.cam)
    stop = len(s) if args.frames is None else min(len(s), args.start + args.frames)
    if args.cloud:
        cloud = o3d.io.read_point_cloud(args.cloud)
        what = args.cloud
    else:
        images, poses, K, kw, what, stop = _inputs(args, s, images, depths, K)
        cloud = build_cloud(images, poses, K, conf=conf, progress=False, **kw).cloud
    res = {"sequence": s.name, "frames": [args.start, stop], "stride": args.stride, "cloud": what,
           "poses": None if args.cloud else args.poses} | cloud_distance(cloud, ref)
    res["wall_s"] = round(time.perf_counter() - t0, 2)
    print(json.dumps(res, indent=2))
    return 0


def _inputs(args, s, images, depths, K):
    """build_cloud's (images, poses, K, keyword arguments, description) for --noise / --cache."""
    from advo.pipeline.data.kitti import FrameSpan
    from advo.pipeline.stages.export_ply import load_trajectory

    stop = len(s) if args.frames is None else min(len(s), args.start + args.frames)
    poses, _ = load_trajectory(args.poses, s)
    kw = dict(T_cam_cam0=s.calib.T_cam_cam0(args.cam))
    if args.noise is not None:
        kw["depths"] = FrameSpan(NoisyDepth(depths, args.noise, args.blur), args.start, stop)
        what = f"exact depth, disparity blur {args.blur} px, noise {args.noise:.0%}"
    else:
        from advo.pipeline.cache import DisparityCache

        from advo.depth.rig import choose_baseline

        cache = DisparityCache(args.cache)
        kw["disparities"] = FrameSpan(cache.sequence(s.name, args.cam), args.start, stop)
        # the rule of depth.rig: the cache's training rig, else the sequence's own stereo pair
        kw["baseline"] = choose_baseline(None, cache.training_rig, s.calib.stereo_baseline(args.cam))[0]
        what = f"cache {args.cache}"
    return FrameSpan(images, args.start, stop), poses[args.start:stop], K, kw, what, stop


def _time_main(args, conf) -> int:
    import dataclasses

    import open3d  # noqa: F401  (imported once, outside the timings)

    from advo.pipeline.cloud import build_cloud, write_cloud
    from advo.pipeline.cloud.config import CloudConfig

    s, images, depths, K = _open(args.data, args.seq, args.cam)
    images, poses, K, kw, what, stop = _inputs(args, s, images, depths, K)
    with tempfile.TemporaryDirectory(prefix="bench_cloud_") as tmp:
        impls = {"current": (build_cloud, write_cloud, CloudConfig)}
        if args.against:
            impls[args.against] = cloud_at_revision(args.against, Path(tmp) / "rev")
        fields = {f.name: getattr(conf, f.name) for f in dataclasses.fields(conf)}
        res = {"sequence": s.name, "frames": [args.start, stop], "stride": args.stride, "cloud": what,
               "poses": args.poses, "repeat": args.time}
        res |= time_stage(impls, images, poses, K, kw, fields, args.time, Path(tmp))
    if args.against:
        for k in ("total_s", "total_cpu_s"):
            res[f"ratio_{k}"] = round(res[args.against][k] / res["current"][k], 2)  # > 1: current is faster
    print(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
