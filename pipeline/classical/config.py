"""Settings of the classical VO (`advo.pipeline.classical`): one frozen config, ``advo baseline``'s.

`ClassicalVOConfig` holds the method's settings and the files it runs on (``data``, ``seq``, ``out``,
``cache``, ``oracle``): the keys of ``OUT/<seq>_baseline.yaml`` and of ``advo baseline --config``.
``baseline`` is the stereo baseline (metres) the cached disparities encode.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from advo.depth.engine.ranges import check_ranges
from advo.depth.errors import InputError
from advo.pipeline.classical.ground import GroundConfig

# cv2 constants by name (cv2 is imported only when the method runs)
RANSAC_METHODS = {"ransac": "RANSAC", "usac_accurate": "USAC_ACCURATE", "usac_magsac": "USAC_MAGSAC", "lmeds": "LMEDS"}


@dataclass(frozen=True)
class TrackerConfig:
    max_features: int = 1500  # corners detected per (re-)detection
    min_tracks: int = 600  # re-detect when fewer tracks survive
    quality: float = 0.01  # goodFeaturesToTrack qualityLevel
    min_distance: float = 0.01  # between corners, as a fraction of the image width (12 px on KITTI)
    # Lucas-Kanade window (px); its reach, about window / 2 x 2^levels px, spans the sharpest KITTI turn (4.8 deg a
    # frame: 31 px at 640 wide, 60 at 1241) with the levels `lk_pyramid_levels` gives
    lk_window: int = 11
    lk_levels: int = 3  # pyramid levels up to 640 px wide; one more per doubling of the width beyond
    fb_max_error: float = 1.0  # px, forward-backward consistency
    border: float = 0.01  # corners this close to the edge (fraction of the width) are not used
    max_width: int = 0  # track on images shrunk to at most this width (0 = full size)

    def __post_init__(self) -> None:
        check_ranges(self, {"max_features": ">=1", "min_tracks": ">=1", "lk_window": ">=2", "lk_levels": ">=0",
                            "max_width": ">=0"}, "tracker.")


@dataclass(frozen=True)
class ClassicalVOConfig:
    data: str = ""  # KITTI root (odometry or raw layout) or a sequence folder; the synthetic world too
    seq: str | None = None
    out: str = "baseline"  # folder: OUT/<seq>.txt (KITTI), OUT/<seq>_tum.txt, OUT/<seq>_baseline.yaml/json
    scale: str = "gt"  # "gt" (global factor from the GT position range), "disparity" or "ground" (the road plane)
    cache: str | None = None  # disparity cache (scale="disparity")
    oracle: bool = False  # the synthetic world's exact depth (scale="disparity")
    cam: int | None = None  # camera (None: 2 when present, else 0)
    baseline: float | None = None  # metres the cached disparities encode (None: the cache's training rig, else the calib's pair; depth.rig)
    ransac_method: str = "usac_accurate"  # ransac | usac_accurate (RANSAC + local optimisation) | usac_magsac | lmeds
    ransac_threshold: float = 0.5  # px, Sampson distance in findEssentialMat
    ransac_prob: float = 0.999
    min_inliers: int = 20  # fewer after recoverPose: the frame failed, its motion is held
    forward_prior_deg: float = 1.0  # heading prior of the refinement: a change of heading from the previous
    # step's by this many degrees costs as much as 1 px of Sampson error on one track (0 = off)
    # the prior's sideways centre follows the yaw: a_prev + k (yaw - yaw_prev) (`refine_forward`; 0 = the previous
    # step's heading): a camera ahead of the rear axle swings sideways as the car yaws. Also `advo run`'s tracker
    heading_coupling: float = 1.0
    min_flow: float = 0.3  # px median track motion below which the camera is taken as standing still
    min_depth: float = 1.0  # metres, depth range used for the disparity scale
    max_depth: float = 40.0
    min_parallax_deg: float = 1.0  # triangulation angle a point needs to vote on the scale (small angles bias it)
    min_scale_points: int = 10
    max_depth_spread: float = 0.05  # a point votes only where the depth around it varies less (relative)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    ground: GroundConfig = field(default_factory=GroundConfig)  # scale="ground": the road plane and the camera height

    def __post_init__(self) -> None:
        check_ranges(self, {"baseline": ">0", "min_inliers": ">=1", "min_scale_points": ">=1", "heading_coupling": ">=0"})

    def check(self) -> "ClassicalVOConfig":
        if self.scale not in ("gt", "disparity", "ground"):
            raise InputError(f"scale must be 'gt', 'disparity' or 'ground', got {self.scale!r}")
        if self.scale == "disparity" and (self.cache is None) == (not self.oracle):
            raise InputError("scale 'disparity' needs exactly one of --cache DIR or --oracle")
        if self.scale != "disparity" and (self.cache is not None or self.oracle):
            raise InputError("--cache/--oracle only apply to --scale disparity")
        if self.ransac_method not in RANSAC_METHODS:
            raise InputError(f"ransac_method must be one of {', '.join(RANSAC_METHODS)}, got {self.ransac_method!r}")
        if not 0 < self.min_depth < self.max_depth:
            raise InputError(f"need 0 < min_depth < max_depth, got {self.min_depth}, {self.max_depth}")
        return self
