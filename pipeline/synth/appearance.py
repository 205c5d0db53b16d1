"""Camera response: what a real camera does to the light a scene sends it, applied to rendered frames.

Ops on float images (H,W,3) or (C,H,W,3) in [0, 1], each the identity at its neutral setting:
`exposure` (gain, 1), `gamma` (1), `white_balance` (per-channel gains, (1, 1, 1)), `vignetting`
(darkening towards the corners, 0), `blur` (Gaussian sigma in pixels, 0) and `sensor_noise`
(Gaussian sigma of luminance noise, 0); `to_grey` makes KITTI-like grey frames (ITU-R BT.601
luma). `Appearance` holds one drive's settings (drawn by `draw_appearance` from an `AppearanceSpec`); `apply` runs them in a
camera's order (optics: vignetting and blur; sensor: exposure and noise; processing: white balance
and gamma) on uint8 frames and leaves frames untouched when every setting is neutral.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class AppearanceSpec:
    """Ranges a drive's camera response is drawn from."""

    exposure: tuple[float, float] = (0.7, 1.35)
    gamma: tuple[float, float] = (0.8, 1.25)
    white_balance: tuple[float, float] = (0.9, 1.1)  # red and blue gain, green fixed at 1
    vignetting: tuple[float, float] = (0.0, 0.35)
    blur: tuple[float, float] = (0.0, 0.8)  # pixels at 640 px width; scales with the image width
    noise: tuple[float, float] = (0.0, 0.015)


@dataclass(frozen=True)
class Appearance:
    exposure: float = 1.0
    gamma: float = 1.0
    white_balance: tuple[float, float, float] = (1.0, 1.0, 1.0)
    vignetting: float = 0.0
    blur: float = 0.0
    noise: float = 0.0

    @property
    def neutral(self) -> bool:
        return self == Appearance()


def draw_appearance(rng: np.random.Generator, spec: AppearanceSpec | None, width: int) -> Appearance:
    """One drive's response (neutral when ``spec`` is None), blur scaled to an image ``width`` px wide."""
    if spec is None:
        return Appearance()
    u = lambda r: float(rng.uniform(*r))  # noqa: E731
    exposure, gamma = u(spec.exposure), u(spec.gamma)
    wb = (u(spec.white_balance), 1.0, u(spec.white_balance))
    return Appearance(exposure=exposure, gamma=gamma, white_balance=wb, vignetting=u(spec.vignetting),
                      blur=u(spec.blur) * width / 640.0, noise=u(spec.noise))


def exposure(img: np.ndarray, gain: float) -> np.ndarray:
    return img * np.float32(gain)


def gamma(img: np.ndarray, g: float) -> np.ndarray:
    return np.power(np.clip(img, 0.0, 1.0), np.float32(1.0 / g))


def white_balance(img: np.ndarray, gains) -> np.ndarray:
    return img * np.asarray(gains, dtype=np.float32)


def vignetting(img: np.ndarray, strength: float) -> np.ndarray:
    """``img`` (..., H, W, 3) times ``1 - strength * r^2``, r = distance from the centre / to a corner."""
    H, W = img.shape[-3], img.shape[-2]
    y = (np.arange(H, dtype=np.float32) - (H - 1) / 2) / ((H - 1) / 2 if H > 1 else 1)
    x = (np.arange(W, dtype=np.float32) - (W - 1) / 2) / ((W - 1) / 2 if W > 1 else 1)
    r2 = (x[None, :] ** 2 + y[:, None] ** 2) / np.float32(2.0)
    return img * (np.float32(1.0) - np.float32(strength) * r2)[..., None]


def blur(img: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur of every frame of ``img`` ((H,W,3) or (C,H,W,3)); sigma 0 returns it unchanged."""
    if sigma <= 0:
        return img
    import cv2

    frames = img.reshape((-1,) + img.shape[-3:])
    out = np.stack([cv2.GaussianBlur(f, (0, 0), sigmaX=float(sigma), borderType=cv2.BORDER_REFLECT) for f in frames])
    return out.reshape(img.shape)


def sensor_noise(img: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """``img`` (..., 3) plus Gaussian noise of ``sigma`` per pixel, the same in its three channels (the
    luminance noise that dominates after demosaicing); sigma 0 returns it unchanged."""
    if sigma <= 0:
        return img
    return img + rng.standard_normal(img.shape[:-1] + (1,), dtype=np.float32) * np.float32(sigma)


def to_grey(rgb: np.ndarray) -> np.ndarray:
    """uint8 (..., 3) RGB -> uint8 (...) luma (0.299 R + 0.587 G + 0.114 B), rounded."""
    y = rgb.astype(np.float32) @ np.array([0.299, 0.587, 0.114], np.float32)
    return np.clip(y + np.float32(0.5), 0, 255).astype(np.uint8)


def apply(frames: np.ndarray, app: Appearance, rng: np.random.Generator) -> np.ndarray:
    """uint8 frames (C,H,W,3) through the response ``app``; ``rng`` draws the sensor noise (seed it per
    frame for results independent of render order). Neutral settings return ``frames`` itself."""
    if app.neutral:
        return frames
    img = frames.astype(np.float32) * np.float32(1.0 / 255.0)
    img = vignetting(img, app.vignetting) if app.vignetting else img
    img = blur(img, app.blur)
    img = exposure(img, app.exposure)
    img = sensor_noise(img, app.noise, rng)
    img = white_balance(img, app.white_balance)
    img = gamma(img, app.gamma)
    return np.clip(img * np.float32(255.0) + np.float32(0.5), 0, 255).astype(np.uint8)
