"""Settings of the point-cloud stage (one frozen dataclass; defaults in code, YAML and CLI over them)."""
from __future__ import annotations

from dataclasses import dataclass

from advo.depth.engine.ranges import check_ranges
from advo.depth.errors import InputError

MAX_VOXELS_FROM_START = 1 << 20  # voxel indices per axis on each side of the first point (voxel_grid's 21-bit keys)
MIN_WORK_PIXELS = 4  # pixels a side a working frame keeps inside its border: fewer make no cloud, only gradient errors


@dataclass(frozen=True)
class CloudConfig:
    """How frames become a coloured point cloud (and optionally a TSDF mesh).

    Pixels are dropped when they have no depth (invalid / sky: disparity <= 0 or depth 0), lie nearer than
    ``min_depth`` or farther than ``max_depth``, lie within ``border`` (fraction of the width, at least one
    pixel) of the image edge, or sit on a depth edge: ``|grad Z| * fx / Z > edge_threshold`` with the
    gradient in metres per pixel. That quantity does not depend on the image size and is about the
    cotangent of the angle between the viewing ray and the surface: a road seen from height h at distance
    Z scores Z / h (24 at 40 m from 1.65 m), a depth discontinuity scores in the hundreds.
    """

    stride: int = 2  # use every k-th frame
    max_depth: float = 40.0  # metres; farther points are dropped (and sky, which has no disparity)
    min_depth: float = 0.5  # metres
    border: float = 0.02  # fraction of the width dropped on every side (Godard's disparity has edge artefacts)
    edge_threshold: float = 30.0  # |grad Z| * fx / Z above this = depth edge, dropped; <= 0 disables
    max_width: int = 640  # work at the depth map's size, shrunk to at most this width (0 = no limit)
    voxel_size: float = 0.10  # metres; the accumulated cloud keeps one averaged point per voxel
    # isolated-voxel filter (`advo.pipeline.cloud.isolated`): voxels with fewer occupied cells than this among
    # their 26 neighbours go (0 disables; no grid, no filter with voxel_size 0)
    min_voxel_neighbors: int = 1
    mesh: bool = False  # also build a TSDF mesh (Open3D tensor VoxelBlockGrid)
    mesh_voxel: float = 0.10  # metres, TSDF voxel size
    mesh_trunc_voxels: float = 4.0  # TSDF truncation in voxels
    mesh_min_weight: float = 1.0  # frames that must see a voxel before it is meshed (Open3D default: 3)
    device: str = "CPU:0"  # Open3D device for the TSDF ("CUDA:0" with a CUDA build of Open3D)

    def check(self) -> "CloudConfig":
        """Raise InputError on settings that cannot work; returns self. Keys are named as in the stage
        configs that hold this one (``cloud.*``); NaN and infinity fail like any bad value."""
        check_ranges(self, {"max_depth": ">0", "voxel_size": ">=0", "mesh_voxel": ">0"}, "cloud.")
        if self.stride < 1:
            raise InputError(f"stride must be >= 1, got {self.stride}")
        if not 0 <= self.min_depth < self.max_depth:
            raise InputError(f"need 0 <= min_depth < max_depth, got {self.min_depth}, {self.max_depth}")
        if not 0 <= self.border < 0.5:
            raise InputError(f"border must be a fraction in [0, 0.5), got {self.border}")
        if self.voxel_size < 0 or self.mesh_voxel <= 0:
            raise InputError(f"voxel sizes must be positive, got {self.voxel_size}, {self.mesh_voxel}")
        if self.max_width < 0:
            raise InputError(f"cloud.max_width must be >= 0 (0: no limit), got {self.max_width}")
        if not 0 <= self.min_voxel_neighbors <= 26:
            raise InputError(f"cloud.min_voxel_neighbors must lie in 0..26 (a voxel has 26 neighbours), got {self.min_voxel_neighbors}")
        self.check_reach(2 * self.max_depth)  # two points of the first frame already lie that far apart
        return self

    def check_reach(self, reach_m: float) -> "CloudConfig":
        """The voxel grid spans points ``reach_m`` metres from the first one (`VoxelAccumulator`'s index
        range); InputError naming ``cloud.voxel_size`` when it does not. Returns self."""
        if self.voxel_size > 0 and reach_m >= MAX_VOXELS_FROM_START * self.voxel_size:
            raise InputError(f"cloud.voxel_size = {self.voxel_size:g} m is too fine for a cloud reaching {reach_m:.4g} m: "
                             f"the grid holds {MAX_VOXELS_FROM_START} voxels from its first point; use at least "
                             f"{_ceil_sig(reach_m / MAX_VOXELS_FROM_START)} m (or 0 for no grid)")
        return self

    def check_input(self, depth_size: tuple[int, int]) -> "CloudConfig":
        """Settings that cannot work on depth maps of ``depth_size`` (w, h): the working frame
        (at most ``max_width`` wide, `advo.pipeline.cloud.backproject.working_frame`) must keep at least
        `MIN_WORK_PIXELS` pixels a side inside its border. InputError before any work; returns self."""
        w, h = int(depth_size[0]), int(depth_size[1])
        if w < 1 or h < 1:
            raise InputError(f"cloud: depth maps of {w}x{h} pixels")
        ww = min(w, self.max_width) if self.max_width else w
        wh = max(1, round(h * ww / w))
        b = max(1, round(self.border * ww)) if self.border > 0 else 0
        if min(ww, wh) - 2 * b < MIN_WORK_PIXELS:
            limit = f"cloud.max_width = {self.max_width} shrinks them to {ww}x{wh}" if ww < w else f"they are {w}x{h}"
            raise InputError(f"cloud: depth maps of {w}x{h} pixels, {limit}: fewer than {MIN_WORK_PIXELS} pixels a side "
                             f"are left inside the border of {b} px; raise cloud.max_width (0: no limit) or lower cloud.border")
        return self


def _ceil_sig(x: float) -> str:
    """``x`` rounded up to two significant digits, as text."""
    import math

    if x <= 0:
        return "0"
    e = math.floor(math.log10(x)) - 1
    return f"{math.ceil(x / 10**e) * 10**e:.2g}"
