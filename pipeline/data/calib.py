"""KITTI's rectified calibration: `Calib` and the parsers of the odometry and raw calibration files.

- odometry: ``ROOT/sequences/NN/calib.txt`` (``P0..P3``, optional ``Tr``), `read_odometry_calib`;
- raw: ``ROOT/DATE/calib_cam_to_cam.txt`` (``P_rect_0X``, ``S_rect_0X``, ``R_rect_00``) with the optional
  ``calib_velo_to_cam.txt``, `read_raw_calib`.

Conventions
- Camera numbers are 0..3 (0/1 grey left/right, 2/3 colour left/right).
- ``Calib.P[cam]`` is the rectified 3x4 projection of camera ``cam`` in rectified camera-0
  coordinates, for images of size ``Calib.image_size(cam)``. ``T_cam_cam0(cam)`` and ``baseline`` use
  the x offsets ``P[cam][0,3] / P[cam][0,0]`` (pykitti's and the devkit's rectified convention; the
  sub-millimetre y/z entries of ``P[:,3]`` are ignored). Stereo partners, baselines and resized
  intrinsics follow `advo.depth.rig` (the one place for those rules).

Calibration files are parsed with pykitti's rules (``KEY: numbers`` per line, non-numeric values only
for ``calib_time``), plus line-level validation that pykitti does not do: a malformed line, a missing
key or a wrong value count raises `InputError` naming the file and line.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from advo.depth.errors import InputError
from advo.depth.rig import choose_baseline, fx_over_width, pair_baseline, scale_projection, stereo_partner

CAMERAS = (0, 1, 2, 3)
_TEXT_KEYS = {"calib_time"}  # the only non-numeric values in KITTI calibration files

__all__ = ["CAMERAS", "Calib", "check_intrinsics", "read_calib_file", "read_odometry_calib", "read_raw_calib"]


def check_intrinsics(values, size: tuple[int, int] | None, source: str) -> tuple[float, float, float, float]:
    """The one check of a pinhole camera, wherever it comes from (a flag, a config, a calibration file).

    ``values``: (fx, fy, cx, cy) in pixels of images of ``size`` (W, H) (None: size unknown, the principal
    point is not checked). Exactly four finite numbers, fx > 0, fy > 0, 0 <= cx < W and 0 <= cy < H, else a
    one-line `InputError` that starts with ``source``. Returns the four values as floats.
    """
    try:
        vals = [float(v) for v in values]
    except (TypeError, ValueError):
        raise InputError(f"{source}: intrinsics must be four numbers FX FY CX CY, got {values!r}") from None
    if len(vals) != 4:
        raise InputError(f"{source}: intrinsics must be exactly four numbers FX FY CX CY, got {len(vals)}: {values!r}")
    fx, fy, cx, cy = vals
    if not np.isfinite(vals).all():
        raise InputError(f"{source}: intrinsics fx={fx:g} fy={fy:g} cx={cx:g} cy={cy:g} must be finite")
    if not (fx > 0 and fy > 0):
        raise InputError(f"{source}: focal lengths fx={fx:g} fy={fy:g} must be positive")
    if size is not None:
        W, H = size
        if not (0 <= cx < W and 0 <= cy < H):
            raise InputError(f"{source}: principal point cx={cx:g} cy={cy:g} lies outside the {W}x{H} image "
                             f"(need 0 <= cx < {W}, 0 <= cy < {H}; pixels of the given images)")
    return fx, fy, cx, cy


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Calib:
    """Rectified calibration of one sequence.

    ``P``: cam -> (3,4) float64 projection; ``sizes``: cam -> (W,H) the image size ``P`` refers to;
    ``T_cam0_velo``: (4,4) velodyne -> rectified camera 0, or None.
    """

    P: dict[int, np.ndarray]
    sizes: dict[int, tuple[int, int]]
    T_cam0_velo: np.ndarray | None = None
    source: str = field(default="", compare=False)

    def __post_init__(self):
        object.__setattr__(self, "P", {int(c): _readonly(p) for c, p in self.P.items()})
        object.__setattr__(self, "sizes", {int(c): (int(s[0]), int(s[1])) for c, s in self.sizes.items()})
        if self.T_cam0_velo is not None:
            object.__setattr__(self, "T_cam0_velo", _readonly(self.T_cam0_velo))
        for c, p in self.P.items():
            if p.shape != (3, 4):
                raise ValueError(f"P[{c}] must be (3,4), got {p.shape}")
            if c not in self.sizes:
                raise ValueError(f"no image size for camera {c}")

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Calib):
            return NotImplemented
        same_velo = (self.T_cam0_velo is None) == (other.T_cam0_velo is None) and (
            self.T_cam0_velo is None or np.array_equal(self.T_cam0_velo, other.T_cam0_velo))
        return (self.sizes == other.sizes and self.P.keys() == other.P.keys() and same_velo
                and all(np.array_equal(self.P[c], other.P[c]) for c in self.P))

    __hash__ = None  # holds arrays

    def _p(self, cam: int) -> np.ndarray:
        if cam not in self.P:
            raise InputError(f"{self.source or 'calibration'}: no camera {cam} (has {sorted(self.P)})")
        return self.P[cam]

    def K(self, cam: int = 2) -> np.ndarray:
        """(3,3) intrinsics of camera ``cam`` (left 3x3 of its projection)."""
        return np.array(self._p(cam)[:, :3])

    def image_size(self, cam: int = 2) -> tuple[int, int]:
        """(W, H) of the images ``P[cam]`` refers to."""
        self._p(cam)
        return self.sizes[cam]

    def baseline(self, left: int = 2, right: int = 3) -> float:
        """Stereo baseline in metres, ``(P[left][0,3] - P[right][0,3]) / fx``; positive when ``right`` is right of ``left``."""
        return pair_baseline(self._p(left), self._p(right))

    def has_stereo_partner(self, cam: int) -> bool:
        """Whether the calibration holds ``cam``'s stereo partner (`advo.depth.rig.stereo_partner`)."""
        return cam in self.P and stereo_partner(cam) in self.P

    def stereo_baseline(self, cam: int = 2) -> float:
        """Metres between ``cam`` and its stereo partner (0 <-> 1, 2 <-> 3), positive either way round."""
        return abs(self.baseline(cam, stereo_partner(cam)))

    def disparity_baseline(self, cam: int, explicit: float | None, trained: dict | None,
                           rig_source: str) -> tuple[float, str]:
        """The baseline the depth net's disparities of camera ``cam`` encode, and where it came from:
        `advo.depth.rig.choose_baseline` over ``explicit`` (``--baseline``), ``trained`` (the training rig of
        ``rig_source``, a checkpoint or cache) and this calibration's stereo pair. InputError when none
        is known."""
        own = self.stereo_baseline(cam) if self.has_stereo_partner(cam) else None
        baseline, source = choose_baseline(explicit, trained, own)
        if baseline is None:
            raise InputError(f"{rig_source}: records no training rig and {self.source or 'the input calibration'} has no "
                             f"stereo partner of camera {cam} (camera {stereo_partner(cam)}) with a positive baseline: "
                             "pass --baseline METRES, the baseline the depth net was trained with (it gives the "
                             "disparity its metric scale)")
        return baseline, source

    def fx_over_width(self, cam: int = 2) -> float:
        """``fx / W`` of camera ``cam`` (unchanged by resizing; `advo.depth.rig.disparity_to_depth`)."""
        return fx_over_width(self._p(cam), self.sizes[cam][0])

    def T_cam_cam0(self, cam: int) -> np.ndarray:
        """(4,4) rectified camera 0 -> camera ``cam`` (a pure x translation of ``P[cam][0,3]/fx``)."""
        p = self._p(cam)
        T = np.eye(4)
        T[0, 3] = p[0, 3] / p[0, 0]
        return T

    def scaled(self, W: int, H: int) -> "Calib":
        """The same cameras for images resized to (W, H): every P mapped by `advo.depth.rig.scale_projection`
        (pixel centres kept: ``cx' = (cx + 0.5) * W/W0 - 0.5``). ``fx / W``, the camera offsets and the
        baseline do not change.
        """
        if W <= 0 or H <= 0:
            raise ValueError(f"image size must be positive, got {(W, H)}")
        P = {c: scale_projection(p, self.sizes[c], (W, H)) for c, p in self.P.items()}
        return Calib(P=P, sizes={c: (W, H) for c in self.P}, T_cam0_velo=self.T_cam0_velo, source=self.source)


def read_calib_file(path: str | os.PathLike, required: dict[str, int]) -> dict[str, np.ndarray]:
    """Parse a KITTI ``KEY: v1 v2 ...`` calibration file -> {key: float64 array}.

    ``required`` maps keys that must be present to their value counts; any key present with a known
    count is checked too. Blank lines are skipped. `InputError` (file and line) on a malformed line.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise InputError(f"{path}: calibration file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read calibration ({exc})") from None
    data: dict[str, np.ndarray] = {}
    for lineno, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        key, sep, value = line.partition(":")
        key = key.strip()
        if not sep or not key or len(key.split()) != 1:
            raise InputError(f"{path}:{lineno}: malformed line, expected 'KEY: numbers'")
        if key in _TEXT_KEYS:
            continue
        try:
            vals = np.array([float(x) for x in value.split()], dtype=np.float64)
        except ValueError:
            raise InputError(f"{path}:{lineno}: {key} has a value that is not a number") from None
        if not np.isfinite(vals).all():
            raise InputError(f"{path}:{lineno}: {key} has NaN or infinite values")
        if key in required and vals.size != required[key]:
            raise InputError(f"{path}:{lineno}: {key} has {vals.size} values, expected {required[key]}")
        data[key] = vals
    missing = [k for k in required if k not in data]
    if missing:
        raise InputError(f"{path}: missing {', '.join(missing)}")
    return data


def read_odometry_calib(path: str | os.PathLike, sizes: dict[int, tuple[int, int]], for_these_images: bool = False) -> Calib:
    """Odometry ``calib.txt`` (``P0..P3`` and optional ``Tr``) -> `Calib` for images of ``sizes``.

    Every projection passes `check_intrinsics`; its principal point is checked against ``sizes`` only
    ``for_these_images`` (a ``--calib`` file given for a folder or video): a sequence's own calib.txt
    states no size, and copies of KITTI resized on disk keep the original one."""
    path = Path(path)
    data = read_calib_file(path, {f"P{c}": 12 for c in CAMERAS})
    if "Tr" in data and data["Tr"].size != 12:
        raise InputError(f"{path}: Tr has {data['Tr'].size} values, expected 12")
    P = {c: data[f"P{c}"].reshape(3, 4) for c in CAMERAS}
    _check_projections(path, P, sizes if for_these_images else None, "P{}")
    T = None
    if "Tr" in data:
        T = np.vstack([data["Tr"].reshape(3, 4), [0.0, 0.0, 0.0, 1.0]])
    return Calib(P=P, sizes=dict(sizes), T_cam0_velo=T, source=str(path))


def read_raw_calib(date_dir: str | os.PathLike) -> Calib:
    """Raw ``DATE/calib_cam_to_cam.txt`` (+ ``calib_velo_to_cam.txt`` if present) -> `Calib`.

    Sizes are the rectified sizes ``S_rect_0X`` of the file.
    """
    date_dir = Path(date_dir)
    c2c = date_dir / "calib_cam_to_cam.txt"
    req = {f"P_rect_0{c}": 12 for c in CAMERAS} | {f"S_rect_0{c}": 2 for c in CAMERAS} | {"R_rect_00": 9}
    data = read_calib_file(c2c, req)
    P = {c: data[f"P_rect_0{c}"].reshape(3, 4) for c in CAMERAS}
    sizes = {}
    for c in CAMERAS:
        w, h = data[f"S_rect_0{c}"]
        if w <= 0 or h <= 0 or w != int(w) or h != int(h):
            raise InputError(f"{c2c}: S_rect_0{c} = {w:g} {h:g} is not an image size")
        sizes[c] = (int(w), int(h))
    _check_projections(c2c, P, sizes, "P_rect_0{}")
    T = None
    v2c = date_dir / "calib_velo_to_cam.txt"
    if v2c.exists():
        rigid = read_calib_file(v2c, {"R": 9, "T": 3})
        T_unrect = np.eye(4)
        T_unrect[:3, :3] = rigid["R"].reshape(3, 3)
        T_unrect[:3, 3] = rigid["T"]
        R_rect = np.eye(4)
        R_rect[:3, :3] = data["R_rect_00"].reshape(3, 3)
        T = R_rect @ T_unrect  # P_rect_00 has no x offset, as pykitti: T0 @ R_rect_00 @ T_velo
    return Calib(P=P, sizes=sizes, T_cam0_velo=T, source=str(c2c))


def _check_projections(path: Path, P: dict[int, np.ndarray], sizes: dict[int, tuple[int, int]] | None, key: str) -> None:
    """Every projection is a camera (`check_intrinsics`, principal point inside ``sizes[c]`` when known)."""
    for c, p in P.items():
        size = sizes.get(c) if sizes else None
        check_intrinsics((p[0, 0], p[1, 1], p[0, 2], p[1, 2]), size, f"{path}: {key.format(c)}")
        if p[2, 2] == 0:
            raise InputError(f"{path}: {key.format(c)} has a zero in row 3, column 3: not a camera projection")
