"""The cache's interface backed by the live depth network, so AD-VO can run without a cache.

    source = LiveDisparity("depth.pt", "data/kitti", size=(512, 256))
    seq = source.sequence("09"); len(seq); seq.shape; seq[i] -> float32 (H, W)

Frames go through the same `advo.pipeline.cache.frames.disparity_batch` as ``advo cache`` (same resize,
same network call, same float16 rounding unless ``round_fp16=False``), so the live source and a cache
built from the same checkpoint give the same values. A small LRU keeps the last frames: VO reads frame i twice
(pairs (i-1, i) and (i, i+1)).
"""
from __future__ import annotations

import os
from collections import OrderedDict
from pathlib import Path

import numpy as np
import torch

from advo.depth.engine.device import resolve_device
from advo.depth.errors import InputError
from advo.pipeline.cache.frames import disparity_batch, prepare_image
from advo.pipeline.cache.model import Predictor, load_predictor


class LiveSequence:
    def __init__(self, source: "LiveDisparity", seq, cam: int):
        self.source, self.seq, self.cam, self.name = source, seq, cam, seq.name
        self._lru: OrderedDict[int, np.ndarray] = OrderedDict()

    def __len__(self) -> int:
        return len(self.seq)

    @property
    def shape(self) -> tuple[int, int]:
        width, height = self.source.size
        return height, width

    def _frames(self, indices: list[int]) -> np.ndarray:
        missing = [i for i in dict.fromkeys(indices) if i not in self._lru]
        for start in range(0, len(missing), self.source.batch_size):
            batch = missing[start:start + self.source.batch_size]
            images = torch.stack([prepare_image(self.seq.image(i, self.cam), self.source.input_size,
                                                str(self.seq.image_path(i, self.cam))) for i in batch])
            for i, disp in zip(batch, self.source.infer(images)):
                self._lru[i] = disp
                while len(self._lru) > self.source.keep:
                    self._lru.popitem(last=False)
        out = np.empty((len(indices), *self.shape), dtype=np.float32)
        for k, i in enumerate(indices):
            if i in self._lru:
                self._lru.move_to_end(i)
                out[k] = self._lru[i]
            else:  # more frames asked at once than the LRU keeps
                out[k] = self._frames([i])[0]
        return out

    def __getitem__(self, index) -> np.ndarray:
        n = len(self)
        if isinstance(index, (int, np.integer)):
            i = int(index)
            if not -n <= i < n:
                raise IndexError(f"frame {i} out of range for sequence {self.name} ({n} frames)")
            return self._frames([i % n])[0]
        if isinstance(index, slice):
            return self._frames(list(range(n))[index])
        index = np.asarray(index)
        if index.dtype == bool or not np.issubdtype(index.dtype, np.integer) or index.ndim != 1:
            raise TypeError(f"index frames by int, slice or a 1-D integer array, got {index.dtype} {index.shape}")
        if index.size and not (-n <= index.min() and index.max() < n):
            raise IndexError(f"frame index out of range for sequence {self.name} ({n} frames)")
        return self._frames([int(i) % n for i in index])

    def __iter__(self):
        for i in range(len(self)):
            yield self[i]


class LiveDisparity:
    """``sequence(name) -> LiveSequence``: disparities computed on demand by the depth network.

    ``model``: a depth checkpoint path or an object with ``input_size`` and ``predict`` (a
    `DisparityPredictor`). ``size``: returned (W, H); None = the network's size.
    """

    def __init__(self, model: str | os.PathLike | Predictor, data_root: str | os.PathLike,
                 size: tuple[int, int] | None = None, cam: int = 2, device: str = "auto",
                 post_process: bool = True, batch_size: int = 8, keep: int = 16, round_fp16: bool = True,
                 channels_last: bool = True, precision: str = "auto"):
        self.device = resolve_device(device)
        if isinstance(model, (str, os.PathLike)):
            from advo.depth.engine.precision import resolve_precision

            model = load_predictor(model, self.device, post_process, resolve_precision(precision, self.device, channels_last, inference=True))
        self.predictor = model
        self.input_size = tuple(int(v) for v in model.input_size)
        self.size = tuple(int(v) for v in (size or self.input_size))
        self.data_root, self.cam, self.batch_size = Path(data_root), int(cam), max(1, int(batch_size))
        self.keep, self.round_fp16 = max(1, int(keep)), round_fp16

    @property
    def training_rig(self) -> dict | None:
        """The rig the network was trained on (`advo.depth.rig.training_rig` of its checkpoint's meta), or None."""
        from advo.depth.rig import training_rig

        return training_rig(getattr(self.predictor, "meta", None))

    def infer(self, images: torch.Tensor) -> np.ndarray:
        """float (B, 3, H_in, W_in) from `prepare_image` -> float32 (B, H, W)."""
        with torch.inference_mode():
            disp = disparity_batch(self.predictor.predict, images, self.size, self.device, half=self.round_fp16)
        return disp.numpy().astype(np.float32, copy=False)

    def sequence(self, name: str, cam: int | None = None) -> LiveSequence:
        from advo.pipeline.data.kitti import open_sequence

        cam = self.cam if cam is None else int(cam)
        seq = open_sequence(self.data_root, name)
        if not seq.has_camera(cam):
            raise InputError(f"{self.data_root}: sequence {name} has no camera {cam} (image_{cam})")
        return LiveSequence(self, seq, cam)
