"""The synthetic stereo rig: KITTI's real calibration, scaled to the output size, exactly rectified.

Two templates (the numbers of KITTI's own files, so the output reads like KITTI):

- odometry: ``calib.txt`` of odometry sequence 00 (images 1241x376): ``P0..P3`` and ``Tr``.
- raw: the 2011_09_26 calibration (rectified images 1242x375): ``calib_cam_to_cam.txt``,
  ``calib_velo_to_cam.txt``, ``calib_imu_to_velo.txt``.

Scaling to an output size (W, H) multiplies rows 0 and 1 of every projection by ``W/W0`` and
``H/H0`` (plain scaling, no half-pixel shift), so ``fx/W`` and the baseline do not change; a focal
scale (scene families' cameras) then multiplies fx and fy. This DEFINES
the synthetic camera at its size (images are rendered with it and the written calibration describes
them exactly); it is not an image resize. Resizing images (``Calib.scaled``, the pipeline's resizes)
follows `advo.depth.rig`'s pixel-centre convention, so scaling the written calibration back to KITTI's size
gives KITTI's fx exactly and its principal point moved by ``(W0/W - 1) / 2`` pixels.

KITTI's rectified projections hold sub-millimetre y/z offsets in ``P[:,3]`` that every consumer
(pykitti, the devkit) ignores: camera ``c`` sits at ``x = -P[c][0,3]/fx`` in camera-0 coordinates.
The synthetic rig is built to exactly that reading: ``P_c = K [I | (tx_c, 0, 0)]`` with
``tx_c = P_c[0,3] / fx`` of the template, so disparity is exactly ``fx * B / depth`` and rows align.
The written numbers are rounded to the files' print format and parsed back before rendering, so the
files describe the rendered images to the last printed digit.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ODOMETRY_SIZE = (1241, 376)
# KITTI odometry sequence 00, calib.txt (row-major 3x4).
ODOMETRY_P = {
    0: [7.188560000000e02, 0.0, 6.071928000000e02, 0.0, 0.0, 7.188560000000e02, 1.852157000000e02, 0.0, 0.0, 0.0, 1.0, 0.0],
    1: [7.188560000000e02, 0.0, 6.071928000000e02, -3.861448000000e02, 0.0, 7.188560000000e02, 1.852157000000e02, 0.0, 0.0, 0.0, 1.0, 0.0],
    2: [7.188560000000e02, 0.0, 6.071928000000e02, 4.538225000000e01, 0.0, 7.188560000000e02, 1.852157000000e02, -1.130887000000e-01, 0.0, 0.0, 1.0, 3.779761000000e-03],
    3: [7.188560000000e02, 0.0, 6.071928000000e02, -3.372877000000e02, 0.0, 7.188560000000e02, 1.852157000000e02, 2.369057000000e00, 0.0, 0.0, 1.0, 4.915215000000e-03],
}
ODOMETRY_TR = [4.276802385584e-04, -9.999672484946e-01, -8.084491683471e-03, -1.198459927713e-02,
               -7.210626507497e-03, 8.081198471645e-03, -9.999413164504e-01, -5.403984729748e-02,
               9.999738645903e-01, 4.859485810390e-04, -7.206933692422e-03, -2.921968648686e-01]

RAW_DATE = "2011_09_26"
RAW_SIZE = (1242, 375)
# KITTI raw 2011_09_26 calib_cam_to_cam.txt, per camera (S, K, D, R, T, R_rect, P_rect).
RAW_CAM = {
    0: dict(S=[1.392e03, 5.12e02],
            K=[9.842439e02, 0.0, 6.9e02, 0.0, 9.808141e02, 2.331966e02, 0.0, 0.0, 1.0],
            D=[-3.728755e-01, 2.037299e-01, 2.219027e-03, 1.383707e-03, -7.233722e-02],
            R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            T=[2.573699e-16, -1.059758e-16, 1.614870e-16],
            R_rect=[9.999239e-01, 9.837760e-03, -7.445048e-03, -9.869795e-03, 9.999421e-01, -4.278459e-03, 7.402527e-03, 4.351614e-03, 9.999631e-01],
            P_rect=[7.215377e02, 0.0, 6.095593e02, 0.0, 0.0, 7.215377e02, 1.728540e02, 0.0, 0.0, 0.0, 1.0, 0.0]),
    1: dict(S=[1.392e03, 5.12e02],
            K=[9.895267e02, 0.0, 7.02e02, 0.0, 9.878386e02, 2.455590e02, 0.0, 0.0, 1.0],
            D=[-3.644661e-01, 1.790019e-01, 1.148107e-03, -6.298563e-04, -5.314062e-02],
            R=[9.993513e-01, 1.860866e-02, -3.083487e-02, -1.887662e-02, 9.997863e-01, -8.421873e-03, 3.067156e-02, 8.998467e-03, 9.994890e-01],
            T=[-5.370000e-01, 4.822061e-03, -1.252488e-02],
            R_rect=[9.996878e-01, -8.976826e-03, 2.331651e-02, 8.876121e-03, 9.999508e-01, 4.418952e-03, -2.335503e-02, -4.210612e-03, 9.997184e-01],
            P_rect=[7.215377e02, 0.0, 6.095593e02, -3.875744e02, 0.0, 7.215377e02, 1.728540e02, 0.0, 0.0, 0.0, 1.0, 0.0]),
    2: dict(S=[1.392e03, 5.12e02],
            K=[9.597910e02, 0.0, 6.960217e02, 0.0, 9.569251e02, 2.241806e02, 0.0, 0.0, 1.0],
            D=[-3.691481e-01, 1.968681e-01, 1.353473e-03, 5.677587e-04, -6.770705e-02],
            R=[9.999758e-01, -5.267463e-03, -4.552439e-03, 5.251945e-03, 9.999804e-01, -3.413835e-03, 4.570332e-03, 3.389843e-03, 9.999838e-01],
            T=[5.956621e-02, 2.900141e-04, 2.577209e-03],
            R_rect=[9.998817e-01, 1.511453e-02, -2.841595e-03, -1.511724e-02, 9.998853e-01, -9.338510e-04, 2.827154e-03, 9.766976e-04, 9.999955e-01],
            P_rect=[7.215377e02, 0.0, 6.095593e02, 4.485728e01, 0.0, 7.215377e02, 1.728540e02, 2.163791e-01, 0.0, 0.0, 1.0, 2.745884e-03]),
    3: dict(S=[1.392e03, 5.12e02],
            K=[9.037596e02, 0.0, 6.957519e02, 0.0, 9.019653e02, 2.242509e02, 0.0, 0.0, 1.0],
            D=[-3.639558e-01, 1.788651e-01, 6.029694e-04, -3.922424e-04, -5.382460e-02],
            R=[9.995599e-01, 1.699522e-02, -2.431313e-02, -1.704422e-02, 9.998531e-01, -1.809756e-03, 2.427880e-02, 2.223358e-03, 9.997028e-01],
            T=[-4.731050e-01, 5.551470e-03, -5.250882e-03],
            R_rect=[9.998321e-01, -7.193136e-03, 1.685599e-02, 7.232804e-03, 9.999712e-01, -2.293585e-03, -1.683901e-02, 2.415116e-03, 9.998553e-01],
            P_rect=[7.215377e02, 0.0, 6.095593e02, -3.395242e02, 0.0, 7.215377e02, 1.728540e02, 2.199936e00, 0.0, 0.0, 1.0, 2.729905e-03]),
}
RAW_CAM_HEADER = {"calib_time": "09-Jan-2012 13:57:47", "corner_dist": [9.950000e-02]}
RAW_VELO_TO_CAM = {"calib_time": "15-Mar-2012 11:37:16",
                   "R": [7.533745e-03, -9.999714e-01, -6.166020e-04, 1.480249e-02, 7.280733e-04, -9.998902e-01, 9.998621e-01, 7.523790e-03, 1.480755e-02],
                   "T": [-4.069766e-03, -7.631618e-02, -2.717806e-01],
                   "delta_f": [0.0, 0.0], "delta_c": [0.0, 0.0]}
RAW_IMU_TO_VELO = {"calib_time": "25-May-2012 16:47:16",
                   "R": [9.999976e-01, 7.553071e-04, -2.035826e-03, -7.854027e-04, 9.998898e-01, -1.482298e-02, 2.024406e-03, 1.482454e-02, 9.998881e-01],
                   "T": [-8.086759e-01, 3.195559e-01, -7.997231e-01]}

ODOMETRY_FMT = "%.12e"  # KITTI's calib.txt print format
RAW_FMT = "%e"  # KITTI's raw calibration print format


def _fmt(values, fmt: str) -> str:
    return " ".join(fmt % float(v) for v in np.ravel(values))


def _rounded(values, fmt: str) -> np.ndarray:
    """The values as a reader of the written file gets them back."""
    return np.array([float(fmt % float(v)) for v in np.ravel(values)], dtype=np.float64)


def _rectified(P_template: np.ndarray, scale: tuple[float, float], focal_scale: float = 1.0) -> np.ndarray:
    """Scale rows 0/1 (and fx, fy by ``focal_scale``) and keep only the x offset of column 3 (exact
    rectification, see module doc)."""
    P = np.diag([scale[0], scale[1], 1.0]) @ P_template.reshape(3, 4)
    tx = P_template[3] / P_template[0]
    K = P[:, :3]
    if focal_scale != 1.0:
        K[0, 0] *= focal_scale
        K[1, 1] *= focal_scale
    return np.concatenate([K, (K @ np.array([tx, 0.0, 0.0]))[:, None]], axis=1)


@dataclass(frozen=True)
class StereoRig:
    """Four rectified KITTI cameras at one image size; images are rendered at cameras 2 and 3.

    ``P``: cam -> (3,4) float64 as written to the calibration file; every camera shares the intrinsics
    ``K`` (3,3) and sits at a pure x offset: ``X_cam = X_cam0 + (tx[cam], 0, 0)``.
    """

    layout: str  # "odometry" | "raw"
    size: tuple[int, int]  # (W, H)
    P: dict
    K: np.ndarray
    tx: dict

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    def baseline(self, left: int = 2, right: int = 3) -> float:
        """Metres between the optical centres of ``left`` and ``right`` (positive: right is right)."""
        return float(self.tx[left] - self.tx[right])

    def T_cam_cam0(self, cam: int) -> np.ndarray:
        T = np.eye(4)
        T[0, 3] = self.tx[cam]
        return T

    def T_cam0_cam(self, cam: int) -> np.ndarray:
        T = np.eye(4)
        T[0, 3] = -self.tx[cam]
        return T


def make_rig(layout: str, size: tuple[int, int], focal_scale: float = 1.0) -> StereoRig:
    """The rig of ``layout`` ("odometry" or "raw") for images of ``size`` = (W, H); ``focal_scale``
    multiplies the template's focal lengths (a camera with another field of view, same baseline)."""
    W, H = size
    if layout == "odometry":
        W0, H0 = ODOMETRY_SIZE
        templates = {c: np.array(v, dtype=np.float64) for c, v in ODOMETRY_P.items()}
        fmt = ODOMETRY_FMT
    elif layout == "raw":
        W0, H0 = RAW_SIZE
        templates = {c: np.array(RAW_CAM[c]["P_rect"], dtype=np.float64) for c in RAW_CAM}
        fmt = RAW_FMT
    else:
        raise ValueError(f"unknown layout {layout!r}")
    P = {c: _rounded(_rectified(p, (W / W0, H / H0), focal_scale), fmt).reshape(3, 4) for c, p in templates.items()}
    K = P[0][:, :3].copy()
    for c, p in P.items():  # one shared K: the rounded copies agree because they come from one K
        if not np.array_equal(p[:, :3], K):
            raise AssertionError(f"camera {c}: intrinsics differ from camera 0 after rounding")
    tx = {c: float(p[0, 3] / p[0, 0]) for c, p in P.items()}
    return StereoRig(layout=layout, size=(int(W), int(H)), P=P, K=K, tx=tx)


def odometry_calib_text(rig: StereoRig) -> str:
    """KITTI odometry ``calib.txt``: ``P0:`` .. ``P3:`` and ``Tr:`` (velodyne -> camera 0)."""
    lines = [f"P{c}: {_fmt(rig.P[c], ODOMETRY_FMT)}" for c in range(4)]
    lines.append(f"Tr: {_fmt(ODOMETRY_TR, ODOMETRY_FMT)}")
    return "\n".join(lines) + "\n"


def raw_calib_texts(rig: StereoRig) -> dict[str, str]:
    """KITTI raw calibration files of the day folder: file name -> text."""
    W, H = rig.size
    cam = [f"calib_time: {RAW_CAM_HEADER['calib_time']}", f"corner_dist: {_fmt(RAW_CAM_HEADER['corner_dist'], RAW_FMT)}"]
    for c in range(4):
        d = RAW_CAM[c]
        cam += [
            f"S_0{c}: {_fmt(d['S'], RAW_FMT)}",
            f"K_0{c}: {_fmt(d['K'], RAW_FMT)}",
            f"D_0{c}: {_fmt(d['D'], RAW_FMT)}",
            f"R_0{c}: {_fmt(d['R'], RAW_FMT)}",
            f"T_0{c}: {_fmt(d['T'], RAW_FMT)}",
            f"S_rect_0{c}: {_fmt([W, H], RAW_FMT)}",
            f"R_rect_0{c}: {_fmt(d['R_rect'], RAW_FMT)}",
            f"P_rect_0{c}: {_fmt(rig.P[c], RAW_FMT)}",
        ]
    velo = [f"calib_time: {RAW_VELO_TO_CAM['calib_time']}"] + [
        f"{k}: {_fmt(RAW_VELO_TO_CAM[k], RAW_FMT)}" for k in ("R", "T", "delta_f", "delta_c")]
    imu = [f"calib_time: {RAW_IMU_TO_VELO['calib_time']}"] + [
        f"{k}: {_fmt(RAW_IMU_TO_VELO[k], RAW_FMT)}" for k in ("R", "T")]
    return {"calib_cam_to_cam.txt": "\n".join(cam) + "\n",
            "calib_velo_to_cam.txt": "\n".join(velo) + "\n",
            "calib_imu_to_velo.txt": "\n".join(imu) + "\n"}


def raw_T_cam0_imu() -> np.ndarray:
    """(4,4) IMU -> rectified camera 0 of the raw template, as pykitti composes it."""
    def rigid(d):
        T = np.eye(4)
        T[:3, :3] = np.array(d["R"]).reshape(3, 3)
        T[:3, 3] = d["T"]
        return T

    R_rect = np.eye(4)
    R_rect[:3, :3] = np.array(RAW_CAM[0]["R_rect"]).reshape(3, 3)
    return R_rect @ rigid(RAW_VELO_TO_CAM) @ rigid(RAW_IMU_TO_VELO)
