"""BatchNorm inference statistics from the median batch, not the mean one (``norm_statistics: median``).

A BatchNorm net (``net.norm: batch``) trains on each batch's own statistics and infers with running ones
that PyTorch keeps as an exponential average of them. On disparity input that average is not a typical
batch's: a near object (disparity ~ 1 / depth) makes a batch's variance of the first layer's output
hundreds of times the median batch's (measured: max / median ~850 over 100 batches of 8 triples), so
the mean variance is ~20-50 times the median one and, in eval mode, a typical frame's features come out
several times too small (BENCHMARKS.md, issue 16: validation forward skill -1.84 with the running
statistics, 0.54 with the median ones, on exact disparity).

`set_median_statistics` replaces every BatchNorm's running mean and variance by the per-channel median,
over some batches of training data, of the mean and variance that BatchNorm normalised that batch with
(train mode: every layer sees its input as it did in training). The weights are not touched.
"""
from __future__ import annotations

from collections.abc import Callable, Iterable

import torch
from torch import nn


def batch_norms(net: nn.Module) -> list[nn.modules.batchnorm._BatchNorm]:
    return [m for m in net.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]


def freeze_batchnorm(net: nn.Module, frozen: bool = True) -> nn.Module:
    """Put every BatchNorm of ``net`` in eval mode (``frozen``: normalise with, and no longer update, the
    running statistics) or back in train mode; the rest of the net keeps its mode. Returns ``net``."""
    for m in batch_norms(net):
        m.train(not frozen)
    return net


@torch.no_grad()
def set_median_statistics(net: nn.Module, batches: Iterable, forward: Callable[[nn.Module, object], object]) -> int:
    """Running mean / var of every BatchNorm of ``net`` := per-channel medians over ``batches``.

    forward(net, batch) runs the net on one batch (as training does: same inputs, pairs, precision). The
    net's modes, its BatchNorms' momentum and num_batches_tracked are left as found; returns how many
    batches were read (0: nothing changed).
    """
    norms = batch_norms(net)
    if not norms:
        return 0
    seen: dict[nn.Module, tuple[list, list]] = {m: ([], []) for m in norms}

    def record(module, inputs, _output):
        x = inputs[0].detach().float()
        dims = [0, *range(2, x.ndim)]  # all but the channel axis
        seen[module][0].append(x.mean(dims))
        seen[module][1].append(x.var(dims))  # unbiased, as BatchNorm's running_var

    modes = {m: m.training for m in net.modules()}
    kept = {m: (m.momentum, m.num_batches_tracked.clone()) for m in norms}
    hooks = [m.register_forward_hook(record) for m in norms]
    count = 0
    try:
        net.train()
        for m in norms:
            m.momentum = 0.0  # train-mode normalisation by batch statistics, running ones untouched
        for batch in batches:
            forward(net, batch)
            count += 1
    finally:
        for h in hooks:
            h.remove()
        for m, training in modes.items():
            m.train(training)
        for m, (momentum, tracked) in kept.items():
            m.momentum = momentum
            m.num_batches_tracked.copy_(tracked)
    if count:
        for m, (means, variances) in seen.items():
            m.running_mean.copy_(torch.stack(means).median(0).values.to(m.running_mean))
            m.running_var.copy_(torch.stack(variances).median(0).values.to(m.running_var))
    return count
