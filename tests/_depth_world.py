"""A tiny exact stereo world for the depth tests, written in the KITTI odometry layout.

A textured ground plane (camera 1.65 m above it) up to a textured wall at ``WALL`` metres: the depth
of row y is ``fx * h / (y - cy)`` on the ground and ``WALL`` above, so disparity is exact and known.
The texture is value noise defined on the surfaces (a function of the surface point, scaled so that
its cells are a few pixels wide in the left image), so the right image is the same surface seen from
0.54 m to the right, with sub-pixel shifts, not a shifted copy. Each frame draws the texture anew. Independent of `advo.pipeline.synth`, so these tests do not depend on it.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

BASELINE = 0.54
CAM_HEIGHT = 1.65
FX_OVER_W = 718.856 / 1241.0
WALL = 40.0


def _value_noise(u: np.ndarray, v: np.ndarray, seed: int) -> np.ndarray:
    """Smooth random field of (u, v) in [0, 1]: sum of bilinear value noise at three cell sizes."""
    rng = np.random.default_rng(seed)
    out = np.zeros_like(u)
    for cell, weight in ((2.5, 0.5), (6.0, 0.3), (15.0, 0.2)):
        grid = rng.random((64, 64))
        gu, gv = u / cell, v / cell
        i0, j0 = np.floor(gu).astype(int), np.floor(gv).astype(int)
        fu, fv = gu - i0, gv - j0
        g = lambda i, j: grid[i % 64, j % 64]
        out += weight * ((1 - fu) * (1 - fv) * g(i0, j0) + fu * (1 - fv) * g(i0 + 1, j0)
                         + (1 - fu) * fv * g(i0, j0 + 1) + fu * fv * g(i0 + 1, j0 + 1))
    return out


def depth_map(width: int, height: int) -> np.ndarray:
    """(H, W) exact depth in metres of every pixel (ground plane up to the wall)."""
    fx = FX_OVER_W * width
    cy = height / 2
    rows = np.arange(height, dtype=np.float64) + 0.5 - cy
    with np.errstate(divide="ignore"):
        ground = np.where(rows > 0, fx * CAM_HEIGHT / rows, np.inf)
    return np.repeat(np.minimum(ground, WALL)[:, None], width, 1)


def render(width: int, height: int, frame: int, cam_x: float, seed: int = 0) -> np.ndarray:
    """(H, W, 3) uint8 RGB seen by a camera at lateral offset ``cam_x`` metres (0 left, BASELINE right)."""
    fx = FX_OVER_W * width
    cx = width / 2
    depth = depth_map(width, height)
    xs = (np.arange(width) + 0.5 - cx)[None, :]
    world_x = xs * depth / fx + cam_x
    on_wall = depth >= WALL
    rows = (np.arange(height)[:, None] + 0.5 - height / 2) * np.ones((1, width))
    # Surface coordinates in units of ~3 left-image pixels: ground (X / Z, 1 / Z), wall (X, height).
    # Both are functions of the surface point alone, so the two views see one texture.
    u = fx * world_x / depth / 3
    v = np.where(on_wall, 50.0 + rows / 3, fx * CAM_HEIGHT / depth / 3) + 7.1 * frame
    channels = [_value_noise(u, v, seed + c) for c in range(3)]
    return (np.clip(np.stack(channels, -1), 0, 1) * 255).round().astype(np.uint8)


def write_sequence(root: Path, name: str = "00", frames: int = 4, width: int = 128, height: int = 64, seed: int = 0) -> Path:
    """Write ROOT/sequences/NAME (image_2, image_3, depth_2, calib.txt, times.txt) and ROOT/poses/NAME.txt."""
    seq = Path(root) / "sequences" / name
    for sub in ("image_2", "image_3", "depth_2"):
        (seq / sub).mkdir(parents=True, exist_ok=True)
    fx = FX_OVER_W * width
    cx, cy = width / 2, height / 2
    rows = []
    for cam, tx in ((0, 0.0), (1, -fx * BASELINE), (2, 0.0), (3, -fx * BASELINE)):
        rows.append(f"P{cam}: " + " ".join(f"{v:.12e}" for v in (fx, 0, cx, tx, 0, fx, cy, 0, 0, 0, 1, 0)))
    (seq / "calib.txt").write_text("\n".join(rows) + "\n")
    (seq / "times.txt").write_text("".join(f"{0.1 * i:.6e}\n" for i in range(frames)))
    depth = depth_map(width, height)
    for i in range(frames):
        for cam, offset in ((2, 0.0), (3, BASELINE)):
            cv2.imwrite(str(seq / f"image_{cam}" / f"{i:06d}.png"), cv2.cvtColor(render(width, height, i, offset, seed), cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(seq / "depth_2" / f"{i:06d}.png"), np.round(depth * 256).astype(np.uint16))
    (Path(root) / "poses").mkdir(exist_ok=True)
    (Path(root) / "poses" / f"{name}.txt").write_text(
        "".join(" ".join(f"{v:.6e}" for v in (1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 1.3 * i)) + "\n" for i in range(frames)))
    return seq
