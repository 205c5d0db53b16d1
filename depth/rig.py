"""The stereo rig, in one place: disparity <-> depth, a camera's stereo partner and baseline, resized intrinsics.

Pure numpy (no `pipeline` import): every stage that turns a disparity into metres, picks a camera's
stereo partner or rescales a camera's intrinsics calls these functions.

Disparity (the depth net's output, and what the cache stores) is a FRACTION OF IMAGE WIDTH:

    depth_m = (fx / W) * baseline_m / disparity          disparity = (fx / W) * baseline_m / depth_m

``fx / W`` does not change when an image is resized, so a disparity map of any resolution converts
with the same two numbers.

Which rig (`choose_baseline`): a monocular net trained on stereo pairs learns the disparities of ITS
TRAINING RIG. What it sees of a scene is angular (an object's apparent size as a fraction of the width,
proportional to ``fx / W``), so for another camera the metric depth is
``(fx / W of the INPUT camera) * (baseline of the TRAINING rig) / disparity``. The baseline is therefore,
in this order: an explicit ``--baseline`` (an override, always wins), the training rig recorded in the
depth checkpoint's ``meta`` (and copied into the disparity cache's identity), and only for an old
checkpoint without that record the input's own stereo calibration (its camera's stereo partner).

Stereo partner: KITTI's grey pair 0 <-> 1 and colour pair 2 <-> 3. The baseline of a rectified pair is
read from the projections as KITTI's devkit and pykitti do: ``(P_left[0,3] - P_right[0,3]) / fx``.

Intrinsics of a resized image (`scale_intrinsics`, `scale_projection`, `map_pixels`): ONE convention,
the exact one for how images are resized here (OpenCV ``cv2.resize`` and torch ``F.interpolate(...,
align_corners=False)``): pixel centres sit at integer coordinates and resizing by ``s = W'/W`` maps a
pixel centre ``x`` to ``x' = (x + 0.5) * s - 0.5``. So ``fx' = fx * s`` and ``cx' = (cx + 0.5) * s - 0.5``
(same for y). Plain scaling (``cx' = cx * s``, Monodepth's) is off by ``(s - 1) / 2`` pixels.
"""
from __future__ import annotations

import numpy as np

from advo.depth.errors import InputError

__all__ = ["STEREO_PARTNER", "stereo_partner", "pair_baseline", "fx_over_width", "disparity_to_depth",
           "depth_to_disparity", "training_rig", "choose_baseline", "scale_intrinsics", "scale_projection",
           "map_pixels"]

STEREO_PARTNER = {0: 1, 1: 0, 2: 3, 3: 2}  # KITTI's grey (0, 1) and colour (2, 3) pairs


# ------------------------------------------------------------------------------------------ the rig
def stereo_partner(cam: int) -> int:
    """The other camera of ``cam``'s stereo pair: 0 <-> 1 (grey), 2 <-> 3 (colour)."""
    try:
        return STEREO_PARTNER[int(cam)]
    except KeyError:
        raise ValueError(f"camera {cam} has no stereo partner (cameras 0-3: 0<->1 grey, 2<->3 colour)") from None


def pair_baseline(P_left: np.ndarray, P_right: np.ndarray) -> float:
    """Metres from ``left`` to ``right`` of two rectified (3, 4) projections: ``(P_l[0,3] - P_r[0,3]) / fx_l``.

    Positive when ``right`` is to the right of ``left`` (the sub-millimetre y/z entries are ignored, as
    KITTI's devkit and pykitti do)."""
    P_left, P_right = np.asarray(P_left, np.float64), np.asarray(P_right, np.float64)
    return float((P_left[0, 3] - P_right[0, 3]) / P_left[0, 0])


def fx_over_width(K: np.ndarray, width: int) -> float:
    """``fx / W`` of intrinsics ``K`` (3, 3) (or a (3, 4) projection) for images ``width`` pixels wide."""
    if not width > 0:
        raise ValueError(f"image width must be positive, got {width}")
    return float(np.asarray(K)[0, 0] / width)


def disparity_to_depth(disparity: np.ndarray, fx_over_width: float, baseline_m: float,
                       invalid: float = 0.0) -> np.ndarray:
    """Disparity as a fraction of width (any shape) -> depth in metres, float32.

    ``depth = (fx / W) * baseline / disparity``; a non-finite or non-positive disparity (sky) gives
    ``invalid`` (0 = no depth; pass ``np.inf`` for "infinitely far"). ValueError unless fx/W, baseline > 0.
    """
    if not (fx_over_width > 0 and baseline_m > 0):
        raise ValueError(f"disparity_to_depth: need fx/W > 0 and baseline > 0, got {fx_over_width}, {baseline_m}")
    disparity = np.asarray(disparity, dtype=np.float32)
    ok = np.isfinite(disparity) & (disparity > 0)
    depth = np.full(disparity.shape, invalid, dtype=np.float32)
    depth[ok] = np.float32(fx_over_width * baseline_m) / disparity[ok]
    return depth


def depth_to_disparity(depth: np.ndarray, fx_over_width: float, baseline_m: float) -> np.ndarray:
    """Depth in metres (any shape, 0 / non-finite = none) -> disparity as a fraction of width, float32 (0 = none)."""
    if not (fx_over_width > 0 and baseline_m > 0):
        raise ValueError(f"depth_to_disparity: need fx/W > 0 and baseline > 0, got {fx_over_width}, {baseline_m}")
    depth = np.asarray(depth, dtype=np.float32)
    ok = np.isfinite(depth) & (depth > 0)
    disp = np.zeros(depth.shape, dtype=np.float32)
    disp[ok] = np.float32(fx_over_width * baseline_m) / depth[ok]
    return disp


def training_rig(meta: dict | None) -> dict | None:
    """``{"baseline_m", "fx_over_width"}`` of the rig a depth net was trained on, from its checkpoint's
    ``meta`` (what depth training records); None for a checkpoint without that record."""
    meta = meta or {}
    try:
        baseline = float(meta.get("baseline_m") or 0.0)
        fx_w = meta.get("fx_over_width")
        fx_w = float(fx_w) if fx_w is not None else None
    except (TypeError, ValueError):
        return None
    if not (np.isfinite(baseline) and baseline > 0):
        return None
    return {"baseline_m": baseline, "fx_over_width": fx_w if fx_w is not None and np.isfinite(fx_w) and fx_w > 0 else None}


def choose_baseline(explicit: float | None, trained: dict | None, input_baseline: float | None) -> tuple[float | None, str]:
    """The baseline for metric depth, and where it came from (see the module docstring).

    ``explicit`` (``--baseline``) > ``trained`` (`training_rig` of the checkpoint or cache) >
    ``input_baseline`` (the input's own stereo pair). (None, "unknown") when none is known."""
    if explicit is not None:
        if not explicit > 0:
            raise InputError(f"baseline {explicit} must be > 0 metres")
        return float(explicit), "given"
    if trained and trained.get("baseline_m"):
        return float(trained["baseline_m"]), "training rig (checkpoint)"
    if input_baseline is not None and input_baseline > 0:
        return float(input_baseline), "input calibration"
    return None, "unknown"


# ------------------------------------------------------------------------------- resized intrinsics
def _pixel_map(from_size: tuple[int, int], to_size: tuple[int, int]) -> np.ndarray:
    """(3, 3) affine map of pixel coordinates of an image of ``from_size`` (W, H) resized to ``to_size``."""
    (W, H), (w, h) = from_size, to_size
    if min(W, H, w, h) <= 0:
        raise ValueError(f"image sizes must be positive, got {from_size} -> {to_size}")
    sx, sy = w / W, h / H
    return np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])


def scale_intrinsics(K: np.ndarray, from_size: tuple[int, int], to_size: tuple[int, int]) -> np.ndarray:
    """(3, 3) intrinsics of an image of ``from_size`` (W, H) -> those of the image resized to ``to_size``:
    ``fx' = fx * sx``, ``cx' = (cx + 0.5) * sx - 0.5`` (same for y; see the module docstring)."""
    return _pixel_map(from_size, to_size) @ np.asarray(K, dtype=np.float64)


def scale_projection(P: np.ndarray, from_size: tuple[int, int], to_size: tuple[int, int]) -> np.ndarray:
    """(3, 4) rectified projection ``[K | K t]`` for images of ``from_size`` -> for the images resized to
    ``to_size``: ``K`` as `scale_intrinsics`, column 3 rows 0/1 scaled by ``sx``, ``sy``. So the camera
    offset ``P[0,3] / fx`` (KITTI's reading, `pair_baseline`) and the baseline do not change with the
    size; this equals the pixel map applied to the whole projection up to KITTI's sub-millimetre z offset
    ``P[2,3]`` (below 0.002 px), which that reading ignores too."""
    P = np.asarray(P, dtype=np.float64)
    out = np.empty((3, 4))
    out[:, :3] = scale_intrinsics(P[:, :3], from_size, to_size)
    out[:, 3] = P[:, 3] * [to_size[0] / from_size[0], to_size[1] / from_size[1], 1.0]
    return out


def map_pixels(pixels: np.ndarray, from_size: tuple[int, int], to_size: tuple[int, int]) -> np.ndarray:
    """(M, 2) pixel coordinates (u, v) in an image of ``from_size`` -> the same points in the image resized
    to ``to_size``: ``u' = (u + 0.5) * sx - 0.5`` (same for v)."""
    A = _pixel_map(from_size, to_size)
    pixels = np.asarray(pixels, dtype=np.float64)
    return pixels * A[[0, 1], [0, 1]] + A[:2, 2]
