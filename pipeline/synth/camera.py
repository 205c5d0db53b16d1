"""The rendering camera of one drive: height over the road, pitch, and focal length.

KITTI's cameras sit 1.65 m over the road, level with the car, with a focal length of 0.58 image
widths. A drive of a scene family draws its own (`draw_camera`, ranges of a `CameraSpec`): the
height sets where `advo.pipeline.synth.path.RoadPath` lays the road, the pitch turns every pose
about its camera x axis (`pitch_matrix`; positive = nose up, KITTI axes: x right, y down, z
forward), and the focal scale multiplies fx and fy of the calibration template
(`advo.pipeline.synth.calib.make_rig`). All three are recorded: the height and pitch in
``synth_config.yaml`` (``camera_height_m``, ``camera_pitch_deg``), the focal length in calib.txt.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

KITTI_HEIGHT_M = 1.65  # metres of KITTI's cameras over the road


@dataclass(frozen=True)
class CameraSpec:
    """Ranges of a drive's camera: height over the road (m), pitch (degrees, nose up positive) and
    focal scale (fx and fy as a multiple of KITTI's, so fx/W spans about 0.46-0.72)."""

    height_m: tuple[float, float] = (1.4, 1.9)
    pitch_deg: tuple[float, float] = (-1.5, 1.0)
    focal_scale: tuple[float, float] = (0.8, 1.25)


@dataclass(frozen=True)
class Camera:
    height_m: float = KITTI_HEIGHT_M
    pitch_deg: float = 0.0
    focal_scale: float = 1.0


def draw_camera(rng: np.random.Generator, spec: CameraSpec | None) -> Camera:
    """The camera of one drive; KITTI's (`Camera()`) when ``spec`` is None. Values are rounded to what
    the configuration file prints (4 decimals), so the recorded camera is the rendered one."""
    if spec is None:
        return Camera()
    h, p, f = (round(float(rng.uniform(*r)), 4) for r in (spec.height_m, spec.pitch_deg, spec.focal_scale))
    return Camera(height_m=h, pitch_deg=p, focal_scale=f)


def pitch_matrix(pitch_deg: float) -> np.ndarray:
    """(4,4) rotation about the camera x axis by ``pitch_deg`` (nose up positive, y down): right-multiply
    a ``T_w_cam`` by it to tilt that camera."""
    a = math.radians(pitch_deg)
    c, s = math.cos(a), math.sin(a)
    T = np.eye(4)
    T[1, 1], T[1, 2], T[2, 1], T[2, 2] = c, -s, s, c
    return T
