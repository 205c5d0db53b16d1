"""The car's volume along a drive of a synthetic-world `Session`: rays that fill it, and the check that
nothing of the world is inside (shared by the world and family tests)."""
from __future__ import annotations

import numpy as np

from advo.pipeline.synth.trajectory import CAMERA_HEIGHT


def car_rays(T: np.ndarray, camera_height: float = CAMERA_HEIGHT) -> tuple[np.ndarray, np.ndarray]:
    """Rays filling the car's volume (camera-0 frame: 1.8 m wide, from 0.4 m above the road to 0.3 m
    above the camera, 3 m behind to 1.5 m ahead of it) on a 10 cm grid along each of its three axes,
    each exactly as long as the box: a hit with t < 1 is something inside. In the world frame."""
    lo = np.array([-0.9, -0.3, -3.0])
    hi = np.array([0.9, camera_height - 0.4, 1.5])
    axes = [np.linspace(lo[a], hi[a], int(round((hi[a] - lo[a]) / 0.1)) + 1) for a in range(3)]
    o, d = [], []
    for a in range(3):
        b, c = [x for x in range(3) if x != a]
        B, C = np.meshgrid(axes[b], axes[c], indexing="ij")
        start = np.zeros((B.size, 3))
        start[:, a], start[:, b], start[:, c] = lo[a], B.ravel(), C.ravel()
        step = np.zeros(3)
        step[a] = hi[a] - lo[a]
        o.append(start)
        d.append(np.broadcast_to(step, start.shape))
    o, d = np.concatenate(o), np.concatenate(d)
    R, t = T[:3, :3], T[:3, 3]
    return o @ R.T + t, d @ R.T


def assert_clear(session, frames) -> int:
    """Casts `car_rays` of each of ``frames`` into its scene; asserts nothing is hit; returns the count."""
    checked = 0
    for i in frames:
        T = session.traj.poses[i]
        keys = session.world.active(T[:3, 3], float(session.path.frame_s[session.traj.first + i]))
        session.renderer.set_mesh(session.world.mesh(keys))
        o, d = car_rays(T, session.path.camera_height)
        t = session.renderer.cast(np.concatenate([o, d], 1).astype(np.float32))["t_hit"]
        assert (t > 1.0).all(), f"frame {i}: geometry inside the car's volume"
        checked += 1
    return checked
