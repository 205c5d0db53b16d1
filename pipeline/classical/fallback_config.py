"""Settings of the classical fallback of `advo run` (`advo.pipeline.classical.fallback`): one frozen config.

The gate (``near_m``, ``min_yaw_deg``) says which pairs take the classical rotation whole; ``blend`` and
``length_blend`` say how far every other read pair's rotation and step length move toward the tracker's;
``max_direction_deg`` which read pairs take the tracker's direction of travel. The
tracker's own settings are `advo baseline`'s (`RotationFallbackConfig.tracker`), derived here and nowhere else.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from advo.depth.engine.ranges import check_ranges
from advo.depth.errors import InputError
from advo.pipeline.classical.config import ClassicalVOConfig
from advo.pipeline.classical.ground import GroundConfig

SCALE_SOURCES = ("depth", "road")


@dataclass(frozen=True)
class RotationFallbackConfig:
    near_m: float = 11.0  # the faced surface must be nearer than this (metres, median of the central half)
    min_yaw_deg: float = 0.42  # and the classical estimate must turn at least this much per frame
    # each pair the tracker reads outside the gated ones: AD-VO's rotation moved this far toward the classical
    # one (geodesic); 0 = only the gated pairs. The tracker's rotation is the truer one (its error a pair is a third
    # to a fifth of AD-VO's), their errors only partly shared: most of the way, not all (docs/experiments.md)
    blend: float = 0.75
    # each read pair's step length (AD-VO's direction kept) moved this far toward the metric length of the
    # tracker's triangulated points on the run's cached depth; 0 = AD-VO's lengths
    length_blend: float = 0.5
    # each read pair whose AD-VO direction of travel lies more than this far from the tracker's takes the tracker's
    # (AD-VO's length kept): a net out of its domain errs in direction by large angles, even backwards, while the
    # epipolar direction and its cheirality hold; 180 = AD-VO's directions always
    max_direction_deg: float = 10.0
    # the trajectory's metric scale: "depth" (the cached depth's; the blend moves each read step's length toward
    # the tracker's points on it) or "road" (that, then the whole trajectory's scale carried onto the road plane's
    # and the camera's height by a running median of their ratio: `fallback_combine.road_calibration`); road is the
    # transfer protocol's choice (docs/experiments.md)
    scale_source: str = "road"
    ground: GroundConfig = field(default_factory=GroundConfig)  # the road plane; camera_height None: the input's own

    def __post_init__(self) -> None:
        check_ranges(self, {"near_m": ">0", "min_yaw_deg": ">=0"}, "fallback.")
        if self.scale_source not in SCALE_SOURCES:
            raise InputError(f"fallback.scale_source must be one of {', '.join(SCALE_SOURCES)}, got {self.scale_source!r}")
        if not 0.0 < self.max_direction_deg <= 180.0:  # also refuses NaN
            raise InputError(f"fallback.max_direction_deg must lie in (0, 180], got {self.max_direction_deg}")
        for key in ("blend", "length_blend"):
            if not 0.0 <= getattr(self, key) <= 1.0:  # also refuses NaN
                raise InputError(f"fallback.{key} must lie in [0, 1], got {getattr(self, key)}")

    @property
    def tracks_every_pair(self) -> bool:
        """Whether the tracker must read every pair (a rotation or length blend), not only the near spans."""
        return self.blend > 0 or self.length_blend > 0

    @property
    def tracker(self) -> ClassicalVOConfig:
        """The classical tracker's settings: `advo baseline`'s defaults (its heading prior coupled to the yaw)."""
        return ClassicalVOConfig()
