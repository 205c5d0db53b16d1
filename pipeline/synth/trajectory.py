"""Where the synthetic car drives: a slice of a KITTI pose file, or a procedural KITTI-like drive.

Both give a `Trajectory`: the whole source drive (the world is built along all of it, so a slice
looks exactly like the same frames of the full drive) and the selected frames that are rendered
and written. Poses are ``T_w_cam0`` (KITTI: camera x right, y down, z forward; the world is the
first frame's camera 0, the road lies about `CAMERA_HEIGHT` below the camera along world +y).

The rows written to ``poses/NN.txt`` are the rendered poses to the last printed digit: a KITTI file's
selected rows are copied verbatim; procedural and re-based poses are printed with ``%.12e`` and parsed
back before rendering.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from advo.depth.errors import InputError

CAMERA_HEIGHT = 1.65  # metres of camera 0 above the road (KITTI)
POSE_FMT = "%.12e"


@dataclass(frozen=True)
class Trajectory:
    """``source_poses`` (M,4,4): the whole drive the world is built along; frames
    ``first .. first+len(lines)-1`` of it are rendered. ``lines``: the 12-value rows to write
    (re-based when asked); ``poses`` (N,4,4): the rendered poses (in the world's frame)."""

    source: str
    source_poses: np.ndarray
    first: int
    lines: tuple

    @property
    def poses(self) -> np.ndarray:
        return self.source_poses[self.first:self.first + len(self.lines)]

    def __len__(self) -> int:
        return len(self.lines)


def _format_rows(poses: np.ndarray) -> list[str]:
    rows = poses[:, :3, :].reshape(len(poses), 12)
    return [" ".join(POSE_FMT % v for v in row) for row in rows]


def _parse_rows(lines) -> np.ndarray:
    rows = np.array([[float(t) for t in line.split()] for line in lines], dtype=np.float64)
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    poses[:, :3, :] = rows.reshape(-1, 3, 4)
    return poses


def _select(n_total: int, start: int, frames: int | None, what: str) -> int:
    if start < 0:
        raise InputError(f"--start {start}: must be >= 0")
    if frames is None:
        if start >= n_total:
            raise InputError(f"{what}: has {n_total} poses; --start {start} leaves no frame")
        frames = n_total - start
    if frames < 1:
        raise InputError(f"--frames {frames}: must be >= 1")
    if start + frames > n_total:
        raise InputError(f"{what}: has {n_total} poses; --start {start} --frames {frames} needs {start + frames}")
    return frames


def rebased_lines(poses: np.ndarray) -> list[str]:
    """Rows of ``inv(poses[0]) @ poses`` (first frame = identity), printed as written."""
    rel = np.linalg.inv(poses[0]) @ poses
    rel[0] = np.eye(4)  # exactly, not to rounding
    return _format_rows(rel)


def from_kitti_file(path: str | os.PathLike, start: int = 0, frames: int | None = None,
                    rebase: bool = False) -> Trajectory:
    """Frames ``start .. start+frames-1`` of a KITTI pose file (12 values per line)."""
    from advo.vo.pose_io import read_kitti_poses  # validates: file:line on any malformed row

    path = Path(path)
    poses = read_kitti_poses(path)
    frames = _select(len(poses), start, frames, str(path))
    rows = [line.strip() for line in path.read_text().splitlines() if line.split()]
    if len(rows) != len(poses):  # pragma: no cover - read_kitti_poses skips exactly the blank lines
        raise InputError(f"{path}: could not match pose rows to lines")
    rows = rows[start:start + frames]
    if rebase:
        rows = rebased_lines(poses[start:start + frames])
    return Trajectory(source=str(path), source_poses=poses, first=start, lines=tuple(rows))


def procedural(frames: int, start: int = 0, seed: int = 0, seq: int = 0, dt: float = 0.1,
               rebase: bool = False) -> Trajectory:
    """A KITTI-like drive of ``start + frames`` frames at ``1/dt`` Hz; frames from ``start`` on are selected."""
    if start < 0:
        raise InputError(f"--start {start}: must be >= 0")
    if frames < 1:
        raise InputError(f"--frames {frames}: must be >= 1")
    poses = generate_drive(start + frames, np.random.default_rng([seed, seq, 101]), dt)
    poses = _parse_rows(_format_rows(poses))  # render exactly what is written
    sel = poses[start:]
    lines = rebased_lines(sel) if rebase else _format_rows(sel)
    return Trajectory(source="procedural", source_poses=poses, first=start, lines=tuple(lines))


def pitched(traj: Trajectory, pitch_deg: float, rebase: bool = False) -> Trajectory:
    """``traj`` with every camera tilted by ``pitch_deg`` about its x axis (nose up positive; see
    `advo.pipeline.synth.camera.pitch_matrix`); the rows to write are the tilted poses (printed and
    parsed back, re-based when asked). A pitch of 0 returns ``traj`` itself."""
    if pitch_deg == 0:
        return traj
    from advo.pipeline.synth.camera import pitch_matrix

    poses = _parse_rows(_format_rows(traj.source_poses @ pitch_matrix(pitch_deg)))
    sel = poses[traj.first:traj.first + len(traj)]
    lines = rebased_lines(sel) if rebase else _format_rows(sel)
    return Trajectory(source=traj.source, source_poses=poses, first=traj.first, lines=tuple(lines))


# ------------------------------------------------------------------------------ procedural generator
_DS = 0.1  # metres per step of the geometric plan
A_ACC, A_DEC, A_LAT = 1.3, 2.2, 2.0  # m/s^2: gentle, like KITTI's drives
V_MAX = 15.0


def _smooth(x: np.ndarray, sigma_steps: float) -> np.ndarray:
    r = int(3 * sigma_steps)
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma_steps) ** 2)
    k /= k.sum()
    return np.convolve(np.pad(x, r, mode="edge"), k, mode="valid")


def _plan(rng: np.random.Generator, length: float):
    """Curvature, speed limit and stops along the arc length (steps of `_DS`) of a drive >= ``length`` m."""
    kappa, vlim, stops = [], [], []  # stops: (step index, wait seconds)
    s = 0
    cruise = rng.uniform(8.0, 13.5)
    while s * _DS < length:
        straight = int(rng.uniform(40, 260) / _DS)
        kappa += [0.0] * straight
        vlim += [cruise] * straight
        s += straight
        if rng.random() < 0.15:  # traffic light on a straight
            stops.append((s - int(rng.uniform(5, 30) / _DS), rng.uniform(2, 12)))
        kind = rng.random()
        if kind < 0.45:  # intersection: a 90-degree turn, often after a stop
            radius = rng.uniform(9, 18)
            angle = math.pi / 2 * rng.choice([-1, 1]) * rng.uniform(0.9, 1.05)
            v_turn = min(cruise, math.sqrt(A_LAT * radius), rng.uniform(4.0, 6.5))
            if rng.random() < 0.4:
                stops.append((s - int(rng.uniform(3, 8) / _DS), rng.uniform(1, 8)))
        else:  # a bend of the street
            radius = rng.uniform(50, 300)
            angle = rng.uniform(0.15, 0.7) * rng.choice([-1, 1])
            v_turn = min(cruise, math.sqrt(A_LAT * radius))
        n = max(1, int(abs(angle) * radius / _DS))
        kappa += [angle / (n * _DS)] * n
        vlim += [v_turn] * n
        s += n
        cruise = float(np.clip(cruise + rng.normal(0, 1.5), 6.0, 14.0))
    kappa = _smooth(np.array(kappa), 3.0 / _DS)  # clothoid-like entry and exit
    vlim = np.minimum(np.array(vlim), V_MAX)
    return kappa, vlim, stops


def _speed_profile(vlim: np.ndarray, stops, v0: float) -> np.ndarray:
    v = vlim.copy()
    v[0] = min(v[0], v0)
    for i, _ in stops:
        if 0 <= i < len(v):
            v[i] = 0.0
    acc, dec = 2 * A_ACC * _DS, 2 * A_DEC * _DS
    for i in range(1, len(v)):
        v[i] = min(v[i], math.sqrt(v[i - 1] ** 2 + acc))
    for i in range(len(v) - 2, -1, -1):
        v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + dec))
    return v


def generate_drive(n_frames: int, rng: np.random.Generator, dt: float = 0.1) -> np.ndarray:
    """(n_frames, 4, 4) ``T_w_cam0`` of a drive: straights, turns, bends, stops, 0-15 m/s, gentle slopes."""
    length = n_frames * dt * V_MAX + 100.0
    kappa, vlim, stops = _plan(rng, length)
    v = _speed_profile(vlim, stops, v0=0.0 if rng.random() < 0.5 else vlim[0])
    wait = {i: w for i, w in stops}
    heading = np.concatenate([[0.0], np.cumsum(kappa[:-1] * _DS)])
    # Time along the plan: sub-steps of 10 ms; stops hold the car for their wait time.
    s_of_frame = np.empty(n_frames)
    idx, frac, t_hold, sub = 0, 0.0, 0.0, dt / 10
    for f in range(n_frames):
        s_of_frame[f] = (idx + frac) * _DS
        for _ in range(10):
            if t_hold > 0:
                t_hold -= sub
                continue
            j = min(idx, len(v) - 2)
            speed = max(v[j] + frac * (v[j + 1] - v[j]), 0.2)  # creep the last centimetres of a stop
            frac += speed * sub / _DS
            while frac >= 1.0:
                frac -= 1.0
                idx += 1
                if idx in wait:
                    t_hold, frac = wait.pop(idx), 0.0
    # Geometry of the plan: x/z from the heading, road height from slow hills (grade <= ~5%).
    steps = np.arange(len(kappa)) * _DS
    x = np.concatenate([[0.0], np.cumsum(np.sin(heading[:-1]) * _DS)])
    z = np.concatenate([[0.0], np.cumsum(np.cos(heading[:-1]) * _DS)])
    y_road = np.zeros(len(kappa))
    for _ in range(3):
        lam, phase = rng.uniform(150, 600), rng.uniform(0, 2 * math.pi)
        amp = rng.uniform(0.2, 1.0) * 0.016 * lam / (2 * math.pi)
        y_road += amp * (np.sin(2 * math.pi * steps / lam + phase) - math.sin(phase))
    noise = [_smooth(rng.normal(0, 1, len(kappa)), 2.0 / _DS) for _ in range(3)]
    noise = [n / (n.std() + 1e-12) for n in noise]

    def at(arr, s):
        return np.interp(s, steps, arr)

    s = s_of_frame
    psi = at(heading, s) + 0.002 * at(noise[0], s)
    grade = -np.gradient(y_road, _DS)  # world y is down: going up = y decreasing
    pitch = np.arctan(at(grade, s)) + 0.003 * at(noise[1], s)
    v_f = np.interp(s, steps, v)
    roll = 0.003 * at(noise[2], s) + 0.002 * v_f ** 2 * at(kappa, s)
    pos = np.stack([at(x, s), at(y_road, s) - CAMERA_HEIGHT, at(z, s)], axis=1)
    poses = np.tile(np.eye(4), (n_frames, 1, 1))
    poses[:, :3, :3] = _camera_rotation(psi, pitch, roll)
    poses[:, :3, 3] = pos
    return np.linalg.inv(poses[0]) @ poses


def _camera_rotation(psi: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """Camera axes (x right, y down, z forward) in a world with y down: heading psi (turning right
    increases it), pitch (nose up positive), roll (about the optical axis)."""
    n = len(psi)
    cp, sp, cy, sy, cr, sr = np.cos(pitch), np.sin(pitch), np.cos(psi), np.sin(psi), np.cos(roll), np.sin(roll)
    fwd = np.stack([sy * cp, -sp, cy * cp], axis=1)
    right = np.stack([cy, np.zeros(n), -sy], axis=1)
    down = np.cross(fwd, right)
    x = cr[:, None] * right + sr[:, None] * down
    y = -sr[:, None] * right + cr[:, None] * down
    return np.stack([x, y, fwd], axis=2)
