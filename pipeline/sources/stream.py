"""The base of the per-frame streams the VO nets read from one camera of a KITTI-layout sequence."""
from __future__ import annotations

from advo.pipeline.data.kitti import Sequence


class SequenceStream:
    """Base of the per-frame streams the VO nets read from one camera of a `Sequence` (oracle disparity,
    RGB, optical flow): ``len()``, ``name`` and ``shape`` (H, W) of the maps at ``size`` = (W, H)
    (None: the camera's calibrated image size)."""

    def __init__(self, seq: Sequence, size: tuple[int, int] | None, cam: int):
        self.kitti, self.cam, self.name = seq, cam, seq.name
        self.size = tuple(size) if size is not None else tuple(seq.calib.image_size(cam))

    def __len__(self) -> int:
        return len(self.kitti)

    @property
    def shape(self) -> tuple[int, int]:
        return self.size[1], self.size[0]
