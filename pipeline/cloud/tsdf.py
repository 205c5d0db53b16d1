"""TSDF mesh of the filtered depth frames with Open3D's tensor VoxelBlockGrid.

The legacy ScalableTSDFVolume gave empty meshes in our earlier tests; the tensor grid (Open3D >= 0.16)
integrates float depth in metres directly and grows its hash map as the drive goes on.
"""
from __future__ import annotations

import numpy as np


class TSDFMesher:
    """integrate(depth (h, w) metres with 0 = skip, rgb (h, w, 3) uint8, K (3, 3), T_w_cam (4, 4)); mesh()."""

    def __init__(self, voxel_size: float, trunc_voxels: float = 4.0, max_depth: float = 40.0, device: str = "CPU:0",
                 min_weight: float = 1.0):
        from advo.pipeline.cloud.open3d_quiet import open3d

        o3d = open3d()
        o3c = o3d.core

        self._o3d, self._o3c = o3d, o3c
        self.device = o3c.Device(device)
        self.trunc_voxels = float(trunc_voxels)
        self.max_depth = float(max_depth)
        self.min_weight = float(min_weight)  # observations a voxel needs to be meshed
        self.frames = 0
        self.grid = o3d.t.geometry.VoxelBlockGrid(
            attr_names=("tsdf", "weight", "color"),
            attr_dtypes=(o3c.float32, o3c.float32, o3c.float32),
            attr_channels=((1), (1), (3)),
            voxel_size=float(voxel_size),
            block_resolution=8,  # 8^3 voxels per block: 10 KB each, so outdoor drives stay in memory
            block_count=10_000,  # initial capacity; the hash map grows when needed
            device=self.device,
        )

    def integrate(self, depth: np.ndarray, rgb: np.ndarray, K: np.ndarray, T_w_cam: np.ndarray) -> None:
        o3d, o3c = self._o3d, self._o3c
        if depth.shape != rgb.shape[:2]:
            raise ValueError(f"TSDFMesher.integrate: depth {depth.shape} and colour {rgb.shape} differ in size")
        if not (depth > 0).any():
            return
        d = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(depth, dtype=np.float32))).to(self.device)
        c = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(rgb, dtype=np.float32) / 255.0)).to(self.device)
        # Open3D samples the depth pixel int(u) for a voxel projecting to u, i.e. treats pixel i as the
        # square [i, i+1); our K puts pixel centres at integers. Shifting the principal point by half a
        # pixel makes int(u + 0.5) the nearest pixel (without it, oblique surfaces such as the road move
        # by about half a voxel).
        K_o3d = np.array(K, dtype=np.float64, copy=True)
        K_o3d[0, 2] += 0.5
        K_o3d[1, 2] += 0.5
        intrinsic = o3c.Tensor(K_o3d)
        extrinsic = o3c.Tensor(np.linalg.inv(np.asarray(T_w_cam, dtype=np.float64)))  # world -> camera
        blocks = self.grid.compute_unique_block_coordinates(d, intrinsic, extrinsic, 1.0, self.max_depth, self.trunc_voxels)
        self.grid.integrate(blocks, d, c, intrinsic, extrinsic, 1.0, self.max_depth, self.trunc_voxels)
        self.frames += 1

    def mesh(self):
        """The zero-level surface as a legacy ``open3d.geometry.TriangleMesh`` with vertex colours."""
        if self.frames == 0:
            return self._o3d.geometry.TriangleMesh()
        mesh = self.grid.extract_triangle_mesh(weight_threshold=self.min_weight).to_legacy()
        mesh.compute_vertex_normals()
        return mesh
