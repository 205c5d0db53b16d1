"""Godard's stereo-pair augmentation, on batches of tensors (so it runs on the training device).

- flip-and-swap (probability ``flip_p``): the new left view is the mirrored right view and the new
  right view the mirrored left one, which is again a valid rectified pair;
- photometric (probability ``photometric_p``; Godard draws ONE coin for the whole group): gamma
  ``x ** g``, brightness ``* b`` and per-channel colour ``* c`` with the same g, b, c for both views,
  then clip to [0, 1].

Random numbers come from an explicit CPU `torch.Generator`, so the trainer can make them a function of
(seed, epoch, step, rank) and a resumed run draws exactly what an uninterrupted one would.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class AugmentConfig:
    flip_p: float = 0.5
    photometric_p: float = 0.5
    gamma: tuple[float, float] = (0.8, 1.2)
    brightness: tuple[float, float] = (0.5, 2.0)
    color: tuple[float, float] = (0.8, 1.2)

    def __post_init__(self) -> None:
        from advo.depth.errors import InputError

        for key in ("flip_p", "photometric_p"):
            if not 0.0 <= getattr(self, key) <= 1.0:  # also refuses NaN
                raise InputError(f"augment.{key} must lie in [0, 1], got {getattr(self, key)}")


def flip_and_swap(left: torch.Tensor, right: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Where ``mask`` (B,) is true: left' = mirror(right), right' = mirror(left). left, right: (B, C, H, W)."""
    m = mask.view(-1, 1, 1, 1).to(left.device)
    new_left = torch.where(m, right.flip(-1), left)
    new_right = torch.where(m, left.flip(-1), right)
    return new_left, new_right


def photometric(image: torch.Tensor, gamma: torch.Tensor, brightness: torch.Tensor, color: torch.Tensor) -> torch.Tensor:
    """``clip(image ** gamma * brightness * color, 0, 1)``. image: (B, 3, H, W); gamma, brightness: (B,); color: (B, 3)."""
    if image.ndim != 4 or image.shape[1] != 3 or color.shape != (image.shape[0], 3):
        raise ValueError(f"expected image (B,3,H,W) and color (B,3), got {tuple(image.shape)} and {tuple(color.shape)}")
    g = gamma.view(-1, 1, 1, 1)
    b = brightness.view(-1, 1, 1, 1)
    c = color.view(-1, 3, 1, 1)
    return torch.clamp(image.clamp_min(0) ** g * b * c, 0, 1)


def uniform(low_high: tuple[float, float], shape: tuple[int, ...], generator: torch.Generator) -> torch.Tensor:
    low, high = low_high
    return low + (high - low) * torch.rand(shape, generator=generator)


def augment_pair(left: torch.Tensor, right: torch.Tensor, conf: AugmentConfig, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Augment a batch of stereo pairs. left, right: (B, 3, H, W) in [0, 1]; returns the same shapes."""
    if left.shape != right.shape or left.ndim != 4:
        raise ValueError(f"left {tuple(left.shape)} and right {tuple(right.shape)} must be one (B,3,H,W) shape")
    batch = left.shape[0]
    flip = torch.rand(batch, generator=generator) < conf.flip_p
    do_photo = torch.rand(batch, generator=generator) < conf.photometric_p
    gamma = uniform(conf.gamma, (batch,), generator)
    brightness = uniform(conf.brightness, (batch,), generator)
    color = uniform(conf.color, (batch, 3), generator)
    # Identity parameters for the samples whose coin said no.
    gamma = torch.where(do_photo, gamma, torch.ones_like(gamma))
    brightness = torch.where(do_photo, brightness, torch.ones_like(brightness))
    color = torch.where(do_photo.view(-1, 1), color, torch.ones_like(color))
    left, right = flip_and_swap(left, right, flip)
    dev = dict(device=left.device, dtype=left.dtype)
    gamma, brightness, color = gamma.to(**dev), brightness.to(**dev), color.to(**dev)
    return photometric(left, gamma, brightness, color), photometric(right, gamma, brightness, color)
