"""Where the VO nets' inputs come from: `VOInputs` and the source a net of each input kind reads.

By the net's input kind (`open_frames`):
- disparity: ``cache`` (a disparity cache of ``advo cache``, `advo.pipeline.cache.DisparityCache`) or
  ``oracle`` (exact depth of a synthetic root, `advo.pipeline.sources.oracle`);
- rgb, flow: the images of camera ``cam`` under ``data`` (`advo.pipeline.sources.images`).
Poses (training only, `load_poses`): ``poses/NN.txt`` under ``poses`` if given, else the sequence's own
(``data``, else ``oracle``). Timestamps for TUM (`timestamps`): the sequence's ``times.txt`` when a root
is known, else 10 Hz.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from advo.depth.errors import InputError

log = logging.getLogger(__name__)

KITTI_RATE_HZ = 10.0


@dataclass(frozen=True)
class VOInputs:
    data: str | None = None  # KITTI-layout root (images for rgb/flow nets; poses, times)
    cache: str | None = None  # disparity cache folder (advo cache)
    oracle: str | None = None  # synthetic-world root: disparity from exact depth
    poses: str | None = None  # folder of NN.txt ground-truth poses (overrides the roots' poses)
    cam: int = 2

    def root(self) -> str | None:
        """The KITTI-layout root that holds images, poses and times (data, else oracle)."""
        return self.data or self.oracle


def open_frames(kind: str, name: str, inputs: VOInputs, size: tuple[int, int]):
    """The `advo.vo.sources` sequence of ``name`` that a net of input ``kind`` reads."""
    if kind == "disparity":
        if inputs.cache and inputs.oracle:
            raise InputError("give either --cache or --oracle for a disparity net, not both")
        if inputs.cache:
            from advo.pipeline.cache import DisparityCache

            return DisparityCache(inputs.cache).sequence(name, inputs.cam)
        if inputs.oracle:
            from advo.pipeline.sources.oracle import OracleDisparity

            return OracleDisparity(inputs.oracle, size, inputs.cam).sequence(name)
        raise InputError("a disparity net needs --cache CACHE_DIR (advo cache) or --oracle SYNTH_ROOT")
    if not inputs.data:
        raise InputError(f"an {kind} net reads images: give --data ROOT (KITTI layout)")
    from advo.pipeline.data.kitti import open_sequence
    from advo.pipeline.sources.images import FlowPairs, RGBFrames

    seq = open_sequence(inputs.data, name)
    if not seq.has_camera(inputs.cam):
        raise InputError(f"{seq.path}: no images of camera {inputs.cam}")
    return RGBFrames(seq, size, inputs.cam) if kind == "rgb" else FlowPairs(seq, size, inputs.cam)


def load_poses(name: str, inputs: VOInputs) -> np.ndarray:
    """(N, 4, 4) ground-truth T_w_cam0 of sequence ``name``."""
    if inputs.poses:
        from advo.vo.pose_io import read_kitti_poses

        return read_kitti_poses(Path(inputs.poses) / f"{name}.txt")
    root = inputs.root()
    if not root:
        raise InputError(f"sequence {name}: no ground-truth poses (give --data ROOT or --poses DIR)")
    from advo.pipeline.data.kitti import open_sequence

    seq = open_sequence(root, name)
    if seq.poses is None:
        raise InputError(f"{seq.path}: no ground-truth poses for sequence {name} (give --poses DIR)")
    return seq.poses


def timestamps(name: str, n: int, inputs: VOInputs) -> np.ndarray:
    """(n,) seconds of sequence ``name`` for TUM files: its ``times.txt`` when it has one of n rows, else 10 Hz."""
    root = inputs.root()
    if root:
        from advo.pipeline.data.kitti import open_sequence

        seq = open_sequence(root, name)
        if seq.timestamps is not None and len(seq.timestamps) == n:
            return np.asarray(seq.timestamps, dtype=np.float64)
    log.info("sequence %s: no times.txt, TUM timestamps at %g Hz", name, KITTI_RATE_HZ)
    return np.arange(n, dtype=np.float64) / KITTI_RATE_HZ
