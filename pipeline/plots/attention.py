"""Attention maps of AD-VO as coloured overlays: one PNG per frame, ``DIR/%06d.png``.

The attention map (1/8 of the input size, values in 0..1) is upsampled bilinearly to the input size,
coloured with OpenCV's JET map (blue = 0, red = 1) and blended 50/50 over a picture of the input:
disparity as grey levels (0 .. 0.3 of the width -> black .. white), RGB as it is, flow in the usual
hue = direction, value = magnitude coding.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from advo.depth.engine.atomic import atomic_write_bytes

DISPARITY_RANGE = 0.3  # fraction of width shown as white


def input_picture(x: np.ndarray, kind: str) -> np.ndarray:
    """(C, H, W) net input in physical units -> (H, W, 3) uint8 BGR picture."""
    import cv2

    if kind == "disparity":
        grey = np.clip(x[0] / DISPARITY_RANGE, 0, 1) * 255
        return cv2.cvtColor(grey.astype(np.uint8), cv2.COLOR_GRAY2BGR)
    if kind == "rgb":
        return cv2.cvtColor((np.clip(x.transpose(1, 2, 0), 0, 1) * 255).astype(np.uint8), cv2.COLOR_RGB2BGR)
    mag, ang = cv2.cartToPolar(x[0].astype(np.float32), x[1].astype(np.float32))
    hsv = np.zeros((*x.shape[1:], 3), np.uint8)
    hsv[..., 0] = (ang * 90 / np.pi).astype(np.uint8)
    hsv[..., 1] = 255
    hsv[..., 2] = (np.clip(mag / max(float(mag.max()), 1e-6), 0, 1) * 255).astype(np.uint8)
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)


def overlay(x: np.ndarray, attention: np.ndarray, kind: str) -> np.ndarray:
    """Input (C, H, W) and attention (h, w) in 0..1 -> (H, W, 3) uint8 BGR overlay."""
    import cv2

    h, w = x.shape[1:]
    att = cv2.resize(attention.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)
    colour = cv2.applyColorMap((np.clip(att, 0, 1) * 255).astype(np.uint8), cv2.COLORMAP_JET)
    return cv2.addWeighted(input_picture(x, kind), 0.5, colour, 0.5, 0.0)


class AttentionWriter:
    """The ``on_attention`` callback of `advo.vo.inference.PosePredictor.run_sequence`: writes DIR/%06d.png."""

    def __init__(self, out_dir: str | os.PathLike, kind: str):
        self.out_dir, self.kind = Path(out_dir), kind
        self.out_dir.mkdir(parents=True, exist_ok=True)

    def __call__(self, index: int, x, attention) -> None:
        import cv2

        picture = overlay(np.asarray(x, dtype=np.float32), np.asarray(attention, dtype=np.float32)[0], self.kind)
        ok, png = cv2.imencode(".png", picture)
        if not ok:  # pragma: no cover - OpenCV cannot fail on a uint8 BGR image
            raise RuntimeError(f"PNG encoding of attention frame {index} failed")
        atomic_write_bytes(self.out_dir / f"{index:06d}.png", png.tobytes())
