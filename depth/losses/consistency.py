"""Left-right disparity consistency (Godard et al. 2017, Eq. 4).

The left disparity should equal the right disparity map sampled at ``x - d_left``, and the right one
the left map sampled at ``x + d_right``: ``mean(|d_l - warp(d_r)|) + mean(|d_r - warp(d_l)|)``.
"""
from __future__ import annotations

import torch

from advo.depth.warp import reconstruct_left, reconstruct_right


def lr_consistency_loss(disp_left: torch.Tensor, disp_right: torch.Tensor) -> torch.Tensor:
    """Scalar consistency loss of both views. disp_left, disp_right: (B, 1, H, W) fraction of width."""
    if disp_left.shape != disp_right.shape:
        raise ValueError(f"left {tuple(disp_left.shape)} and right {tuple(disp_right.shape)} disparities differ in shape")
    right_in_left = reconstruct_left(disp_right, disp_left)
    left_in_right = reconstruct_right(disp_left, disp_right)
    return (right_in_left - disp_left).abs().mean() + (left_in_right - disp_right).abs().mean()
