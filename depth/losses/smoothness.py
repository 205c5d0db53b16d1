"""Edge-aware disparity smoothness (Godard et al. 2017, Eq. 3).

``mean(|dx d| * exp(-|dx I|)) + mean(|dy d| * exp(-|dy I|))`` with forward differences and the image
gradient magnitude averaged over colour channels, so disparity may jump where the image has edges.
Godard's released code, through a list slice, only applied the x term; this follows the paper and
uses both.
"""
from __future__ import annotations

import torch


def gradient_x(t: torch.Tensor) -> torch.Tensor:
    """Forward difference along width: (B, C, H, W) -> (B, C, H, W-1)."""
    return t[..., :, :-1] - t[..., :, 1:]


def gradient_y(t: torch.Tensor) -> torch.Tensor:
    """Forward difference along height: (B, C, H, W) -> (B, C, H-1, W)."""
    return t[..., :-1, :] - t[..., 1:, :]


def smoothness_loss(disp: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
    """Scalar edge-aware smoothness. disp: (B, 1, H, W); image: (B, C, H, W)."""
    if disp.ndim != 4 or disp.shape[1] != 1 or image.ndim != 4 or disp.shape[-2:] != image.shape[-2:] or disp.shape[0] != image.shape[0]:
        raise ValueError(f"expected disp (B,1,H,W) and image (B,C,H,W) of one size, got {tuple(disp.shape)} and {tuple(image.shape)}")
    weight_x = torch.exp(-gradient_x(image).abs().mean(1, keepdim=True))
    weight_y = torch.exp(-gradient_y(image).abs().mean(1, keepdim=True))
    return (gradient_x(disp).abs() * weight_x).mean() + (gradient_y(disp).abs() * weight_y).mean()
