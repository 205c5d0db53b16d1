"""Godard's self-supervised stereo losses: SSIM (3x3 box), appearance, smoothness, left-right consistency."""
from advo.depth.losses.appearance import appearance_loss
from advo.depth.losses.consistency import lr_consistency_loss
from advo.depth.losses.smoothness import smoothness_loss
from advo.depth.losses.ssim import ssim_dissimilarity, ssim_map
from advo.depth.losses.total import LossConfig, monodepth_loss

__all__ = ["appearance_loss", "lr_consistency_loss", "smoothness_loss", "ssim_map", "ssim_dissimilarity", "LossConfig", "monodepth_loss"]
