"""Godard's decoder: nearest-upsample + conv, concatenate the encoder skip (and the coarser disparity),
conv; a disparity head ``max_disp * sigmoid(conv3x3)`` with 2 channels (left, right) at the 4 finest
levels.

Upsampling goes to the exact size of the skip it meets (not a blind x2), so inputs whose size is not
a multiple of the encoder's stride work too.

The disparity heads' biases start at ``init_disparity`` (default ``INIT_DISPARITY``, 0.03 of the width, a
typical KITTI value; Godard's code starts at 0.15, half of ``max_disparity``).
With Godard's zero bias every scale starts at 0.15 of the width, beyond nearly all scene points; at
small training sizes the finest scale then tends to stay stuck there (seen on the test world: coarse
scales converged, scale 0 stayed at ~0.18 while the truth was 0.008..0.08).
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from advo.depth.networks.encoders import conv_elu


INIT_DISPARITY = 0.03


def upsample_to(x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Nearest-neighbour resize of (B, C, h, w) to ``size`` (Godard's ``upsample_nn``)."""
    return F.interpolate(x, size=size, mode="nearest")


class DisparityDecoder(nn.Module):
    """Decoder over an encoder pyramid.

    enc_channels: channels of encoder levels 1..N; dec_channels: widths of decoder levels 0..N-1.
    forward(feats [f_1..f_N], image_size (H, W)) -> [disp_0, ..., disp_{S-1}], disp_s: (B, 2, h_s, w_s)
    with h_0 = H and level s the size of f_s; values in (0, max_disparity) as fractions of width.
    """

    def __init__(self, enc_channels: tuple[int, ...], dec_channels: tuple[int, ...], num_scales: int = 4, max_disparity: float = 0.3,
                 init_disparity: float = INIT_DISPARITY) -> None:
        super().__init__()
        levels = len(enc_channels)
        if len(dec_channels) != levels or not 1 <= num_scales <= levels:
            raise ValueError(f"need one decoder width per encoder level and 1 <= num_scales <= {levels}")
        self.num_scales = num_scales
        self.max_disparity = max_disparity
        self.upconvs = nn.ModuleList()
        self.iconvs = nn.ModuleList()
        self.disp_heads = nn.ModuleList()
        for level in range(levels):  # index = output level (0 = input resolution)
            below = enc_channels[-1] if level == levels - 1 else dec_channels[level + 1]
            skip = enc_channels[level - 1] if level >= 1 else 0
            coarser_disp = 2 if level < num_scales - 1 else 0
            self.upconvs.append(conv_elu(below, dec_channels[level], 3))
            self.iconvs.append(conv_elu(dec_channels[level] + skip + coarser_disp, dec_channels[level], 3))
            self.disp_heads.append(nn.Conv2d(dec_channels[level], 2, 3, 1, 1) if level < num_scales else nn.Identity())
        init = min(init_disparity, max_disparity / 2)
        for head in self.disp_heads[:num_scales]:
            nn.init.constant_(head.bias, math.log(init / (max_disparity - init)))  # sigmoid^-1(init / max)

    def forward(self, feats: list[torch.Tensor], image_size: tuple[int, int]) -> list[torch.Tensor]:
        if len(feats) != len(self.upconvs):
            raise ValueError(f"expected {len(self.upconvs)} encoder levels, got {len(feats)}")
        x = feats[-1]
        disps: list[torch.Tensor] = [None] * self.num_scales  # type: ignore[list-item]
        for level in range(len(feats) - 1, -1, -1):
            size = tuple(feats[level - 1].shape[-2:]) if level >= 1 else tuple(image_size)
            x = self.upconvs[level](upsample_to(x, size))
            parts = [x]
            if level >= 1:
                parts.append(feats[level - 1])
            if level < self.num_scales - 1:
                parts.append(upsample_to(disps[level + 1], size))
            x = self.iconvs[level](torch.cat(parts, 1))
            if level < self.num_scales:
                disps[level] = self.max_disparity * torch.sigmoid(self.disp_heads[level](x))
        return disps
