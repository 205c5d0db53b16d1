"""How far a point cloud lies from a reference surface (the benchmark of issue 7, also for `advo run`).

- ``p2s``: point-to-surface distance |n . (p - q)| to the nearest reference point q, n the reference's
  normal there (a reference sampled at voxel spacing gives point-to-point distances a floor of about
  half a voxel even for a perfect cloud; the normal projection removes it). Points farther than
  ``gap`` from every reference point count with their full distance.
- ``p2p``: open3d's compute_point_cloud_distance (to the nearest reference point).
- ``completeness``: p2s the other way round (reference to cloud): holes in the cloud show up there.
Each as median / mean / 90th percentile in metres.
"""
from __future__ import annotations

import numpy as np


def _stats(d: np.ndarray) -> dict:
    if len(d) == 0:
        return {"median_m": None, "mean_m": None, "p90_m": None}
    return {"median_m": float(np.median(d)), "mean_m": float(d.mean()), "p90_m": float(np.percentile(d, 90))}


def _p2s(points: np.ndarray, ref_points: np.ndarray, ref_normals: np.ndarray, gap: float) -> np.ndarray:
    from advo.pipeline.cloud.open3d_quiet import open3d

    o3c = open3d().core
    nns = o3c.nns.NearestNeighborSearch(o3c.Tensor(ref_points.astype(np.float64)))
    nns.knn_index()
    idx, _ = nns.knn_search(o3c.Tensor(points.astype(np.float64)), 1)
    q = ref_points[idx.numpy().ravel()]
    diff = points - q
    p2p = np.linalg.norm(diff, axis=1)
    p2s = np.abs((diff * ref_normals[idx.numpy().ravel()]).sum(1))
    return np.where(p2p <= gap, p2s, p2p)


def cloud_distance(cloud, reference, gap: float = 0.5, normal_radius: float = 0.3) -> dict:
    """open3d PointClouds (or (M, 3) arrays) -> {"p2s", "p2p", "completeness": {median_m, mean_m, p90_m},
    "points", "reference_points"}; distances in metres, ``cloud`` measured against ``reference``."""
    from advo.pipeline.cloud.open3d_quiet import open3d

    o3d = open3d()

    def as_pcd(x):
        if isinstance(x, o3d.geometry.PointCloud):
            return x
        return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(x, dtype=np.float64)))

    cloud, reference = o3d.geometry.PointCloud(as_pcd(cloud)), o3d.geometry.PointCloud(as_pcd(reference))  # copies: normals are added
    out = {"points": len(cloud.points), "reference_points": len(reference.points)}
    if not len(cloud.points) or not len(reference.points):
        return out | {"p2s": _stats(np.empty(0)), "p2p": _stats(np.empty(0)), "completeness": _stats(np.empty(0))}
    search = o3d.geometry.KDTreeSearchParamHybrid(radius=normal_radius, max_nn=30)
    for pcd in (reference, cloud):
        if not pcd.has_normals():
            pcd.estimate_normals(search)
    P, R = np.asarray(cloud.points), np.asarray(reference.points)
    out["p2s"] = _stats(_p2s(P, R, np.asarray(reference.normals), gap))
    out["p2p"] = _stats(np.asarray(cloud.compute_point_cloud_distance(reference)))
    out["completeness"] = _stats(_p2s(R, P, np.asarray(cloud.normals), gap))
    return out
