"""Stereo pairs for training the depth network, from KITTI sequences on disk.

`StereoPairDataset` reads rectified left/right frames of one or more `advo.pipeline.data.kitti.Sequence`s
(odometry layout ``image_2/image_3``, raw layout ``image_02/image_03``, or the synthetic world, which
is written in the odometry layout), resizes them to the training size with area interpolation and
returns the `advo.depth.train` Dataset contract: ``{"left": (3, H, W), "right": (3, H, W)}`` float32 RGB
in [0, 1]. Resizing keeps disparity as a fraction of width, so the labels-free loss is unaffected.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from advo.depth.errors import InputError
from advo.pipeline.data.kitti import Sequence, open_sequence, sequence_names

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class StereoDataConfig:
    root: str = ""  # KITTI odometry root (sequences/NN), raw root (DATE/DATE_drive_XXXX_sync), or one sequence folder
    sequences: tuple[str, ...] = ()  # e.g. ["00", "01"] or ["2011_09_26_drive_0001_sync"]; empty: every one under root
    cams: tuple[int, int] = (2, 3)  # left, right camera (0, 1 for the grey pair)
    stride: int = 1  # every stride-th frame
    max_frames: int | None = None  # per sequence, after the stride

    def __post_init__(self) -> None:
        if len(self.cams) != 2 or self.cams[0] == self.cams[1]:
            raise InputError(f"data.cams: need two different cameras, got {list(self.cams)}")
        if self.stride < 1 or (self.max_frames is not None and self.max_frames < 1):
            raise InputError("data.stride and data.max_frames must be >= 1")


def open_sequences(conf: StereoDataConfig) -> list[Sequence]:
    """The sequences ``conf`` names (InputError for a missing root, sequence or camera)."""
    if not conf.root:
        raise InputError("data.root: no training data given (a KITTI root or a synthetic world from `advo synth`)")
    root = Path(conf.root)
    if not root.is_dir():
        raise InputError(f"{root}: no such directory")
    names = list(conf.sequences)
    if not names:
        try:
            return [open_sequence(root)]  # a single sequence folder, or a root with one sequence
        except InputError:
            names = sequence_names(root)
            if not names:
                raise
    sequences = [open_sequence(root, name) for name in names]
    for seq in sequences:
        for cam in conf.cams:
            if not seq.has_camera(cam):
                raise InputError(f"{seq.path}: no images for camera {cam} (stereo training needs cameras {list(conf.cams)})")
    return sequences


def rig_meta(sequences: list[Sequence], cams: tuple[int, int] = (2, 3)) -> dict[str, float]:
    """The training rig as the checkpoint records it: mean stereo baseline (m) and fx / W (read back by
    `advo.depth.rig.training_rig`)."""
    baselines = np.array([s.calib.baseline(*cams) for s in sequences])
    fx_over_w = np.array([s.calib.fx_over_width(cams[0]) for s in sequences])
    if baselines.max() > 1.05 * baselines.min():
        log.warning("training sequences have different stereo baselines (%.3f..%.3f m): their disparities mean different depths",
                    baselines.min(), baselines.max())
    return {"baseline_m": float(baselines.mean()), "fx_over_width": float(fx_over_w.mean())}


class StereoPairDataset:
    """Rectified stereo pairs of ``sequences`` at ``size`` = (W, H); see the module docstring."""

    def __init__(self, sequences: list[Sequence], size: tuple[int, int], cams: tuple[int, int] = (2, 3),
                 stride: int = 1, max_frames: int | None = None) -> None:
        self.sequences = list(sequences)
        self.size = (int(size[0]), int(size[1]))
        self.cams = (int(cams[0]), int(cams[1]))
        self.index: list[tuple[int, int]] = []
        for s, seq in enumerate(self.sequences):
            frames = list(range(0, len(seq), stride))[:max_frames]
            self.index += [(s, i) for i in frames]

    @classmethod
    def from_config(cls, conf: StereoDataConfig, size: tuple[int, int]) -> "StereoPairDataset":
        return cls(open_sequences(conf), size, conf.cams, conf.stride, conf.max_frames)

    def __len__(self) -> int:
        return len(self.index)

    def _load(self, seq: Sequence, i: int, cam: int):
        import cv2
        import torch

        image = seq.image(i, cam)
        if (image.shape[1], image.shape[0]) != self.size:
            image = cv2.resize(image, self.size, interpolation=cv2.INTER_AREA)
        return torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1))).float().div_(255.0)

    def __getitem__(self, k: int) -> dict:
        s, i = self.index[k]
        seq = self.sequences[s]
        return {"left": self._load(seq, i, self.cams[0]), "right": self._load(seq, i, self.cams[1])}
