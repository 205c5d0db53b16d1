"""Godard's post-processing: blend the disparity of an image with that of its mirror image.

The mirrored prediction has no occlusion artefact on the left image border (where the plain one
has its "ghost" ramp), so near the left border the mirrored map is used, near the right border the
plain one, and their mean elsewhere, with linear ramps 5 % of the width wide (Godard's
``post_process_disparity``).
"""
from __future__ import annotations

import torch


def edge_masks(height: int, width: int, device=None, dtype=torch.float32) -> tuple[torch.Tensor, torch.Tensor]:
    """Godard's ramps: l = 1 - clip(20 * (u - 0.05), 0, 1) over u = linspace(0, 1, W); r = mirror(l). Each (H, W)."""
    u = torch.linspace(0, 1, width, device=device, dtype=dtype).expand(height, width)
    left_mask = 1.0 - torch.clamp(20 * (u - 0.05), 0, 1)
    return left_mask, left_mask.flip(-1)


def post_process(disp: torch.Tensor, disp_of_flipped: torch.Tensor) -> torch.Tensor:
    """Blend ``disp`` (B, 1, H, W) with ``disp_of_flipped`` (the prediction for the mirrored image, still
    in mirrored coordinates), returning (B, 1, H, W)."""
    if disp.shape != disp_of_flipped.shape or disp.ndim != 4 or disp.shape[1] != 1:
        raise ValueError(f"expected two (B,1,H,W) disparities, got {tuple(disp.shape)} and {tuple(disp_of_flipped.shape)}")
    unflipped = disp_of_flipped.flip(-1)
    mean = 0.5 * (disp + unflipped)
    left_mask, right_mask = edge_masks(disp.shape[-2], disp.shape[-1], disp.device, disp.dtype)
    return right_mask * disp + left_mask * unflipped + (1.0 - left_mask - right_mask) * mean
