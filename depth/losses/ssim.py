"""Godard's SSIM: statistics over a 3x3 BOX window without padding ("VALID"), C1 = 0.01^2, C2 = 0.03^2.

`kornia.metrics.ssim` weights its window with a Gaussian and pads the border, which gives different
numbers, so this module writes Godard's version. His code takes the five window means with
``avg_pool2d(3, 1, VALID)``; here they are one depthwise convolution with a 1/9 box kernel over the
five stacked maps (channels_last), the same numbers (to float rounding) and faster on the CPU.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

C1 = 0.01**2
C2 = 0.03**2


def box_mean3(t: torch.Tensor) -> torch.Tensor:
    """Mean over every 3x3 window without padding, per channel: (B, C, H, W) -> (B, C, H-2, W-2)."""
    kernel = torch.full((t.shape[1], 1, 3, 3), 1.0 / 9.0, dtype=t.dtype, device=t.device)
    # oneDNN's depthwise convolution is ~5x faster forward (2x with backward) in NHWC than in NCHW on
    # the CPU (same numbers); the result goes back to NCHW for the elementwise SSIM terms.
    return F.conv2d(t.contiguous(memory_format=torch.channels_last), kernel, groups=t.shape[1]).contiguous()


def ssim_map(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """SSIM index per 3x3 window. x, y: (B, C, H, W) with H, W >= 3 -> (B, C, H-2, W-2).

    Variances are population variances over the 9 window values (E[x^2] - E[x]^2), as in Godard.
    """
    if x.shape != y.shape or x.ndim != 4:
        raise ValueError(f"expected two (B,C,H,W) tensors of one shape, got {tuple(x.shape)} and {tuple(y.shape)}")
    if x.shape[-1] < 3 or x.shape[-2] < 3:
        raise ValueError(f"SSIM needs H, W >= 3, got {tuple(x.shape)}")
    mu_x, mu_y, xx, yy, xy = box_mean3(torch.cat([x, y, x * x, y * y, x * y], 1)).chunk(5, 1)
    # sigma_x + sigma_y = (xx + yy) - (mu_x^2 + mu_y^2) and sigma_xy = xy - mu_x mu_y: each product once
    mu_xy = mu_x * mu_y
    mu_sq = mu_x * mu_x + mu_y * mu_y
    numerator = (2 * mu_xy + C1) * (2 * (xy - mu_xy) + C2)
    denominator = (mu_sq + C1) * (xx + yy - mu_sq + C2)
    return numerator / denominator


def ssim_dissimilarity(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Godard's SSIM loss map ``clip((1 - SSIM) / 2, 0, 1)``: 0 for identical windows. Shapes as `ssim_map`."""
    return torch.clamp((1 - ssim_map(x, y)) / 2, 0, 1)
