"""An analytic little world for the AD-VO tests: ground plane and vertical pillars, exact disparity.

The camera (KITTI frame: x right, y down, z forward, 1.65 m above the road) drives a trajectory with
varying speed and yaw rate; pillars stand on both sides of the path. Disparity (fraction of image width)
is ray-cast exactly, 0 where a ray sees sky. Independent of the project's renderer, so the tests of the
learning code do not depend on it.
"""
from __future__ import annotations

import numpy as np

from advo.vo.geometry import euler_to_matrix

CAM_HEIGHT = 1.65
BASELINE = 0.54
FX_OVER_W = 718.856 / 1241.0  # KITTI's focal length as a fraction of the image width


def trajectory(n: int, seed: int = 0) -> np.ndarray:
    """(n, 4, 4) T_w_cam: speed 0.4..1.6 m/frame and yaw rate up to 0.05 rad/frame, varying smoothly."""
    rng = np.random.default_rng(seed)
    phase = rng.uniform(0, 2 * np.pi, 2)
    poses = np.tile(np.eye(4), (n, 1, 1))
    yaw, pos = 0.0, np.zeros(3)
    for k in range(n):
        poses[k, :3, :3] = euler_to_matrix(np.array([0.0, yaw, 0.0]))
        poses[k, :3, 3] = pos
        speed = 1.0 + 0.6 * np.sin(0.45 * k + phase[0])
        yaw_rate = 0.05 * np.sin(0.3 * k + phase[1])
        pos = pos + poses[k, :3, :3] @ np.array([0.0, 0.0, speed])
        yaw += yaw_rate
    return poses


def pillars(poses: np.ndarray, seed: int = 0, spacing: float = 2.5) -> np.ndarray:
    """(M, 3) pillars (x, z, radius) beside the path, none within 3 m of it."""
    rng = np.random.default_rng(seed + 1)
    out = []
    centre = poses[:, :3, 3]
    for k in range(len(poses)):
        if k and np.linalg.norm(centre[k] - centre[k - 1]) < 1e-9:
            continue
        right = poses[k, :3, 0]
        for _ in range(2):
            side = rng.choice([-1.0, 1.0])
            p = centre[k] + right * side * rng.uniform(3.5, 9.0) + poses[k, :3, 2] * rng.uniform(0, spacing * 4)
            out.append([p[0], p[2], rng.uniform(0.2, 0.6)])
    # Far pillars ahead so the last frames still see structure.
    for _ in range(12):
        p = centre[-1] + poses[-1, :3, 2] * rng.uniform(5, 25) + poses[-1, :3, 0] * rng.uniform(-10, 10)
        out.append([p[0], p[2], rng.uniform(0.3, 0.8)])
    return np.array(out)


def render(pose: np.ndarray, pillar_set: np.ndarray, size: tuple[int, int], top: float = -3.0) -> tuple[np.ndarray, np.ndarray]:
    """Exact depth (H, W) float64 metres (inf = sky) and a textured grey image (H, W) uint8 from ``pose``.

    Texture is fixed to the world: a 1 m checkerboard with fine stripes on the road, bands around and
    along each pillar, a flat sky.
    """
    w, h = size
    fx = FX_OVER_W * w
    fy, cx, cy = fx, w / 2, h / 2
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    d_cam = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], -1)  # z = 1: ray parameter = depth
    R, o = pose[:3, :3], pose[:3, 3]
    d = d_cam @ R.T
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = np.where(d[..., 1] > 1e-6, (CAM_HEIGHT - o[1]) / d[..., 1], np.inf)
    gx, gz = o[0] + depth * d[..., 0], o[2] + depth * d[..., 2]
    with np.errstate(invalid="ignore"):
        tex = np.where(np.isfinite(depth), 90 + 60 * ((np.floor(gx) + np.floor(gz)) % 2) + 30 * np.sin(7 * gz) * np.sin(5 * gx), 230.0)
    dx, dz = d[..., 0], d[..., 2]
    a = dx**2 + dz**2
    for k, (px, pz, r) in enumerate(pillar_set):
        ox, oz = o[0] - px, o[2] - pz
        b = 2 * (dx * ox + dz * oz)
        c = ox**2 + oz**2 - r**2
        disc = b**2 - 4 * a * c
        with np.errstate(invalid="ignore"):
            t = (-b - np.sqrt(disc)) / (2 * a)
        y_hit = o[1] + t * d[..., 1]
        ok = (disc > 0) & (t > 0.1) & (y_hit > top) & (y_hit < CAM_HEIGHT) & (t < depth)
        angle = np.arctan2(o[2] + t * dz - pz, o[0] + t * dx - px)
        band = 40 + 25 * (k % 5) + 50 * (np.sin(6 * angle) > 0) + 40 * (np.sin(4 * y_hit) > 0)
        depth = np.where(ok, t, depth)
        tex = np.where(ok, band, tex)
    return depth, np.clip(tex, 0, 255).astype(np.uint8)


def render_disparity(pose: np.ndarray, pillar_set: np.ndarray, size: tuple[int, int], top: float = -3.0) -> np.ndarray:
    """Exact disparity (fraction of width), float32 (H, W), of ground and pillars seen from ``pose``; 0 = sky."""
    depth, _ = render(pose, pillar_set, size, top)
    finite = np.isfinite(depth)
    return np.where(finite, FX_OVER_W * BASELINE / np.where(finite, depth, 1.0), 0.0).astype(np.float32)


def sequence(n: int, size: tuple[int, int], seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(disparity (n, H, W) float32, poses (n, 4, 4)) of one drive through the pillar world."""
    poses = trajectory(n, seed)
    world = pillars(poses, seed)
    return np.stack([render_disparity(p, world, size) for p in poses]), poses


def write_odometry(root, name: str, n: int, size: tuple[int, int], seed: int = 0, max_depth: float = 250.0):
    """Write a KITTI odometry layout of one drive: image_2 (textured, RGB), depth_2 (uint16 m*256, 0 = sky
    or beyond ``max_depth``), calib.txt (camera 2 = camera 0, camera 3 0.54 m to its right), times.txt
    and poses/NAME.txt. Returns (poses (n, 4, 4), depth (n, H, W) float32 as stored)."""
    import cv2
    from pathlib import Path

    root = Path(root)
    seq = root / "sequences" / name
    (seq / "image_2").mkdir(parents=True, exist_ok=True)
    (seq / "depth_2").mkdir(exist_ok=True)
    (root / "poses").mkdir(exist_ok=True)
    poses = trajectory(n, seed)
    world = pillars(poses, seed)
    w, h = size
    fx = FX_OVER_W * w
    K = f"{fx:.12e} 0 {w / 2:.12e}"
    rows = []
    for cam, tx in ((0, 0.0), (1, -fx * BASELINE), (2, 0.0), (3, -fx * BASELINE)):
        rows.append(f"P{cam}: {K} {tx:.12e} 0 {fx:.12e} {h / 2:.12e} 0 0 0 1 0")
    (seq / "calib.txt").write_text("\n".join(rows) + "\n")
    (seq / "times.txt").write_text("".join(f"{0.1 * k:.6e}\n" for k in range(n)))
    np.savetxt(root / "poses" / f"{name}.txt", poses[:, :3].reshape(n, 12), fmt="%.12e")
    stored = []
    for k, pose in enumerate(poses):
        depth, grey = render(pose, world, size)
        depth = np.where(np.isfinite(depth) & (depth < max_depth), depth, 0.0)
        raw = np.round(depth * 256).astype(np.uint16)
        cv2.imwrite(str(seq / "depth_2" / f"{k:06d}.png"), raw)
        tint = np.stack([grey, np.clip(grey * 0.9 + 10, 0, 255), np.clip(grey * 0.8 + 20, 0, 255)], -1).astype(np.uint8)
        cv2.imwrite(str(seq / "image_2" / f"{k:06d}.png"), tint)
        stored.append(raw.astype(np.float32) / 256)
    return poses, np.stack(stored)
