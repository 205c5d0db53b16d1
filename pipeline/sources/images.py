"""The non-disparity inputs of the AD-VO ablations, read from KITTI-layout images (`advo.pipeline.data.kitti`).

- `RGBFrames(seq, size)`: a `advo.vo.sources.FrameSequence`, ``frames[i]`` -> float32 (3, H, W) RGB in [0, 1]
  at ``size`` = (W, H) (OpenCV area resize), for the RGB-VO row.
- `FlowPairs(seq, size)`: a `advo.vo.sources.PairSequence`, ``flows.pair(i, j)`` -> float32 (2, H, W): dense
  optical flow from frame i to frame j (OpenCV Farneback on the grey images at ``size``), both
  components divided by the width W, computed on the fly - the P-CNN / Flowdometry-style input.

Farneback parameters (`FARNEBACK`): pyramid scale 0.5, 4 levels, window 15, 3 iterations, polynomial
neighbourhood 5 with sigma 1.2 (OpenCV's sample values, one more level for the larger motion of the
skip pair). At 320 x 96 one flow costs a few milliseconds on one core.
"""
from __future__ import annotations

from collections import OrderedDict

import numpy as np

from advo.pipeline.sources.stream import SequenceStream

FARNEBACK = {"pyr_scale": 0.5, "levels": 4, "winsize": 15, "iterations": 3, "poly_n": 5, "poly_sigma": 1.2, "flags": 0}


def _resized(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    import cv2

    w, h = size
    if image.shape[:2] == (h, w):
        return image
    return cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA)


class RGBFrames(SequenceStream):
    """Camera ``cam`` of a `advo.pipeline.data.kitti.Sequence` as float32 (3, H, W) in [0, 1] at ``size``."""

    def __init__(self, seq, size: tuple[int, int], cam: int = 2):
        super().__init__(seq, size, cam)

    def __getitem__(self, i: int) -> np.ndarray:
        rgb = _resized(self.kitti.image(i, self.cam), self.size)
        return np.ascontiguousarray(rgb.transpose(2, 0, 1), dtype=np.float32) / np.float32(255.0)


class FlowPairs(SequenceStream):
    """Farneback flow of frame pairs of a `advo.pipeline.data.kitti.Sequence` at ``size``: (2, H, W) / W."""

    def __init__(self, seq, size: tuple[int, int], cam: int = 2, keep: int = 4):
        super().__init__(seq, size, cam)
        self._grey: OrderedDict[int, np.ndarray] = OrderedDict()
        self._keep = keep  # frames reused by the overlapping pairs of a triple / a sequence sweep

    def grey(self, i: int) -> np.ndarray:
        import cv2

        if i in self._grey:
            self._grey.move_to_end(i)
            return self._grey[i]
        img = cv2.cvtColor(_resized(self.kitti.image(i, self.cam), self.size), cv2.COLOR_RGB2GRAY)
        self._grey[i] = img
        while len(self._grey) > self._keep:
            self._grey.popitem(last=False)
        return img

    def pair(self, i: int, j: int) -> np.ndarray:
        import cv2

        flow = cv2.calcOpticalFlowFarneback(self.grey(i), self.grey(j), None, **FARNEBACK)
        return np.ascontiguousarray(flow.transpose(2, 0, 1), dtype=np.float32) / np.float32(self.size[0])
