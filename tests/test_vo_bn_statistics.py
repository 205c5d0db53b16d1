"""`advo.vo.bn_statistics`: BatchNorm inference statistics from the median batch, checked against hand-worked
batches, a deeper layer's train-mode input, and an outlier batch that moves the mean but not the median."""
import torch
from torch import nn
import torch.nn.functional as F

from advo.vo.bn_statistics import set_median_statistics


def _run(net, batch):
    return net(batch)


def test_medians_of_hand_worked_batches_and_the_net_left_as_found():
    bn = nn.BatchNorm2d(1)
    net = nn.Sequential(bn).eval()
    # (N=1, C=1, H=1, W=2) batches [a, b]: mean (a+b)/2, unbiased variance (a-b)^2 / 2
    batches = [torch.tensor([[[[a, b]]]]) for a, b in ((0.0, 2.0), (1.0, 1.0), (4.0, 8.0))]  # means 1, 1, 6; vars 2, 0, 8
    tracked = bn.num_batches_tracked.clone()
    assert set_median_statistics(net, batches, _run) == 3
    assert bn.running_mean.tolist() == [1.0]
    assert bn.running_var.tolist() == [2.0]
    assert not net.training and not bn.training and bn.momentum == 0.1
    assert torch.equal(bn.num_batches_tracked, tracked)


def test_an_outlier_batch_moves_the_mean_statistics_but_not_the_median_ones():
    g = torch.Generator().manual_seed(0)
    batches = [torch.randn(4, 3, 5, 5, generator=g) for _ in range(6)] + [50 * torch.randn(4, 3, 5, 5, generator=g)]
    bn = nn.BatchNorm2d(3, momentum=None)  # momentum None: the plain average of the batch statistics
    for b in batches:
        bn.train()(b)
    median = nn.BatchNorm2d(3)
    set_median_statistics(median, batches, _run)
    assert (bn.running_var > 100).all()  # the mean variance is the outlier's
    assert ((median.running_var > 0.5) & (median.running_var < 2)).all()  # the median is a typical batch's


def test_a_deeper_norm_sees_its_input_as_in_training():
    g = torch.Generator().manual_seed(1)
    conv = nn.Conv2d(2, 2, 3, bias=False)
    net = nn.Sequential(nn.BatchNorm2d(2), conv, nn.BatchNorm2d(2))
    batches = [3 * torch.randn(4, 2, 6, 6, generator=g) + 1 for _ in range(5)]
    set_median_statistics(net, batches, _run)
    with torch.no_grad():  # layer 2's input: conv of layer 1 normalised by each batch's own statistics
        inner = [conv(F.batch_norm(b, None, None, training=True)) for b in batches]
    means = torch.stack([x.mean((0, 2, 3)) for x in inner]).median(0).values
    variances = torch.stack([x.var((0, 2, 3)) for x in inner]).median(0).values
    torch.testing.assert_close(net[2].running_mean, means)
    torch.testing.assert_close(net[2].running_var, variances)


def test_a_net_without_batch_norm_is_left_alone():
    net = nn.Sequential(nn.Conv2d(1, 1, 1))
    assert set_median_statistics(net, [torch.zeros(1, 1, 2, 2)], _run) == 0
