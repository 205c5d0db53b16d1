"""Settings of the point-cloud stage (one frozen dataclass; defaults in code, YAML and CLI over them)."""
from __future__ import annotations

from dataclasses import dataclass

from advo.depth.engine.ranges import check_ranges
from advo.depth.errors import InputError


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
    # statistical outlier removal (Open3D, k-NN): neighbours considered (0 disables). Off by default: the
    # isolated-voxel filter below measured more accurate at about equal completeness, in about half the
    # wall time (BENCHMARKS.md)
    outlier_neighbors: int = 0
    outlier_std: float = 2.0  # ... points farther than mean + outlier_std * std of neighbour distances go
    # isolated-voxel filter (`advo.pipeline.cloud.isolated`): voxels with fewer occupied cells than this among
    # their 26 neighbours go (0 disables; no grid, no filter with voxel_size 0); before the statistical filter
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
        if self.max_width < 0 or self.outlier_neighbors < 0 or self.outlier_std <= 0:
            raise InputError("max_width, outlier_neighbors must be >= 0 and outlier_std > 0")
        if not 0 <= self.min_voxel_neighbors <= 26:
            raise InputError(f"cloud.min_voxel_neighbors must lie in 0..26 (a voxel has 26 neighbours), got {self.min_voxel_neighbors}")
        return self
