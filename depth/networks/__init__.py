"""Disparity network: encoders (VGG, ResNet-18/50, lite), Godard's decoder, the assembled model."""
from advo.depth.networks.model import DepthNet, DepthNetConfig, build_model

__all__ = ["DepthNet", "DepthNetConfig", "build_model"]
