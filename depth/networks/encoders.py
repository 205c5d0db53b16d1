"""Encoders of the disparity network. Each returns its feature pyramid, finest first.

``forward(x (B, 3, H, W)) -> [f_1, ..., f_N]`` where ``f_l`` has ``channels[l - 1]`` channels and
spatial size ``ceil(H / 2**l), ceil(W / 2**l)`` (every stride-2 layer pads by ``k // 2``), so any
input size works. ``decoder_channels[l]`` is the width the decoder uses at level ``l`` (0 = input
resolution).

- `VGGEncoder`: Godard's VGG-style encoder (7 levels, ELU, no normalisation), 31 M parameters with
  its decoder. Input: RGB in [0, 1] as given.
- `ResNetEncoder`: ResNet-18 / ResNet-50 laid out exactly like torchvision's (same parameter names and
  shapes, BatchNorm, ReLU), so an ImageNet state dict the user supplies loads into it; 5 levels
  (stem /2, layer1 /4 ... layer4 /32). Input is ImageNet-normalised inside the encoder.
- `LiteEncoder`: 5 small ELU levels (16..64 channels) for fast CPU inference in demos.
"""
from __future__ import annotations

import torch
from torch import nn

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def conv_elu(in_ch: int, out_ch: int, kernel: int, stride: int = 1) -> nn.Sequential:
    """Godard's ``conv``: zero padding ``kernel // 2``, bias, ELU."""
    return nn.Sequential(nn.Conv2d(in_ch, out_ch, kernel, stride, kernel // 2), nn.ELU(inplace=True))


def conv_block(in_ch: int, out_ch: int, kernel: int) -> nn.Sequential:
    """Godard's ``conv_block``: a stride-1 conv then a stride-2 conv, both ``kernel`` wide."""
    return nn.Sequential(conv_elu(in_ch, out_ch, kernel, 1), conv_elu(out_ch, out_ch, kernel, 2))


class _ChainEncoder(nn.Module):
    """Encoders that are a plain chain of ``self.blocks``; every block's output is a skip feature."""

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        feats = []
        for block in self.blocks:
            x = block(x)
            feats.append(x)
        return feats


class VGGEncoder(_ChainEncoder):
    """Godard's VGG encoder: conv blocks of (32,7), (64,5), (128,3), (256,3), (512,3) x3; levels /2 ... /128."""

    channels = (32, 64, 128, 256, 512, 512, 512)
    decoder_channels = (16, 32, 64, 128, 256, 512, 512)

    def __init__(self) -> None:
        super().__init__()
        kernels = (7, 5, 3, 3, 3, 3, 3)
        in_chs = (3,) + self.channels[:-1]
        self.blocks = nn.ModuleList(conv_block(i, o, k) for i, o, k in zip(in_chs, self.channels, kernels))


class BasicBlock(nn.Module):
    """torchvision's ResNet basic block (two 3x3 convs)."""

    expansion = 1

    def __init__(self, inplanes: int, planes: int, stride: int = 1, downsample: nn.Module | None = None) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class Bottleneck(nn.Module):
    """torchvision's ResNet bottleneck (1x1, 3x3 with the stride, 1x1 x4)."""

    expansion = 4

    def __init__(self, inplanes: int, planes: int, stride: int = 1, downsample: nn.Module | None = None) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, stride, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.conv3 = nn.Conv2d(planes, planes * 4, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(planes * 4)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        return self.relu(out + identity)


RESNET_LAYOUTS = {18: (BasicBlock, (2, 2, 2, 2)), 50: (Bottleneck, (3, 4, 6, 3))}


class ResNetEncoder(nn.Module):
    """ResNet-18/50 with torchvision's parameter names (minus ``fc``); levels /2 (stem), /4 ... /32."""

    decoder_channels = (16, 32, 64, 128, 256)

    def __init__(self, depth: int = 18) -> None:
        super().__init__()
        if depth not in RESNET_LAYOUTS:
            raise ValueError(f"ResNet depth must be one of {sorted(RESNET_LAYOUTS)}, got {depth}")
        block, counts = RESNET_LAYOUTS[depth]
        self.conv1 = nn.Conv2d(3, 64, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        self.inplanes = 64
        self.layer1 = self._make_layer(block, 64, counts[0], 1)
        self.layer2 = self._make_layer(block, 128, counts[1], 2)
        self.layer3 = self._make_layer(block, 256, counts[2], 2)
        self.layer4 = self._make_layer(block, 512, counts[3], 2)
        self.channels = (64,) + tuple(p * block.expansion for p in (64, 128, 256, 512))
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)
        for m in self.modules():  # torchvision's initialisation
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    def _make_layer(self, block, planes: int, count: int, stride: int) -> nn.Sequential:
        downsample = None
        if stride != 1 or self.inplanes != planes * block.expansion:
            downsample = nn.Sequential(nn.Conv2d(self.inplanes, planes * block.expansion, 1, stride, bias=False),
                                       nn.BatchNorm2d(planes * block.expansion))
        layers = [block(self.inplanes, planes, stride, downsample)]
        self.inplanes = planes * block.expansion
        layers += [block(self.inplanes, planes) for _ in range(1, count)]
        return nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        x = (x - self.mean) / self.std
        stem = self.relu(self.bn1(self.conv1(x)))
        f1 = self.layer1(self.maxpool(stem))
        f2 = self.layer2(f1)
        f3 = self.layer3(f2)
        return [stem, f1, f2, f3, self.layer4(f3)]


class LiteEncoder(_ChainEncoder):
    """Five (stride-2 3x3, 3x3) ELU levels of 16, 24, 32, 48, 64 channels; with its decoder 0.26 M parameters
    and 0.48 GFLOP (FlopCounterMode, 2 per multiply-add) per 320x96 frame."""

    channels = (16, 24, 32, 48, 64)
    decoder_channels = (8, 16, 24, 32, 48)

    def __init__(self) -> None:
        super().__init__()
        in_chs = (3,) + self.channels[:-1]
        self.blocks = nn.ModuleList(
            nn.Sequential(conv_elu(i, o, 3, 2), conv_elu(o, o, 3, 1)) for i, o in zip(in_chs, self.channels))


ENCODERS = ("vgg", "resnet18", "resnet50", "lite")


def build_encoder(name: str) -> nn.Module:
    """One of `ENCODERS`."""
    if name == "vgg":
        return VGGEncoder()
    if name in ("resnet18", "resnet50"):
        return ResNetEncoder(int(name[6:]))
    if name == "lite":
        return LiteEncoder()
    raise ValueError(f"unknown encoder {name!r} (choose from {', '.join(ENCODERS)})")
