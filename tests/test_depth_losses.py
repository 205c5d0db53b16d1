"""Godard's losses, warping, augmentation, post-processing and metrics against hand-worked values."""
import math

import numpy as np
import pytest
import torch

from advo.depth.augment import AugmentConfig, augment_pair, flip_and_swap, photometric
from advo.depth.losses import appearance_loss, lr_consistency_loss, monodepth_loss, smoothness_loss, ssim_map
from advo.depth.losses.ssim import C1, C2, ssim_dissimilarity
from advo.depth.metrics import depth_errors, disparity_to_depth, evaluate_depth, garg_crop_mask, mean_metrics
from advo.depth.postprocess import edge_masks, post_process
from advo.depth.warp import reconstruct_left, reconstruct_right, shift_horizontally


def texture(h=16, w=32, c=3, seed=0):
    return torch.rand(1, c, h, w, generator=torch.Generator().manual_seed(seed))


def test_warp_by_integer_disparity_shifts_exactly():
    left = texture(8, 32)
    k = 3  # pixels; 3/32 is exact in binary, so the sample positions are exact integers
    right = torch.cat([left[..., k:], left[..., -1:].expand(-1, -1, -1, k)], -1)  # right(x) = left(x + k)
    disp = torch.full((1, 1, 8, 32), k / 32)
    # Exact up to float32 rounding of grid_sample's [-1, 1] coordinate normalisation (~1e-7 * W).
    exact = dict(rtol=0, atol=1e-5)
    left_est = reconstruct_left(right, disp)
    torch.testing.assert_close(left_est[..., k:], left[..., k:], **exact)
    torch.testing.assert_close(left_est[..., :k], right[..., :1].expand(-1, -1, -1, k), **exact)  # border padding
    right_est = reconstruct_right(left, disp)
    torch.testing.assert_close(right_est[..., : 32 - k], right[..., : 32 - k], **exact)
    # and it is not the identity: an unshifted copy is far off
    assert (reconstruct_left(right, torch.zeros_like(disp)) - left).abs().max() > 0.3


def test_warp_half_pixel_is_the_mean_of_neighbours():
    image = texture(4, 16, 1)
    out = shift_horizontally(image, torch.full((1, 1, 4, 16), 0.5 / 16))
    torch.testing.assert_close(out[..., :-1], 0.5 * (image[..., :-1] + image[..., 1:]))
    # an integer offset tensor is promoted, not handed to grid_sample as Long
    torch.testing.assert_close(shift_horizontally(image, torch.zeros(1, 1, 4, 16, dtype=torch.long)), image)


def test_warp_and_ssim_gradcheck():
    g = torch.Generator().manual_seed(1)
    image = torch.rand(1, 2, 4, 6, dtype=torch.double, generator=g, requires_grad=True)
    # Fractional offsets: bilinear sampling is not differentiable exactly at integer positions.
    offset = (0.05 + 0.1 * torch.rand(1, 1, 4, 6, dtype=torch.double, generator=g)).requires_grad_()
    assert torch.autograd.gradcheck(shift_horizontally, (image, offset))
    x = torch.rand(1, 1, 4, 5, dtype=torch.double, generator=g, requires_grad=True)
    y = torch.rand(1, 1, 4, 5, dtype=torch.double, generator=g, requires_grad=True)
    assert torch.autograd.gradcheck(ssim_map, (x, y))


def test_ssim_of_an_image_with_itself_is_one():
    image = texture()
    assert torch.equal(ssim_map(image, image), torch.ones(1, 3, 14, 30))
    assert float(ssim_dissimilarity(image, image).max()) == 0.0


def test_ssim_matches_a_hand_computation_on_one_window():
    x = np.array([[0.1, 0.5, 0.9], [0.2, 0.4, 0.6], [0.3, 0.3, 0.8]])
    y = np.array([[0.2, 0.5, 0.7], [0.1, 0.6, 0.6], [0.0, 0.4, 0.9]])
    mx, my = x.mean(), y.mean()
    vx, vy = ((x - mx) ** 2).mean(), ((y - my) ** 2).mean()  # population variances, as Godard
    cxy = ((x - mx) * (y - my)).mean()
    expected = (2 * mx * my + C1) * (2 * cxy + C2) / ((mx**2 + my**2 + C1) * (vx + vy + C2))
    got = ssim_map(torch.tensor(x).view(1, 1, 3, 3), torch.tensor(y).view(1, 1, 3, 3))
    assert got.shape == (1, 1, 1, 1)
    assert float(got) == pytest.approx(expected, rel=1e-12)


def test_appearance_loss_of_constant_images():
    # double: in float32, E[x^2] - E[x]^2 of a constant leaves ~1e-8 against C2 = 9e-4 (as in Godard's code)
    target = torch.full((1, 3, 5, 5), 0.5, dtype=torch.double)
    estimate = torch.full((1, 3, 5, 5), 0.6, dtype=torch.double)
    ssim = (2 * 0.6 * 0.5 + C1) / (0.6**2 + 0.5**2 + C1)  # variances 0: the C2 factors cancel
    expected = 0.85 * (1 - ssim) / 2 + 0.15 * 0.1
    assert float(appearance_loss(estimate, target)) == pytest.approx(expected, rel=1e-9)


def test_smoothness_is_edge_aware():
    w = 9
    disp = (0.01 * torch.arange(w, dtype=torch.float32)).expand(1, 1, 4, w).contiguous()
    flat = torch.zeros(1, 3, 4, w)
    assert float(smoothness_loss(disp, flat)) == pytest.approx(0.01, rel=1e-5)  # |dx d| = 0.01, dy = 0
    edge = flat.clone()
    edge[..., 5:] = 1.0  # a vertical edge between columns 4 and 5 down-weights that gradient by e^-1
    expected = ((w - 2) * 0.01 + 0.01 * math.exp(-1)) / (w - 1)
    assert float(smoothness_loss(disp, edge)) == pytest.approx(expected, rel=1e-5)


def test_lr_consistency_of_constant_disparities():
    dl = torch.full((1, 1, 4, 8), 0.1)
    assert float(lr_consistency_loss(dl, dl)) == 0.0
    assert float(lr_consistency_loss(dl, torch.full_like(dl, 0.2))) == pytest.approx(0.2, rel=1e-6)


def test_total_loss_is_lowest_at_the_true_disparity():
    left = texture(32, 64, seed=3)
    k = 4
    right = torch.cat([left[..., k:], left[..., -1:].expand(-1, -1, -1, k)], -1)
    scales = [(32, 64), (16, 32), (8, 16), (4, 8)]

    def loss_at(d):
        disps = [torch.full((1, 2, h, w), d) for h, w in scales]
        return monodepth_loss(left, right, disps)

    best, parts = loss_at(k / 64)
    assert set(parts) == {"appearance", "smoothness", "consistency", "total"}
    assert float(parts["smoothness"]) == 0.0 and float(parts["consistency"]) == 0.0
    for wrong in (0.0, 2 / 64, 8 / 64):
        assert float(loss_at(wrong)[0]) > float(best) + 0.05


def test_full_resolution_option_scores_every_scale_on_the_input_images():
    """A constant disparity upsamples to itself, so with ``full_resolution`` every scale's appearance and
    consistency terms equal scale 0's exactly; Godard's per-scale losses on area-resized images do not."""
    from advo.depth.losses import LossConfig

    left = texture(32, 64, seed=5)
    right = torch.cat([left[..., 3:], left[..., -1:].expand(-1, -1, -1, 3)], -1)
    disps = [torch.full((1, 2, 32 // 2**s, 64 // 2**s), 2.5 / 64) for s in range(4)]  # slightly off: appearance > 0
    _, full = monodepth_loss(left, right, disps, LossConfig(full_resolution=True))
    _, godard = monodepth_loss(left, right, disps)
    _, scale0 = monodepth_loss(left, right, disps[:1])
    assert float(full["appearance"]) == pytest.approx(4 * float(scale0["appearance"]), rel=1e-5)
    assert float(godard["appearance"]) != pytest.approx(4 * float(scale0["appearance"]), rel=1e-2)
    assert float(full["smoothness"]) == float(godard["smoothness"]) == 0.0  # still at each scale's size
    # gradients reach every scale through the upsampling
    disps = [d.clone().requires_grad_() for d in disps]
    monodepth_loss(left, right, disps, LossConfig(full_resolution=True))[0].backward()
    assert all(float(d.grad.abs().sum()) > 0 for d in disps)


def test_flip_and_swap_and_photometric():
    left, right = texture(seed=1), texture(seed=2)
    new_left, new_right = flip_and_swap(left, right, torch.tensor([True]))
    assert torch.equal(new_left, right.flip(-1)) and torch.equal(new_right, left.flip(-1))
    same = augment_pair(left, right, AugmentConfig(flip_p=0.0, photometric_p=0.0), torch.Generator().manual_seed(0))
    assert torch.equal(same[0], left) and torch.equal(same[1], right)
    image = torch.full((1, 3, 2, 2), 0.25)
    out = photometric(image, torch.tensor([2.0]), torch.tensor([1.5]), torch.tensor([[1.0, 2.0, 16.0]]))
    assert out[0, :, 0, 0].tolist() == pytest.approx([0.25**2 * 1.5, 0.25**2 * 3.0, 1.0])  # the last one clipped
    flipped = augment_pair(left, right, AugmentConfig(flip_p=1.0, photometric_p=1.0, gamma=(1, 1), brightness=(1, 1), color=(1, 1)),
                           torch.Generator().manual_seed(0))
    assert torch.equal(flipped[0], right.flip(-1))


def test_postprocess_ramps_and_blend():
    left_mask, right_mask = edge_masks(2, 41)  # u steps of 0.025
    assert left_mask[0, :5].tolist() == pytest.approx([1, 1, 1, 0.5, 0])
    assert torch.equal(right_mask, left_mask.flip(-1))
    plain = torch.full((1, 1, 2, 41), 0.1)
    mirrored = torch.full((1, 1, 2, 41), 0.3)
    out = post_process(plain, mirrored)
    assert float(out[0, 0, 0, 0]) == pytest.approx(0.3)  # left border: the mirrored prediction
    assert float(out[0, 0, 0, -1]) == pytest.approx(0.1)  # right border: the plain one
    assert float(out[0, 0, 0, 20]) == pytest.approx(0.2)  # middle: the mean


def test_depth_metrics_by_hand():
    m = depth_errors(np.array([1.0, 2.0, 4.0]), np.array([2.0, 2.0, 2.0]))
    assert m["abs_rel"] == pytest.approx(0.5)
    assert m["sq_rel"] == pytest.approx(2 / 3)
    assert m["rmse"] == pytest.approx(math.sqrt(5 / 3))
    assert m["rmse_log"] == pytest.approx(math.sqrt(2 * math.log(2) ** 2 / 3))
    assert (m["a1"], m["a2"], m["a3"]) == pytest.approx((1 / 3, 1 / 3, 1 / 3))
    gt = np.array([[0.0, 10.0], [20.0, 90.0]])  # 0 = no measurement, 90 beyond the 80 m cap
    pred = np.array([[5.0, 20.0], [40.0, 1.0]])
    assert evaluate_depth(gt, pred)["abs_rel"] == pytest.approx(1.0)
    assert evaluate_depth(gt, pred, median_scaling=True)["abs_rel"] == pytest.approx(0.0, abs=1e-12)
    assert evaluate_depth(gt, pred, max_depth=5.0) is None
    mask = garg_crop_mask(375, 1242)
    rows, cols = np.nonzero(mask)
    assert (rows.min(), rows.max() + 1, cols.min(), cols.max() + 1) == (153, 371, 44, 1197)
    assert mean_metrics([m, m])["rmse"] == pytest.approx(m["rmse"])
    assert disparity_to_depth(np.array([0.1]), 0.58, 0.54)[0] == pytest.approx(0.58 * 0.54 / 0.1)


def test_box_mean_is_godards_avg_pool():
    from advo.depth.losses.ssim import box_mean3

    t = texture(9, 11, 4, seed=5)
    torch.testing.assert_close(box_mean3(t), torch.nn.functional.avg_pool2d(t, 3, 1), rtol=0, atol=1e-6)
