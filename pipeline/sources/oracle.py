"""Oracle disparity: the synthetic world's exact depth as a `advo.vo.sources.DisparitySource` (upper bound).

    source = OracleDisparity("synth-root", size=(320, 96))
    seq = source.sequence("09")            # len(seq), seq.shape == (96, 320)
    d = seq[0]                             # float32 (96, 320), disparity as a fraction of image width

disparity_frac = (fx / W) * B / depth (`advo.depth.rig.depth_to_disparity`) with fx, W of the camera's
calibration and B the baseline of the camera and its stereo partner (`Calib.stereo_baseline`: 2-3 for
the colour cameras), 0 where the depth is 0 (sky, no surface).

Resizing to ``size`` is a masked area average: each output pixel averages the disparity of the valid
(depth > 0) input pixels it covers and is 0 (sky) when fewer than half of them are valid. So the sky
stays exactly 0, no disparity is invented at the skyline by mixing with the sky's 0, and thin
structures are averaged rather than aliased (as nearest-neighbour would). Disparity, being inverse
depth, is the right quantity to average.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from advo.depth.rig import depth_to_disparity, stereo_partner
from advo.depth.errors import InputError
from advo.pipeline.data.kitti import open_sequence
from advo.pipeline.sources.stream import SequenceStream


def resize_disparity(disp: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Masked area resize of (H, W) disparity to ``size`` = (W, H); see the module docstring."""
    import cv2

    w, h = size
    if disp.shape == (h, w):
        return disp.astype(np.float32, copy=False)
    valid = (disp > 0).astype(np.float32)
    num = cv2.resize(disp.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA)
    den = cv2.resize(valid, (w, h), interpolation=cv2.INTER_AREA)
    out = np.zeros((h, w), np.float32)
    keep = den >= 0.5
    out[keep] = num[keep] / den[keep]
    return out


class OracleSequence(SequenceStream):
    """`advo.vo.sources.FrameSequence` of one sequence: ``seq[i]`` -> float32 (H, W) exact disparity."""

    def __init__(self, seq, size: tuple[int, int] | None, cam: int):
        super().__init__(seq, size, cam)
        self.fx_over_w = seq.calib.fx_over_width(cam)
        partner = stereo_partner(cam)
        self.baseline = seq.calib.stereo_baseline(cam)
        if self.baseline <= 0:
            raise InputError(f"{seq.path}: stereo baseline {self.baseline} m from the calibration; oracle disparity needs "
                             f"cameras {min(cam, partner)} and {max(cam, partner)}")
        if seq.depth(0, cam) is None:
            raise InputError(f"{seq.path}: no exact depth for camera {cam} (depth_{cam}/); the oracle needs the synthetic world")

    def __getitem__(self, i: int) -> np.ndarray:
        depth = self.kitti.depth(i, self.cam)
        if depth is None:
            raise InputError(f"{self.kitti.path}: frame {i} has no depth_{self.cam} file")
        return resize_disparity(depth_to_disparity(depth, self.fx_over_w, self.baseline), self.size)


class OracleDisparity:
    """Disparity from exact depth of a KITTI-layout root written by ``advo synth`` (odometry or raw layout)."""

    def __init__(self, data_root: str | os.PathLike, size: tuple[int, int] | None = None, cam: int = 2):
        self.root = Path(data_root)
        if not self.root.is_dir():
            raise InputError(f"{self.root}: no such data root for the oracle disparity")
        self.size, self.cam = size, cam

    def sequence(self, name: str) -> OracleSequence:
        return OracleSequence(open_sequence(self.root, name), self.size, self.cam)
