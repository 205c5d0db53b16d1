"""Godard's training objective summed over the scales and both views.

Per scale s (0 = full resolution), with the images area-resized to that scale's disparity size::

    C_s = appearance(left, left_est) + appearance(right, right_est)
        + smoothness_weight / 2**s * (smooth(d_l, left) + smooth(d_r, right))
        + lr_weight * (|d_l - warp(d_r)| + |d_r - warp(d_l)|)

and the loss is the sum over scales. Defaults are Godard's (alpha 0.85, smoothness 0.1, lr 1.0).

``full_resolution`` (Monodepth2's finding, Godard et al. 2019, off by default): each scale's disparity
is bilinearly upsampled to the input size and the appearance and left-right terms are computed there,
on the full-resolution images, so that low-resolution scales no longer fit low-resolution images (the
source of holes and texture-copy artefacts); the smoothness term stays at each scale's resolution.
It costs the full-resolution photometric work once per scale.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from advo.depth.losses.appearance import appearance_loss
from advo.depth.losses.consistency import lr_consistency_loss
from advo.depth.losses.smoothness import smoothness_loss
from advo.depth.warp import reconstruct_left, reconstruct_right


@dataclass(frozen=True)
class LossConfig:
    alpha_ssim: float = 0.85  # weight of the SSIM term in the appearance loss (the rest is L1)
    smoothness_weight: float = 0.1  # divided by 2**scale
    lr_weight: float = 1.0
    full_resolution: bool = False  # appearance + consistency at the input size for every scale (Monodepth2)


def resize_to(image: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Area-resize (B, C, H, W) to ``size`` = (h, w); unchanged when already that size."""
    if tuple(image.shape[-2:]) == tuple(size):
        return image
    return F.interpolate(image, size=size, mode="area")


def scale_loss(left: torch.Tensor, right: torch.Tensor, disp: torch.Tensor, scale: int, conf: LossConfig) -> dict[str, torch.Tensor]:
    """Loss terms of one scale. left, right: (B, 3, H, W) at that scale; disp: (B, 2, H, W) (left, right).

    Returns {"appearance", "smoothness", "consistency"} scalars, already weighted.
    """
    return {**photometric_terms(left, right, disp, conf), "smoothness": smoothness_term(left, right, disp, scale, conf)}


def _check(left: torch.Tensor, right: torch.Tensor, disp: torch.Tensor) -> None:
    if disp.ndim != 4 or disp.shape[1] != 2 or disp.shape[-2:] != left.shape[-2:] or left.shape != right.shape:
        raise ValueError(f"expected left/right (B,3,H,W) and disp (B,2,H,W) of one size, got {tuple(left.shape)}, {tuple(right.shape)}, {tuple(disp.shape)}")


def photometric_terms(left: torch.Tensor, right: torch.Tensor, disp: torch.Tensor, conf: LossConfig) -> dict[str, torch.Tensor]:
    """{"appearance", "consistency"} (weighted) of both views; images and disp (B, 2, H, W) of one size."""
    _check(left, right, disp)
    disp_l, disp_r = disp[:, 0:1], disp[:, 1:2]
    left_est = reconstruct_left(right, disp_l)
    right_est = reconstruct_right(left, disp_r)
    appearance = appearance_loss(left_est, left, conf.alpha_ssim) + appearance_loss(right_est, right, conf.alpha_ssim)
    return {"appearance": appearance, "consistency": conf.lr_weight * lr_consistency_loss(disp_l, disp_r)}


def smoothness_term(left: torch.Tensor, right: torch.Tensor, disp: torch.Tensor, scale: int, conf: LossConfig) -> torch.Tensor:
    """Edge-aware smoothness of both views, weighted by smoothness_weight / 2**scale; shapes as `scale_loss`."""
    _check(left, right, disp)
    smooth = smoothness_loss(disp[:, 0:1], left) + smoothness_loss(disp[:, 1:2], right)
    return conf.smoothness_weight / 2**scale * smooth


def monodepth_loss(left: torch.Tensor, right: torch.Tensor, disps: list[torch.Tensor], conf: LossConfig = LossConfig()) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Total loss over all scales. left, right: (B, 3, H, W) in [0, 1]; disps: per scale (B, 2, h_s, w_s).

    Computed in float32 whatever the network's precision (SSIM's E[x^2] - E[x]^2 is fragile in fp16).
    Returns (loss, {"appearance", "smoothness", "consistency", "total"}: detached 0-d tensors summed over
    scales; tensors, not floats, so that a CUDA step does not wait for the device to log them).
    """
    left, right = left.float(), right.float()
    totals: dict[str, torch.Tensor] = {}
    full = tuple(left.shape[-2:])
    for scale, disp in enumerate(disps):
        size, disp = tuple(disp.shape[-2:]), disp.float()
        small_left, small_right = resize_to(left, size), resize_to(right, size)
        if conf.full_resolution and size != full:
            upsampled = F.interpolate(disp, size=full, mode="bilinear", align_corners=False)
            terms = {**photometric_terms(left, right, upsampled, conf),
                     "smoothness": smoothness_term(small_left, small_right, disp, scale, conf)}
        else:
            terms = scale_loss(small_left, small_right, disp, scale, conf)
        for name, value in terms.items():
            totals[name] = totals[name] + value if name in totals else value
    loss = totals["appearance"] + totals["smoothness"] + totals["consistency"]
    parts = {name: value.detach() for name, value in totals.items()}
    parts["total"] = loss.detach()
    return loss, parts
