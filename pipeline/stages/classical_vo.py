"""``advo baseline``: the classical VO (`advo.pipeline.classical`) on a KITTI-layout sequence on disk.

Writes ``OUT/<seq>.txt`` (KITTI rows), ``OUT/<seq>_tum.txt``, ``OUT/<seq>_baseline.yaml`` (config) and
``OUT/<seq>_baseline.json`` (counts). Scale "disparity" reads depth from a disparity cache (metres by
`advo.depth.rig` with the stereo baseline the disparities encode) or the synthetic world's exact depth; scale
"ground" the camera's height over the road (`advo.pipeline.data.camera_height`: given, the input's own or KITTI's),
recorded with its source in both the saved config and the counts.
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from advo.depth.errors import InputError
from advo.pipeline.classical.config import ClassicalVOConfig
from advo.pipeline.classical.odometry import classical_vo
from advo.pipeline.classical.scale import MetricDepths

log = logging.getLogger(__name__)


class _Frames:
    def __init__(self, seq, cam: int, what: str = "image"):
        self.seq, self.cam, self.what = seq, cam, what

    def __len__(self) -> int:
        return len(self.seq)

    def __getitem__(self, i: int):
        if self.what == "image":
            return self.seq.image(i, self.cam)
        d = self.seq.depth(i, self.cam)
        if d is None:
            raise InputError(f"{self.seq.path}: no exact depth for frame {i} (depth_{self.cam}/); --oracle needs the synthetic world")
        return d


def with_camera_height(conf: ClassicalVOConfig, sequence_dir) -> ClassicalVOConfig:
    """``conf`` with ``ground.camera_height`` and ``ground.camera_height_source`` resolved for the sequence in
    ``sequence_dir`` (a height already given keeps the source it came with, if one was recorded)."""
    import dataclasses

    from advo.pipeline.data.camera_height import camera_height

    height, source = camera_height(sequence_dir, conf.ground.camera_height, conf.ground.camera_height_source)
    log.info("camera height %.3f m (%s)", height, source)
    return dataclasses.replace(conf, ground=dataclasses.replace(conf.ground, camera_height=height,
                                                                camera_height_source=source))


def main(conf: ClassicalVOConfig) -> Path:
    """Run on a sequence on disk; writes OUT/<seq>.txt (KITTI rows), OUT/<seq>_tum.txt,
    OUT/<seq>_baseline.yaml (config) and OUT/<seq>_baseline.json (counts); returns the KITTI file."""
    import json

    from advo.depth.engine.atomic import atomic_write_text
    from advo.depth.engine.config import save_config
    from advo.pipeline.data.kitti import open_sequence
    from advo.vo.pose_io import write_kitti_poses, write_tum

    conf.check()
    if not conf.data:
        raise InputError("no --data given (a KITTI root or sequence folder)")
    seq = open_sequence(conf.data, conf.seq)
    cam = seq.camera(conf.cam)
    K = seq.calib.K(cam)
    H, W = seq.image(0, cam).shape[:2]
    if seq.calib.image_size(cam) != (W, H):
        from advo.depth.rig import scale_intrinsics

        K = scale_intrinsics(K, seq.calib.image_size(cam), (W, H))
    depths = None
    if conf.scale == "ground":
        conf = with_camera_height(conf, seq.path)
    elif conf.scale == "disparity":
        if conf.oracle:
            depths = _Frames(seq, cam, "depth")
        else:
            from advo.depth.rig import fx_over_width
            from advo.pipeline.cache import DisparityCache

            cache = DisparityCache(conf.cache)
            B, _ = seq.calib.disparity_baseline(cam, conf.baseline, cache.training_rig, str(cache.path))
            depths = MetricDepths(cache.sequence(seq.name, cam), fx_over_width(K, W), B)
    elif seq.poses is None:
        raise InputError(f"{seq.path}: sequence {seq.name} has no ground-truth poses for --scale gt; use --scale disparity")
    poses, stats = classical_vo(_Frames(seq, cam), K, conf, T_cam_cam0=seq.calib.T_cam_cam0(cam),
                                gt_poses=seq.poses, depths=depths)
    out = Path(conf.out)
    path = write_kitti_poses(out / f"{seq.name}.txt", poses)
    times = seq.timestamps if seq.timestamps is not None and len(seq.timestamps) == len(poses) else 0.1 * np.arange(len(poses))
    write_tum(out / f"{seq.name}_tum.txt", poses, times)
    save_config(conf, out / f"{seq.name}_baseline.yaml")
    atomic_write_text(out / f"{seq.name}_baseline.json", json.dumps(stats, indent=2) + "\n")
    log.info("%s: %d frames, %d ok, %d static, %d failed -> %s", seq.name, stats["frames"], stats["ok"], stats["static"],
             stats["failed"], path)
    return path
