"""Frames + depth + poses -> one coloured point cloud (and optionally a TSDF mesh): the pure core.

`build_cloud` takes arrays (or lazy sequences of arrays) and returns Open3D geometry, so `advo run` can
call it with whatever it holds in memory or in its cache; `write_cloud` writes the result as binary PLY.
"""
from __future__ import annotations

import logging
import os
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Sequence

import numpy as np

from advo.depth.rig import disparity_to_depth, fx_over_width
from advo.pipeline.cloud.backproject import backproject_world, keep_mask, pixel_rays, working_frame
from advo.pipeline.cloud.config import CloudConfig
from advo.pipeline.cloud.voxel_grid import VoxelAccumulator
from advo.depth.errors import InputError

log = logging.getLogger(__name__)


@dataclass
class CloudResult:
    """``cloud``: open3d.geometry.PointCloud (world frame = first camera-0 frame, metres, colours; one
    point per voxel, in the Morton order of the voxels, see `VoxelAccumulator`), or None where the points are
    kept as ``grid`` (`build_cloud` with ``materialise=False``: the cleaned `VoxelAccumulator` whose `points`
    they are, which `write_cloud` streams); ``mesh``: open3d.geometry.TriangleMesh or None; ``frames``:
    indices used; ``stats``: counts."""

    cloud: Any = None
    mesh: Any = None
    frames: list[int] = field(default_factory=list)
    stats: dict = field(default_factory=dict)
    grid: VoxelAccumulator | None = None


def build_cloud(
    images: Sequence[np.ndarray],
    poses: np.ndarray,
    K: np.ndarray,
    *,
    disparities: Sequence[np.ndarray] | None = None,
    depths: Sequence[np.ndarray] | None = None,
    baseline: float | None = None,
    T_cam_cam0: np.ndarray | None = None,
    conf: CloudConfig = CloudConfig(),
    frames: Sequence[int] | None = None,
    progress: bool = True,
    readers: int = 1,
    materialise: bool = True,
) -> CloudResult:
    """Back-project every ``conf.stride``-th frame, filter, colour, transform, accumulate, clean.

    images: N frames (anything with len() and [i]), each (H, W, 3) uint8 RGB of one camera.
    poses: (N, 4, 4) T_w_cam0 (KITTI convention: camera-0 poses in the first camera-0 frame).
    K: (3, 3) intrinsics of that camera at the images' size (W, H).
    disparities: N maps (h, w) float, disparity as a fraction of the image width (any h, w), with
        ``baseline`` (metres) the stereo baseline they encode: depth = (fx / W) * baseline / disparity.
    depths: instead of disparities, N maps (h, w) float32 metres (0 = no depth).
    T_cam_cam0: (4, 4) maps camera-0 coordinates into this camera's (calib.T_cam_cam0(2) for KITTI's
        colour camera); identity when the images are camera 0's. The camera pose is
        T_w_cam = T_w_cam0 @ inv(T_cam_cam0).
    frames: explicit frame indices (default: range(0, N, conf.stride)).
    Only the frames used are read, a few ahead, so lazy sequences keep memory bounded; ``readers`` threads
    read them (more than one only where ``images`` and the maps may be read from several threads at once), and as
    many count the voxels' neighbours. ``materialise=False`` returns the cleaned grid in place of an Open3D cloud
    (`CloudResult`): a long drive's points are then never held whole beside it (the writer streams them).
    """
    from tqdm import tqdm

    conf.check()
    if (disparities is None) == (depths is None):
        raise InputError("build_cloud: give exactly one of disparities or depths")
    if disparities is not None and not (baseline and baseline > 0):
        raise InputError(f"build_cloud: disparities need a positive stereo baseline in metres, got {baseline}")
    n = len(images)
    if n == 0:
        raise InputError("build_cloud: no frames")
    poses = np.asarray(poses, dtype=np.float64)
    if poses.shape != (n, 4, 4):
        raise InputError(f"build_cloud: {n} frames but poses of shape {poses.shape} (expected ({n}, 4, 4))")
    maps = disparities if disparities is not None else depths
    if len(maps) != n:
        raise InputError(f"build_cloud: {n} frames but {len(maps)} {'disparity' if disparities is not None else 'depth'} maps")
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not (K[0, 0] > 0 and K[1, 1] > 0):
        raise InputError(f"build_cloud: expected intrinsics K (3, 3) with positive focal lengths, got {K.tolist()}")
    cam_from_cam0 = np.eye(4) if T_cam_cam0 is None else np.asarray(T_cam_cam0, dtype=np.float64)
    cam0_from_cam = np.linalg.inv(cam_from_cam0)
    frames = list(range(0, n, conf.stride)) if frames is None else [int(i) for i in frames]
    if not frames or min(frames) < 0 or max(frames) >= n:
        raise InputError(f"build_cloud: frame indices must lie in 0..{n - 1}")
    if not np.isfinite(poses[frames]).all():  # rows of frames not used may be NaN (a trajectory with gaps)
        raise InputError("build_cloud: poses of the frames used contain NaN or inf")
    centres = poses[frames, :3, 3]
    travel = float(np.linalg.norm(centres - centres[0], axis=1).max())
    conf.check_reach(2 * conf.max_depth + travel)  # before any frame: depth along the optical axis bounds it from below

    acc = VoxelAccumulator(conf.voxel_size)
    mesher = None
    if conf.mesh:
        from advo.pipeline.cloud.tsdf import TSDFMesher

        mesher = TSDFMesher(conf.mesh_voxel, conf.mesh_trunc_voxels, conf.max_depth, conf.device, conf.mesh_min_weight)
    raw = 0
    rays_of: list = [(None, None)]  # [(key, rays)]: frames of a sequence share one size, so their rays are made once

    def read(i: int):
        """Frame i read and back-projected (in the reader thread, beside the accumulation of earlier frames):
        (world points (M, 3), their colours (M, 3) uint8, and for the mesher the working frame)."""
        image, m = np.asarray(images[i]), np.asarray(maps[i], dtype=np.float32)
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise InputError(f"build_cloud: frame {i}: expected an RGB uint8 image (H, W, 3), got {image.dtype} {image.shape}")
        if m.ndim == 3 and m.shape[0] == 1:
            m = m[0]
        if m.ndim != 2:
            raise InputError(f"build_cloud: frame {i}: expected a (h, w) map, got {m.shape}")
        depth = disparity_to_depth(m, fx_over_width(K, image.shape[1]), baseline) if disparities is not None else m
        T_w_cam = poses[i] @ cam0_from_cam
        img_s, depth_s, K_s = working_frame(image, depth, K, conf.max_width)
        mask = keep_mask(depth_s, K_s[0, 0], conf)
        key, rays = rays_of[0]
        if key != (depth_s.shape, K_s.tobytes()):
            key, rays = (depth_s.shape, K_s.tobytes()), pixel_rays(K_s, depth_s.shape)
            # a point lies max_depth times its ray's length from its camera, not max_depth: wide images reach farther
            conf.check_reach(2 * conf.max_depth * float(np.sqrt((rays ** 2).sum(axis=-1)).max()) + travel)
            rays_of[0] = key, rays  # one item replaced: a reader in another thread sees the old pair or the new
        xyz = backproject_world(depth_s, rays, mask, T_w_cam)
        return xyz, img_s[mask], (img_s, depth_s, K_s, mask, T_w_cam) if mesher is not None else None

    frame_data = prefetch(frames, read, ahead=2 * max(1, readers) + 1, readers=readers)
    try:
        for _, (xyz, rgb, working) in zip(tqdm(frames, desc="cloud", unit="frame", disable=None if progress else True),
                                          frame_data):
            raw += len(xyz)
            acc.add(xyz, rgb)  # in frame order, as the sums' rounding depends on it
            if working is not None:
                img_s, depth_s, K_s, mask, T_w_cam = working
                mesher.integrate(np.where(mask, depth_s, 0), img_s, K_s, T_w_cam)
    finally:
        frame_data.close()  # stop the reader thread now, not when the generator is collected
    voxels, keep = len(acc), None
    if conf.min_voxel_neighbors > 0 and conf.voxel_size > 0 and voxels:  # no grid (voxel_size 0): nothing to count
        from advo.pipeline.cloud.isolated import grid_neighbours

        keep = grid_neighbours(acc.keys(), up_to=conf.min_voxel_neighbors, threads=readers) >= conf.min_voxel_neighbors
    if keep is not None:
        acc.compress(keep)  # one column at a time
    del keep
    mesh = None
    if mesher is not None:
        mesh = mesher.mesh()
    if not materialise:
        return _result(conf, CloudResult(grid=acc, mesh=mesh, frames=frames), raw, voxels, len(acc))
    from advo.pipeline.cloud.open3d_quiet import open3d  # only here and for a mesh: a streamed grid never loads it

    o3d = open3d()
    # the two halves written straight into the cloud's own arrays (np.empty's pages are never touched, so only the
    # cloud's copy takes room), one after the other, each freeing its sums: the peak stays near the grid's
    cloud = o3d.geometry.PointCloud()
    cloud.points = o3d.utility.Vector3dVector(np.empty((len(acc), 3)))
    acc.means("xyz", release=True, out=np.asarray(cloud.points))
    cloud.colors = o3d.utility.Vector3dVector(np.empty((len(acc), 3)))
    rgb = acc.means("rgb", release=True, out=np.asarray(cloud.colors))
    np.clip(rgb, 0, 1, out=rgb)
    del acc, rgb
    return _result(conf, CloudResult(cloud=cloud, mesh=mesh, frames=frames), raw, voxels, len(cloud.points))


def _result(conf: CloudConfig, result: CloudResult, raw: int, voxels: int, points: int) -> CloudResult:
    """``result`` with its stats filled in, logged (a warning where nothing was kept)."""
    stats = {"frames": len(result.frames), "raw_points": raw, "voxels": voxels, "points": points}
    if result.mesh is not None:
        stats["mesh_vertices"], stats["mesh_triangles"] = len(result.mesh.vertices), len(result.mesh.triangles)
    log.info("cloud: %(frames)d frames, %(raw_points)d points back-projected, %(voxels)d voxels, %(points)d kept", stats)
    if not stats["points"]:
        log.warning(empty_cloud_message(conf, stats))
    result.stats = stats
    return result


def empty_cloud_message(conf: CloudConfig, stats: dict) -> str:
    """One line: which filter left the cloud empty, and the settings to change."""
    if stats["raw_points"] == 0:
        return (f"the cloud is empty: no pixel of the {stats['frames']} frames used has a depth in "
                f"(cloud.min_depth {conf.min_depth:g} m, cloud.max_depth {conf.max_depth:g} m] away from the border "
                f"({conf.border:g} of the width) and depth edges (cloud.edge_threshold {conf.edge_threshold:g}); "
                "widen those settings")
    return (f"the cloud is empty: all {stats['voxels']} voxels were isolated (fewer than cloud.min_voxel_neighbors = "
            f"{conf.min_voxel_neighbors} occupied neighbours); lower it or use a coarser cloud.voxel_size")


def prefetch(frames: Iterable[int], read: Callable[[int], Any], ahead: int = 3, readers: int = 1) -> Iterator[Any]:
    """Yield ``read(i)`` for each i of ``frames`` in order, reading up to ``ahead`` frames in advance.

    ``readers`` background threads do the reads (one: every read in order, so sequences need not be
    thread-safe; more only for sequences that are); PNG decoding, file reads and numpy release the GIL,
    so they overlap the accumulation of earlier frames. At most ``ahead`` frames are held beyond the
    current one; exceptions surface at their frame.
    """
    frames = iter(frames)
    with ThreadPoolExecutor(max(1, readers), thread_name_prefix="cloud-read") as pool:
        queue = deque(pool.submit(read, i) for _, i in zip(range(max(1, ahead)), frames))
        try:
            while queue:
                data = queue.popleft().result()
                nxt = next(frames, None)
                if nxt is not None:
                    queue.append(pool.submit(read, nxt))
                yield data
        finally:
            for fut in queue:  # a failed or abandoned build: drop the reads not started yet
                fut.cancel()


def _write_open3d(path: Path, writer) -> Path:
    """Open3D writes by file name (format from the suffix): write a hidden .ply next to it, then rename."""
    from advo.depth.engine.atomic import remove_stale_temps, temp_prefix

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temps(path)  # what a writer killed mid-write left (kill -9 skips the finally below)
    tmp = path.with_name(f"{temp_prefix(path)}tmp{path.suffix or '.ply'}")
    try:
        if not writer(str(tmp)):
            raise OSError(f"{path}: Open3D could not write the file")
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


# open3d's header, comment included, so a cloud's file is the same bytes whichever writer made it
_PLY_HEADER = ("ply\nformat binary_little_endian 1.0\ncomment Created by Open3D\nelement vertex {n}\n"
               "property double x\nproperty double y\nproperty double z\n"
               "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n")


def write_ply_xyzrgb(path: str, xyz: np.ndarray, rgb: np.ndarray, chunk: int = 1 << 20) -> bool:
    """Points (N, 3) float64 and colours (N, 3) in [0, 1] -> binary PLY at ``path``, byte for byte what
    open3d.io.write_point_cloud writes for such a cloud (same header; colours round(clip(c) * 255)), in
    one buffered write instead of open3d's per-value rply calls. N = 0 writes a valid PLY of no vertex
    (open3d writes nothing then). Returns True."""
    n = len(xyz)
    return _write_ply_chunks(path, n, ((xyz[a:min(n, a + chunk)], rgb[a:min(n, a + chunk)]) for a in range(0, n, chunk)))


def write_grid_ply(path: str, grid: VoxelAccumulator, chunk: int = 1 << 20) -> bool:
    """A grid's `VoxelAccumulator.points` -> the PLY `write_ply_xyzrgb` writes of them, made ``chunk`` voxels at a
    time. Returns True."""
    n = len(grid)
    rows = (slice(a, min(n, a + chunk)) for a in range(0, n, chunk))
    return _write_ply_chunks(path, n, ((grid.means("xyz", r), grid.means("rgb", r)) for r in rows))


def _write_ply_chunks(path: str, n: int, chunks) -> bool:
    """The PLY of ``n`` vertices whose (xyz (K, 3), rgb (K, 3) in [0, 1]) come in ``chunks``, in order."""
    with open(path, "wb") as f:
        f.write(_PLY_HEADER.format(n=n).encode("ascii"))
        for xyz, rgb in chunks:  # in chunks: a long drive's cloud is not copied whole
            rows = np.empty(len(xyz), dtype=[("xyz", "<f8", (3,)), ("rgb", "u1", (3,))])  # packed: 27 bytes a vertex
            rows["xyz"] = xyz
            rows["rgb"] = np.floor(np.clip(rgb, 0.0, 1.0) * 255.0 + 0.5)  # open3d rounds half away from zero
            rows.tofile(f)
    return True


def write_cloud(result: CloudResult, path: str | os.PathLike, mesh_path: str | os.PathLike | None = None) -> Path:
    """Write ``result.cloud`` as binary PLY with colours at ``path`` (atomically); the mesh, if any, at
    ``mesh_path`` (default: ``<stem>_mesh.ply`` beside it). Returns ``path``."""
    from advo.pipeline.cloud.open3d_quiet import open3d

    path = Path(path)
    cloud = result.cloud
    if (len(result.grid) if cloud is None else len(cloud.points)) == 0:
        log.warning("%s: the cloud is empty: written as a PLY of no point", path)
    if cloud is None:  # kept as its grid: streamed
        _write_open3d(path, lambda p: write_grid_ply(p, result.grid))
    elif len(cloud.points) == 0 or (cloud.has_colors() and not cloud.has_normals()):  # build_cloud's: the fast writer
        xyz, rgb = np.asarray(cloud.points), np.asarray(cloud.colors)
        _write_open3d(path, lambda p: write_ply_xyzrgb(p, xyz, rgb))
    else:
        _write_open3d(path, lambda p: open3d().io.write_point_cloud(p, cloud, write_ascii=False, compressed=False))
    if result.mesh is not None:
        mesh_path = Path(mesh_path) if mesh_path else path.with_name(f"{path.stem}_mesh.ply")
        _write_open3d(mesh_path, lambda p: open3d().io.write_triangle_mesh(p, result.mesh, write_ascii=False))
    return path
