"""Inference-only BatchNorm folding: ``conv -> bn`` becomes one conv with the bn's affine map in its weights.

    fast = fold_batchnorm(model.eval())   # a copy; ``model`` is untouched

In eval mode a BatchNorm2d is the per-channel affine map y = (x - mean) / sqrt(var + eps) * gamma + beta,
so it folds exactly into the convolution before it (W' = W * s, b' = (b - mean) * s + beta with
s = gamma / sqrt(var + eps)); the folded net skips a full read and write of every normalised activation
(memory-bound on a CPU). Pairs are found by the encoders' naming (``convN`` followed by ``bnN`` in a
module, and ``Sequential(Conv2d, BatchNorm2d, ...)``, as torchvision's ResNet and ours); any BatchNorm that
does not follow a conv in one of those patterns stays as it is, so the result is always the same function.
"""
from __future__ import annotations

import copy
import re

import torch
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

_CONV = re.compile(r"conv(\d*)$")


def _foldable(conv: nn.Module, bn: nn.Module) -> bool:
    return (type(conv) is nn.Conv2d and type(bn) is nn.BatchNorm2d and bn.track_running_stats
            and bn.running_mean is not None and conv.out_channels == bn.num_features)


def fold_batchnorm(model: nn.Module) -> nn.Module:
    """A copy of ``model`` (eval mode required) with every ``conv -> bn`` pair folded; returns the copy."""
    if model.training:
        raise ValueError("fold_batchnorm: the model must be in eval mode (training BatchNorm uses batch statistics)")
    folded = copy.deepcopy(model)
    with torch.no_grad():
        for module in folded.modules():
            if isinstance(module, nn.Sequential):
                children = list(module._modules.items())
                for (name, conv), (bn_name, bn) in zip(children, children[1:]):
                    if _foldable(conv, bn):
                        module._modules[name] = fuse_conv_bn_eval(conv, bn)
                        module._modules[bn_name] = nn.Identity()
                continue
            for name, conv in list(module._modules.items()):
                match = _CONV.match(name)
                bn_name = f"bn{match.group(1)}" if match else None
                bn = module._modules.get(bn_name) if bn_name else None
                if bn is not None and _foldable(conv, bn):
                    module._modules[name] = fuse_conv_bn_eval(conv, bn)
                    module._modules[bn_name] = nn.Identity()
    return folded
