"""A textured analytic street for the classical-baseline tests: a road and two building walls.

KITTI camera frame (x right, y down, z forward); the road is y = +1.65 (camera height), walls stand at
x = LEFT and x = RIGHT up to y = TOP, the sky above has no texture and no depth. Surfaces carry
multi-octave value noise (rich in corners for Shi-Tomasi / Lucas-Kanade); images are rendered with
3x3 supersampling so features move smoothly at sub-pixel motions; depth is exact at pixel centres.
"""
from __future__ import annotations

import numpy as np

from advo.vo.geometry import euler_to_matrix

HEIGHT, LEFT, RIGHT, TOP = 1.65, -4.0, 4.5, -4.0
_TABLE = np.random.default_rng(42).uniform(0, 1, (256, 256))


def intrinsics(W=320, H=96):
    f = 0.58 * W  # KITTI's fx / W
    return np.array([[f, 0, (W - 1) / 2], [0, f, 0.49 * H], [0, 0, 1.0]])


def _noise(a, b):
    out = np.zeros_like(a)
    for octave, (scale, amp) in enumerate(((0.5, 0.5), (0.2, 0.3), (0.08, 0.2))):
        x, y = a / scale + 17 * octave, b / scale + 31 * octave
        x0, y0 = np.floor(x), np.floor(y)
        fx, fy = x - x0, y - y0
        fx, fy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)
        i, j = x0.astype(np.int64) & 255, y0.astype(np.int64) & 255
        t = _TABLE
        v = (t[i, j] * (1 - fx) * (1 - fy) + t[(i + 1) & 255, j] * fx * (1 - fy)
             + t[i, (j + 1) & 255] * (1 - fx) * fy + t[(i + 1) & 255, (j + 1) & 255] * fx * fy)
        out += amp * v
    return out


def _cast(T_w_cam, K, u, v, colour=True):
    """Rays through pixel coordinates (u, v) -> (depth along z (0 = sky), colour (..., 3) float 0..1)."""
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    d = rays @ T_w_cam[:3, :3].T
    c = T_w_cam[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        ts = np.stack([(HEIGHT - c[1]) / d[..., 1], (LEFT - c[0]) / d[..., 0], (RIGHT - c[0]) / d[..., 0]])
    ts[~(np.isfinite(ts) & (ts > 0))] = np.inf
    for k in (1, 2):  # walls end at the top
        y = c[1] + d[..., 1] * np.where(np.isfinite(ts[k]), ts[k], 0)
        ts[k][(y < TOP) | (y > HEIGHT)] = np.inf
    which = np.argmin(ts, axis=0)
    best = np.take_along_axis(ts, which[None], 0)[0]
    sky = ~np.isfinite(best)
    depth = np.where(sky, 0.0, best)
    if not colour:
        return depth, None
    p = c + d * depth[..., None]
    a = np.where(which == 0, p[..., 0], p[..., 2])
    b = np.where(which == 0, p[..., 2], p[..., 1])
    tints = np.array([(0.55, 0.5, 0.45), (0.8, 0.6, 0.5), (0.5, 0.6, 0.8)])
    col = _noise(a, b)[..., None] * tints[which]
    col[sky] = (0.7, 0.8, 0.95)
    return depth, col


def render(T_w_cam, K, size=(320, 96), ss=3):
    """-> (RGB (H, W, 3) uint8, exact depth (H, W) float32 metres, 0 = sky)."""
    W, H = size
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    depth, _ = _cast(T_w_cam, K, u, v, colour=False)
    offs = (np.arange(ss) + 0.5) / ss - 0.5
    acc = np.zeros((H, W, 3))
    for dy in offs:
        for dx in offs:
            acc += _cast(T_w_cam, K, u + dx, v + dy)[1]
    return np.clip(acc / ss**2 * 255 + 0.5, 0, 255).astype(np.uint8), depth.astype(np.float32)


def drive(n, speed=lambda k: 1.0, yaw_rate=lambda k: 0.02 * np.sin(0.4 * k)):
    """(n, 4, 4) T_w_cam0 driving forward with the given per-frame speed (m) and yaw rate (rad)."""
    poses = np.tile(np.eye(4), (n, 1, 1))
    yaw, pos = 0.0, np.zeros(3)
    for k in range(n):
        poses[k, :3, :3] = euler_to_matrix(np.array([0.0, yaw, 0.0]))
        poses[k, :3, 3] = pos
        pos = pos + poses[k, :3, :3] @ np.array([0.0, 0.0, speed(k)])
        yaw += yaw_rate(k)
    return poses
