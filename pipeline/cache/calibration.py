"""The int8 depth net's calibration: the ranges its checkpoint carries, else a fixed sample of frames spread over every
sequence and camera of a cache.

Quantized on whatever batch came first, the net's activation ranges would depend on where a run starts (a dark
tunnel at frame 0 clips every later frame), on which rank it runs, and on where a resumed run picks up. The same
sequences and cameras always give the same frames here, on every rank.
"""
from __future__ import annotations

import math

import numpy as np
import torch

from advo.depth.errors import InputError
from advo.pipeline.cache.frames import FrameDataset
from advo.pipeline.cache.int8_store import Int8Store

CALIBRATION_FRAMES = 8  # about this many in all, at least one per sequence and camera (docs/experiments.md)


def calibration_frames(lengths: list[int], total: int = CALIBRATION_FRAMES) -> list[list[int]]:
    """Frame indices per (sequence, camera) stream of ``lengths`` frames: evenly spaced, first and last included,
    ``ceil(total / streams)`` per stream (fewer in a shorter stream)."""
    per = max(1, math.ceil(total / max(1, len(lengths))))
    return [sorted({int(round(v)) for v in np.linspace(0, n - 1, min(per, n))}) if n else [] for n in lengths]


def calibrate_int8(predictor, sequences: list, cams: tuple[int, ...], input_size: tuple[int, int],
                   store: Int8Store | None | str = "default") -> None:
    """Quantize ``predictor`` (precision int8, not yet calibrated) on the ranges its checkpoint carries (measured on its
    training frames), else on `calibration_frames` of ``sequences`` x ``cams``, mirrored too when it post-processes
    (the net then also reads the flipped frames). ``store``: where its ranges and converted graph are kept between
    runs ("default": `Int8Store.default`; None: nowhere)."""
    from advo.depth.quantize import stored_in

    ranges = getattr(predictor, "int8_ranges", None)
    with stored_in(Int8Store.default() if store == "default" else store):
        predictor.calibrate(ranges if ranges is not None else
                            calibration_images(sequences, cams, input_size, getattr(predictor, "post_process", False)))


def quantize_on_checkpoint_ranges(predictor, store: Int8Store | None | str = "default") -> None:
    """A predictor of precision int8 whose checkpoint carries ranges, quantized now with the store's converted net
    (the stages that are not the cache's: depth eval, depth predict); any other left as it is (an int8 one without
    ranges calibrates on its first batch)."""
    if getattr(predictor, "int8_ranges", None) is not None and getattr(predictor, "int8", False) is None:
        calibrate_int8(predictor, [], (), predictor.input_size, store)


def calibration_images(sequences: list, cams: tuple[int, ...], input_size: tuple[int, int], mirrored: bool,
                       total: int = CALIBRATION_FRAMES) -> torch.Tensor:
    """(N, 3, H, W) float RGB in [0, 1] at ``input_size`` (W, H): `calibration_frames` (about ``total``) of
    ``sequences`` x ``cams`` as the cache reads them, and their mirror images after them with ``mirrored``."""
    streams = [(seq, cam) for seq in sequences for cam in cams]
    images = []
    for (seq, cam), frames in zip(streams, calibration_frames([len(seq) for seq, _ in streams], total)):
        data = FrameDataset(seq, cam, input_size)
        for i in frames:
            _, image = data[i]
            if isinstance(image, str):
                raise InputError(image)
            images.append(image)
    x = torch.stack(images)
    return torch.cat([x, x.flip(-1)], 0) if mirrored else x
