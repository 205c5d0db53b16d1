"""The stereo-trained monocular disparity network: encoder + Godard decoder.

``DepthNet(conf)(image (B, 3, H, W) RGB in [0, 1]) -> [disp_0, ..., disp_3]``, ``disp_s``:
(B, 2, h_s, w_s), channel 0 the left view's disparity, channel 1 the right view's, as fractions of the
image width in (0, max_disparity); scale 0 has the input's size, scale s the encoder's level s.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

from advo.depth.errors import InputError
from advo.depth.networks.decoder import INIT_DISPARITY, DisparityDecoder
from advo.depth.networks.encoders import ENCODERS, build_encoder

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DepthNetConfig:
    encoder: str = "vgg"  # vgg | resnet18 | resnet50 | lite
    num_scales: int = 4
    max_disparity: float = 0.3  # fraction of image width (Godard: 0.3 * sigmoid)
    init_disparity: float = INIT_DISPARITY  # the heads' starting disparity, fraction of width (a typical KITTI value)
    encoder_weights: str | None = None  # optional state-dict file for the encoder (e.g. torchvision ImageNet ResNet)

    def __post_init__(self) -> None:
        if self.encoder not in ENCODERS:
            raise InputError(f"model.encoder: unknown encoder {self.encoder!r} (choose from {', '.join(ENCODERS)})")
        if not 1 <= self.num_scales <= 5:
            raise InputError(f"model.num_scales: must be in 1..5, got {self.num_scales}")
        if not 0 < self.max_disparity <= 1:
            raise InputError(f"model.max_disparity: must be in (0, 1], got {self.max_disparity}")
        if not 0 < self.init_disparity < self.max_disparity:
            raise InputError(f"model.init_disparity: must be in (0, max_disparity {self.max_disparity}), got {self.init_disparity}")


class DepthNet(nn.Module):
    """Encoder-decoder disparity network; see the module docstring for shapes."""

    def __init__(self, conf: DepthNetConfig = DepthNetConfig()) -> None:
        super().__init__()
        self.conf = conf
        self.encoder = build_encoder(conf.encoder)
        self.decoder = DisparityDecoder(tuple(self.encoder.channels), tuple(self.encoder.decoder_channels),
                                        conf.num_scales, conf.max_disparity, conf.init_disparity)

    def forward(self, image: torch.Tensor) -> list[torch.Tensor]:
        if image.ndim != 4 or image.shape[1] != 3:
            raise ValueError(f"expected images (B,3,H,W), got {tuple(image.shape)}")
        return self.decoder(self.encoder(image), tuple(image.shape[-2:]))


def build_model(conf: DepthNetConfig, load_encoder_weights: bool = True) -> DepthNet:
    """A fresh `DepthNet`; with ``conf.encoder_weights`` set (and ``load_encoder_weights``), loads them."""
    model = DepthNet(conf)
    if conf.encoder_weights and load_encoder_weights:
        load_encoder_state(model.encoder, conf.encoder_weights)
    return model


def load_encoder_state(encoder: nn.Module, path: str | Path) -> None:
    """Load a user-supplied encoder state dict (``torch.load(weights_only=True)``).

    Accepts a bare state dict or one under ``"state_dict"``/``"model"``, strips ``module.`` / ``encoder.``
    prefixes, ignores classifier keys (``fc.*``, as in torchvision checkpoints) and requires every
    encoder parameter to be present with the right shape. Raises `InputError` naming the file.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: encoder weights file not found")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise InputError(f"{path}: not a loadable state dict ({str(exc).strip().splitlines()[0][:160] if str(exc).strip() else type(exc).__name__})") from None
    for key in ("state_dict", "model"):
        if isinstance(state, dict) and isinstance(state.get(key), dict):
            state = state[key]
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise InputError(f"{path}: not a state dict of tensors")
    cleaned = {}
    for key, value in state.items():
        for prefix in ("module.", "encoder."):
            key = key[len(prefix):] if key.startswith(prefix) else key
        if not key.startswith("fc."):
            cleaned[key] = value
    expected = encoder.state_dict()
    missing = sorted(set(expected) - set(cleaned))
    if missing:
        raise InputError(f"{path}: {len(missing)} encoder parameter(s) missing, e.g. {missing[0]!r}")
    wrong = [k for k in expected if tuple(cleaned[k].shape) != tuple(expected[k].shape)]
    if wrong:
        raise InputError(f"{path}: parameter {wrong[0]!r} has shape {tuple(cleaned[wrong[0]].shape)}, expected {tuple(expected[wrong[0]].shape)}")
    extra = sorted(set(cleaned) - set(expected))
    if extra:
        log.warning("%s: ignoring %d key(s) not in the encoder, e.g. %s", path, len(extra), extra[0])
    encoder.load_state_dict({k: cleaned[k] for k in expected})
    log.info("loaded encoder weights from %s", path)
