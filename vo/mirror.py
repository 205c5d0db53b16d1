"""Frames mirrored left-right about the camera's principal point, the image side of `advo.vo.geometry.mirror_motion`.

A plain flip (``x.flip(-1)``) mirrors about the image centre. It shows the mirrored world only to a camera
whose principal point lies at the centre. KITTI's lies 1 % of the width left of it (cx = 607 of 1241 px),
so a plain flip is the mirrored world seen by a camera yawed by about 2 degrees (twice the offset over fx):
every forward step gains a sideways part of 3.5 % of its length, which the mirrored motion does not have.
Mirroring about the principal point's column removes that. ``axis`` is the column as a fraction of the
width, ``(cx + 0.5) / W`` for a pixel-index cx (`principal_axis`); 0.5 is the centre and a plain flip.
"""
from __future__ import annotations

import torch

from advo.depth.errors import InputError


def principal_axis(cx: float, width: int) -> float:
    """The principal point's column as a fraction of the width: pixel-index cx (pixel centres at integers)."""
    if width < 1:
        raise ValueError(f"principal_axis: width {width} < 1")
    return (float(cx) + 0.5) / width


def check_axis(axis: float, what: str) -> float:
    """``axis`` as a float, or an `InputError` (``what`` names it) when it lies outside the middle half of
    the width (0.25..0.75): most of a frame mirrored about such a column would be its edge."""
    if not 0.25 <= float(axis) <= 0.75:
        raise InputError(f"{what} {float(axis):.3f}: not within the middle half of the width (0.25..0.75), "
                         "so most of a mirrored frame would be its edge")
    return float(axis)


def mirror_frames(x: torch.Tensor, axis: float = 0.5) -> torch.Tensor:
    """(..., W) -> (..., W): each row mirrored about the column at ``axis`` x W (fraction of the width).

    Output column u reads input position 2 axis W - 1 - u, linearly interpolated; positions past an edge
    read the edge column (a few columns at KITTI's offset). axis 0.5 is exactly ``x.flip(-1)``.
    """
    width = x.shape[-1]
    check_axis(axis, "mirror_frames: axis")
    if axis == 0.5:
        return x.flip(-1)
    src = (2 * axis * width - 1 - torch.arange(width, dtype=torch.float64, device=x.device)).clamp(0, width - 1)
    lo = src.floor().long()
    hi = (lo + 1).clamp(max=width - 1)
    w = (src - lo).to(x.dtype)
    return x[..., lo] * (1 - w) + x[..., hi] * w
