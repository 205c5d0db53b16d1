"""Horizontal (epipolar) image warping by a disparity map: Godard's 1-D bilinear sampler.

A rectified stereo pair differs only along image rows, so the left image is reconstructed by
sampling the right image at ``x - d_left(x)`` and the right image by sampling the left one at
``x + d_right(x)``. Disparities here are FRACTIONS OF IMAGE WIDTH (the network's native output), so a
disparity ``d`` moves the sample by exactly ``d * W`` pixels. Samples falling outside the image take
the value of the nearest border column (Godard's ``'border'`` wrap mode).

Built on `kornia.geometry.transform.remap` (pixel maps, ``align_corners=True``), which is
``grid_sample`` underneath and differentiable in both the image and the disparity.
"""
from __future__ import annotations

import torch
from kornia.geometry.transform import remap


def shift_horizontally(image: torch.Tensor, offset: torch.Tensor) -> torch.Tensor:
    """Sample ``image`` at ``(x + offset * W, y)`` for every output pixel ``(x, y)``.

    image: (B, C, H, W); offset: (B, 1, H, W) fraction of width. Returns (B, C, H, W).
    """
    if image.ndim != 4 or offset.ndim != 4 or offset.shape[1] != 1:
        raise ValueError(f"expected image (B,C,H,W) and offset (B,1,H,W), got {tuple(image.shape)} and {tuple(offset.shape)}")
    if offset.shape[0] != image.shape[0] or offset.shape[-2:] != image.shape[-2:]:
        raise ValueError(f"offset {tuple(offset.shape)} does not match image {tuple(image.shape)}")
    if not offset.is_floating_point():
        offset = offset.to(image.dtype if image.is_floating_point() else torch.get_default_dtype())
    batch, _, height, width = image.shape
    xs = torch.arange(width, device=image.device, dtype=offset.dtype).view(1, 1, width)
    ys = torch.arange(height, device=image.device, dtype=offset.dtype).view(1, height, 1)
    map_x = xs + offset[:, 0] * width
    map_y = ys.expand(batch, height, width)
    # grid_sample needs image and grid of one dtype (AMP may hand a half image with a float grid).
    return remap(image.to(map_x.dtype), map_x, map_y, mode="bilinear", padding_mode="border", align_corners=True)


def reconstruct_left(right: torch.Tensor, disp_left: torch.Tensor) -> torch.Tensor:
    """Left view synthesised from the right one: ``right(x - d_left * W)``. Shapes as `shift_horizontally`."""
    return shift_horizontally(right, -disp_left)


def reconstruct_right(left: torch.Tensor, disp_right: torch.Tensor) -> torch.Tensor:
    """Right view synthesised from the left one: ``left(x + d_right * W)``. Shapes as `shift_horizontally`."""
    return shift_horizontally(left, disp_right)
