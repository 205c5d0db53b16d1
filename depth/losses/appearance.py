"""Photometric (appearance matching) loss: ``alpha * mean((1 - SSIM) / 2) + (1 - alpha) * mean(|x - y|)``.

Godard et al. 2017, Eq. 2, alpha = 0.85. As in his code, the SSIM term is averaged over the
(H-2, W-2) valid windows and the L1 term over all pixels.
"""
from __future__ import annotations

import torch

from advo.depth.losses.ssim import ssim_dissimilarity


def appearance_loss(estimate: torch.Tensor, target: torch.Tensor, alpha: float = 0.85) -> torch.Tensor:
    """Scalar appearance loss of a reconstructed view. estimate, target: (B, C, H, W)."""
    if estimate.shape != target.shape:
        raise ValueError(f"estimate {tuple(estimate.shape)} and target {tuple(target.shape)} differ in shape")
    l1 = (estimate - target).abs().mean()
    ssim = ssim_dissimilarity(estimate, target).mean()
    return alpha * ssim + (1 - alpha) * l1
