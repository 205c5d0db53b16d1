"""The AD-VO network: attentive frame features, concatenated per pair, translation and rotation heads.

Paper structure (../shared/ADVO.md): a frame feature block and an attention block run in parallel on
each input map; the attention block ends in a sigmoid, every other hidden layer is ReLU; per frame the
features are multiplied pixel-wise by the attention map; the two frames' products are concatenated and
read by a translation block (3 outputs) and a rotation block (3 Euler angles) with two more layers.
The paper gives no layer sizes; ours (defaults of `VONetConfig`, input W x H = 320 x 96):

    input normalisation   x' = (x - input_offset) * input_scale   (inside the net, stored in the ckpt)
    frame feature block   F1 conv7x7/2  C_in->16   ReLU   1/2     (160 x 48)
                          F2 conv5x5/2  16->32     ReLU   1/4     (80 x 24)
                          F3 conv3x3/2  32->64     ReLU   1/8     (40 x 12)
                          F4 conv3x3/1  64->64     ReLU   1/8     (40 x 12)
    attention block       A1 conv7x7/2  C_in->16   ReLU   1/2
                          A2 conv5x5/2  16->32     ReLU   1/4
                          A3 conv3x3/2  32->32     ReLU   1/8
                          A4 conv3x3/1  32->1      sigmoid 1/8   one spatial map, broadcast over channels
    per frame             P = F4 * A4                               (64 x 12 x 40)
    pair                  concat(P_t, P_t+1)                        (128 x 12 x 40)
    translation block     T1 conv3x3/2 128->128 ReLU, T2 conv3x3/2 128->128 ReLU,
                          adaptive avg-pool to 2 x 6, T3 fc 1536->256 ReLU, T4 fc 256->3     (4 layers)
    rotation block        R1 conv3x3/2, R2 conv3x3/2, R3 conv3x3/1 (128->128, ReLU), avg-pool 2 x 6,
                          R4 fc 1536->256 ReLU, R5 fc 256->256 ReLU, R6 fc 256->3            (6 layers)

``norm: batch`` puts a BatchNorm after every hidden conv (F1-F4, A1-A3, T1-T2, R1-R3; conv bias off),
as DeepVO's CNN does: the paper gives no layer details, and normalised blocks cannot shrink their
activations towards the zero-motion solution that short runs can collapse into. Batch statistics, not
per-sample ones (GroupNorm would normalise away the disparity's magnitude, i.e. the scale); inference
normalises with PyTorch's running statistics. ``norm: none`` (the default) is the layer table above.

Output layers are linear (regression): translation in metres, Euler angles (rx, ry, rz) in radians in
the convention of `advo.vo.geometry`. The adaptive pool makes the heads independent of the input size. With
``attention: false`` the attention block is not built and P = F4 (the paper's D-VO / RGB-VO rows).

Input kinds (``VONetConfig.input``), all given to the net in physical units and normalised inside:
- ``disparity``: 1 channel, disparity as a fraction of image width (0..0.3); offset 0, scale 10.
- ``rgb``: 3 channels in [0, 1]; offset 0.5, scale 4.
- ``flow``: 2 channels, dense optical flow (dx, dy) of the pair, both divided by the image width;
  offset 0, scale 10. Flow describes a pair, not a frame, so this net is single-stream: the feature
  and attention blocks read the flow of the pair and the heads read P directly (64 channels).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Sequence

import torch
from torch import nn

from advo.depth.errors import InputError

INPUT_CHANNELS = {"disparity": 1, "rgb": 3, "flow": 2}
# (offset, scale) per input kind: x' = (x - offset) * scale brings each input to roughly unit range.
DEFAULT_NORMALISATION = {"disparity": (0.0, 10.0), "rgb": (0.5, 4.0), "flow": (0.0, 10.0)}

NORMS = ("none", "batch")
FEATURE_KERNELS = (7, 5, 3, 3)
FEATURE_STRIDES = (2, 2, 2, 1)


@dataclass(frozen=True)
class VONetConfig:
    """Architecture of one AD-VO variant; stored in every checkpoint so inference rebuilds the net.

    ``input_size`` is (W, H): training and inference resize inputs to it. ``input_offset`` and
    ``input_scale`` default (None) to the kind's normalisation (`DEFAULT_NORMALISATION`); the net keeps
    the values it used as buffers in its state dict, so a checkpoint carries them.
    """

    input: str = "disparity"
    attention: bool = True
    input_size: tuple[int, int] = (320, 96)
    feature_channels: tuple[int, int, int, int] = (16, 32, 64, 64)
    attention_channels: tuple[int, int, int] = (16, 32, 32)
    head_channels: int = 128
    head_pool: tuple[int, int] = (2, 6)
    head_hidden: int = 256
    norm: str = "none"  # none | batch: BatchNorm after every hidden conv (see the module docstring)
    input_offset: float | None = None
    input_scale: float | None = None
    # Output de-normalisation (TartanVO-style target scaling; None = the paper's raw outputs): the heads
    # regress (target - mean) / std per component, (rx, ry, rz, tx, ty, tz), and the net returns
    # raw * std + mean, so the loss, the targets and every consumer stay in radians and metres.
    target_mean: tuple[float, ...] | None = None
    target_std: tuple[float, ...] | None = None
    # Nets trained with time reversal (`advo.vo.train_config.VOTrainConfig.time_reversal`) read every pair both ways
    # at inference and average the forward reading with the inverse of the backward one (`advo.vo.inference`).
    time_symmetric: bool = False

    def __post_init__(self) -> None:
        if self.input not in INPUT_CHANNELS:
            raise InputError(f"net.input: {self.input!r} is not one of {', '.join(INPUT_CHANNELS)}")
        if self.norm not in NORMS:
            raise InputError(f"net.norm: {self.norm!r} is not one of {', '.join(NORMS)}")
        if len(self.input_size) != 2 or min(self.input_size) < 8:
            raise InputError(f"net.input_size: expected [W, H] of at least 8 pixels, got {list(self.input_size)}")
        if len(self.feature_channels) != 4 or len(self.attention_channels) != 3 or len(self.head_pool) != 2:
            raise InputError("net: feature_channels needs 4 widths, attention_channels 3, head_pool 2")
        if (self.target_mean is None) != (self.target_std is None):
            raise InputError("net: target_mean and target_std go together (both set or both null)")
        if self.target_std is not None and (len(self.target_mean) != 6 or len(self.target_std) != 6
                                            or not all(float(v) > 0 for v in self.target_std)):
            raise InputError(f"net: target_mean/target_std need 6 values each (rx ry rz tx ty tz), std > 0; got {self.target_mean} / {self.target_std}")
        if self.time_symmetric and not self.siamese:
            raise InputError("net.time_symmetric: needs per-frame inputs (disparity, rgb); a flow map has one direction")

    @property
    def normalisation(self) -> tuple[float, float]:
        """(offset, scale) of x' = (x - offset) * scale: the given values, else the kind's default."""
        offset, scale = DEFAULT_NORMALISATION[self.input]
        return (offset if self.input_offset is None else float(self.input_offset),
                scale if self.input_scale is None else float(self.input_scale))

    @property
    def in_channels(self) -> int:
        return INPUT_CHANNELS[self.input]

    @property
    def siamese(self) -> bool:
        """True when each frame is encoded on its own (disparity, rgb); False for pair inputs (flow)."""
        return self.input != "flow"


def _conv(c_in: int, c_out: int, kernel: int, stride: int, bias: bool = True) -> nn.Conv2d:
    return nn.Conv2d(c_in, c_out, kernel, stride=stride, padding=kernel // 2, bias=bias)


def _conv_stack(c_in: int, widths: Sequence[int], kernels: Sequence[int], strides: Sequence[int],
                norm: str = "none") -> list[nn.Module]:
    """conv -> [BatchNorm] -> ReLU per layer (a BatchNorm's shift replaces the conv's bias)."""
    layers: list[nn.Module] = []
    for width, kernel, stride in zip(widths, kernels, strides):
        layers.append(_conv(c_in, width, kernel, stride, bias=norm == "none"))
        if norm == "batch":
            layers.append(nn.BatchNorm2d(width))
        layers.append(nn.ReLU(inplace=True))
        c_in = width
    return layers


class PoseHead(nn.Module):
    """Conv layers (ReLU) -> adaptive average pool -> hidden fc layers (ReLU) -> linear fc to 3 outputs.

    (B, c_in, h, w) -> (B, 3). Layer count = len(strides) + hidden_layers + 1.
    """

    def __init__(self, c_in: int, width: int, strides: Sequence[int], pool: tuple[int, int], hidden: int, hidden_layers: int,
                 norm: str = "none"):
        super().__init__()
        convs = _conv_stack(c_in, [width] * len(strides), [3] * len(strides), strides, norm)
        self.convs = nn.Sequential(*convs)
        self.pool = nn.AdaptiveAvgPool2d(tuple(pool))
        fcs: list[nn.Module] = []
        n_in = width * pool[0] * pool[1]
        for _ in range(hidden_layers):
            fcs += [nn.Linear(n_in, hidden), nn.ReLU(inplace=True)]
            n_in = hidden
        self.fcs = nn.Sequential(*fcs)
        self.out = nn.Linear(n_in, 3)
        # Small outputs at start: targets are ~1 m and ~0.01 rad, a unit-scale start only adds noise.
        nn.init.normal_(self.out.weight, std=1e-3)
        nn.init.zeros_(self.out.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.out(self.fcs(torch.flatten(self.pool(self.convs(x)), 1)))


class VONet(nn.Module):
    """AD-VO and its ablations (see the module docstring for the layer table).

    - `encode(x (N, C, H, W))` -> attended features (N, F, H/8, W/8) [and attention (N, 1, H/8, W/8)].
    - `decode(z_a, z_b)` -> (euler (N, 3), translation (N, 3)) of frame b relative to frame a
      (single-stream flow nets: `decode(z)`).
    - `forward(x (B, K, C, H, W), pairs)` -> (euler (B, P, 3), translation (B, P, 3)): siamese nets encode
      the K frames once and decode each (i, j) of ``pairs``; flow nets decode each of the K pair inputs
      (``pairs`` must be None). Training goes through `forward` so DistributedDataParallel sees it.
    """

    def __init__(self, config: VONetConfig):
        super().__init__()
        self.config = config
        c_in = config.in_channels
        offset, scale = config.normalisation
        self.register_buffer("input_offset", torch.tensor(offset))
        self.register_buffer("input_scale", torch.tensor(scale))
        self.features = nn.Sequential(*_conv_stack(c_in, config.feature_channels, FEATURE_KERNELS, FEATURE_STRIDES, config.norm))
        if config.attention:
            hidden = _conv_stack(c_in, config.attention_channels, FEATURE_KERNELS[:3], FEATURE_STRIDES[:3], config.norm)
            self.attention = nn.Sequential(*hidden, _conv(config.attention_channels[-1], 1, 3, 1), nn.Sigmoid())
        else:
            self.attention = None
        width = config.feature_channels[-1] * (2 if config.siamese else 1)
        args = (config.head_channels, config.head_pool, config.head_hidden)
        self.translation = PoseHead(width, args[0], (2, 2), args[1], args[2], hidden_layers=1, norm=config.norm)
        self.rotation = PoseHead(width, args[0], (2, 2, 1), args[1], args[2], hidden_layers=2, norm=config.norm)
        self.scaled_outputs = config.target_std is not None
        if self.scaled_outputs:  # not persistent: the values live in the config, so old state dicts still load
            self.register_buffer("target_mean", torch.tensor(config.target_mean, dtype=torch.float32), persistent=False)
            self.register_buffer("target_std", torch.tensor(config.target_std, dtype=torch.float32), persistent=False)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, nonlinearity="relu")
                if m.bias is not None:
                    nn.init.zeros_(m.bias)

    def _check_input(self, x: torch.Tensor) -> None:
        if x.ndim != 4 or x.shape[1] != self.config.in_channels:
            raise ValueError(f"VONet.encode: expected (N, {self.config.in_channels}, H, W) {self.config.input} input, got {tuple(x.shape)}")

    def encode(self, x: torch.Tensor, return_attention: bool = False):
        """(N, C, H, W) physical input -> (N, F, h, w) features * attention [, attention (N, 1, h, w)].

        Without an attention block the returned attention is None.
        """
        self._check_input(x)
        x = (x - self.input_offset.to(x.dtype)) * self.input_scale.to(x.dtype)
        feats = self.features(x)
        att = None
        if self.attention is not None:
            att = self.attention(x)
            feats = feats * att
        return (feats, att) if return_attention else feats

    def decode(self, z_a: torch.Tensor, z_b: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Encoded pair -> (euler (N, 3), translation (N, 3)); siamese nets need both frames' codes."""
        if self.config.siamese:
            if z_b is None or z_a.shape != z_b.shape:
                raise ValueError(f"VONet.decode: siamese net needs two codes of one shape, got {tuple(z_a.shape)} and {None if z_b is None else tuple(z_b.shape)}")
            z = torch.cat([z_a, z_b], dim=1)
        else:
            if z_b is not None:
                raise ValueError("VONet.decode: a flow net reads one code per pair")
            z = z_a
        euler, trans = self.rotation(z), self.translation(z)
        if self.scaled_outputs:
            euler = euler.float() * self.target_std[:3] + self.target_mean[:3]
            trans = trans.float() * self.target_std[3:] + self.target_mean[3:]
        return euler, trans

    def forward(self, x: torch.Tensor, pairs: Sequence[tuple[int, int]] | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        if x.ndim != 5:
            raise ValueError(f"VONet.forward: expected (B, K, C, H, W), got {tuple(x.shape)}")
        b, k = x.shape[:2]
        z = self.encode(x.flatten(0, 1))
        z = z.unflatten(0, (b, k))
        if self.config.siamese:
            if not pairs:
                raise ValueError("VONet.forward: a siamese net needs the frame index pairs to decode")
            ia = [i for i, _ in pairs]
            ib = [j for _, j in pairs]
            euler, trans = self.decode(z[:, ia].flatten(0, 1), z[:, ib].flatten(0, 1))
            p = len(pairs)
        else:
            if pairs is not None:
                raise ValueError("VONet.forward: a flow net takes one input per pair; pairs must be None")
            euler, trans = self.decode(z.flatten(0, 1))
            p = k
        return euler.unflatten(0, (b, p)), trans.unflatten(0, (b, p))


def build_net(config: VONetConfig | dict, source: str = "checkpoint net config") -> VONet:
    """A `VONet` from a config or its dict form (as stored in a checkpoint; retired keys at the value of
    today's behaviour are dropped, others refused: `advo.vo.retired`). ``source`` names the dict in errors."""
    if isinstance(config, dict):
        from advo.depth.engine.config import from_dict
        from advo.vo.retired import RETIRED_NET, without_retired

        config = from_dict(VONetConfig, without_retired(config, RETIRED_NET, source), source)
    return VONet(config)


def count_parameters(net: nn.Module) -> int:
    return sum(p.numel() for p in net.parameters())

