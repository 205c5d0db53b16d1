"""A picture of a coloured cloud, ``cloud.png``: a top view and a perspective view side by side.

Users would rather look than open a viewer, and a headless machine has no OpenGL context for
Open3D's renderer, so both views are rasterised here with numpy (a z-buffer of one-pixel splats,
holes closed by a 3x3 dilation) and laid out with matplotlib's Agg backend.

Frames: points and camera positions in the cloud's world frame, the first camera-0 frame of KITTI
(x right, y down, z forward), metres.

- `top_view`: orthographic along +y (looking down); per pixel the highest point (smallest y) wins,
  so roofs and tree tops hide the road beneath them, as from a drone.
- `perspective_view`: a pinhole camera ``T_view_world`` (x right, y down, z forward in the view
  frame) with intrinsics ``K``; per pixel the nearest point wins.
- `chase_camera`: a view from behind and above the start, looking at the middle of the drive.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from advo.depth.engine.atomic import atomic_open

BACKGROUND = np.array([0.08, 0.08, 0.1])
MAX_POINTS = 600_000  # drawn at most (a seeded sample beyond)


def _check(xyz: np.ndarray, rgb: np.ndarray) -> None:
    if xyz.ndim != 2 or xyz.shape[1] != 3 or rgb.shape != xyz.shape:
        raise ValueError(f"expected xyz and rgb of shape (N, 3), got {xyz.shape} and {rgb.shape}")


def splat(pixels: np.ndarray, key: np.ndarray, rgb: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Rasterise: per pixel the colour of the point with the smallest ``key``.

    pixels: (N, 2) int (column, row), inside ``size`` = (width, height); key: (N,); rgb: (N, 3) in [0, 1].
    Returns (height, width, 3) float with `BACKGROUND` where no point falls, small holes closed.
    """
    width, height = size
    image = np.empty((height, width, 3))
    image[:] = BACKGROUND
    filled = np.zeros((height, width), bool)
    if len(pixels):
        flat = pixels[:, 1].astype(np.int64) * width + pixels[:, 0]
        # one int64 sort by (pixel, key quantised to 2^-20 of its range): the first of each pixel wins
        lo, span = float(key.min()), max(float(key.max() - key.min()), 1e-12)
        quantised = ((key - lo) * ((2**20 - 1) / span)).astype(np.int64)
        order = np.argsort((flat << 20) | quantised)
        flat_sorted = flat[order]
        first = np.ones(len(order), bool)
        first[1:] = flat_sorted[1:] != flat_sorted[:-1]
        winners = order[first]
        image.reshape(-1, 3)[flat[winners]] = rgb[winners]
        filled.reshape(-1)[flat[winners]] = True
    return _close_holes(image, filled)


def _close_holes(image: np.ndarray, filled: np.ndarray) -> np.ndarray:
    """Empty pixels with filled neighbours take their mean colour (one 3x3 pass; sparse far points)."""
    import cv2

    kernel = np.ones((3, 3), np.float32)
    weight = cv2.filter2D(filled.astype(np.float32), -1, kernel, borderType=cv2.BORDER_CONSTANT)
    summed = cv2.filter2D((image * filled[..., None]).astype(np.float32), -1, kernel, borderType=cv2.BORDER_CONSTANT)
    holes = ~filled & (weight >= 3)  # at least 3 of 8 neighbours: fills gaps, not the edge of the cloud
    image = image.copy()
    image[holes] = summed[holes] / weight[holes, None]
    return image


def top_view(xyz: np.ndarray, rgb: np.ndarray, longest: int = 1000, extent: tuple[float, float, float, float] | None = None
             ) -> tuple[np.ndarray, tuple[float, float, float, float]]:
    """Orthographic top view. xyz, rgb: (N, 3). Returns (image (H, W, 3), extent (x0, x1, z0, z1)).

    The longer side of the image has ``longest`` pixels of m metres; pixel (c, r) covers
    x = x0 + (c + 0.5) * m, z = z1 - (r + 0.5) * m (forward is up in the picture) and the returned
    extent is the one the pixels cover. ``extent`` defaults to the 0.5..99.5 % range of x and z (a few
    stray far points would otherwise shrink the drive to a dot).
    """
    _check(xyz, rgb)
    x0, x1, z0, z1 = extent if extent is not None else _extent(xyz)
    metres_per_pixel = max(x1 - x0, z1 - z0) / longest
    width = max(int(np.ceil((x1 - x0) / metres_per_pixel)), 1)
    height = max(int(np.ceil((z1 - z0) / metres_per_pixel)), 1)
    x1, z0 = x0 + width * metres_per_pixel, z1 - height * metres_per_pixel
    cols = np.floor((xyz[:, 0] - x0) / metres_per_pixel).astype(np.int64)
    rows = np.floor((z1 - xyz[:, 2]) / metres_per_pixel).astype(np.int64)
    inside = (cols >= 0) & (cols < width) & (rows >= 0) & (rows < height)
    pixels = np.stack([cols[inside], rows[inside]], 1)
    return splat(pixels, xyz[inside, 1], rgb[inside], (width, height)), extent


def project(xyz: np.ndarray, T_view_world: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pinhole projection. xyz: (N, 3) world; T_view_world (4, 4); K (3, 3). Returns (uv (N, 2), depth (N,))."""
    cam = xyz @ T_view_world[:3, :3].T.astype(xyz.dtype) + T_view_world[:3, 3].astype(xyz.dtype)
    z = cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (cam[:, :2] / z[:, None]) * np.diag(K)[:2] + K[:2, 2]
    return uv, z


def perspective_view(xyz: np.ndarray, rgb: np.ndarray, T_view_world: np.ndarray, K: np.ndarray,
                     size: tuple[int, int]) -> np.ndarray:
    """Z-buffered pinhole view (H, W, 3) of the points in front of the camera (depth > 0.5 m)."""
    _check(xyz, rgb)
    uv, z = project(xyz, T_view_world, K)
    width, height = size
    ok = z > 0.5
    cols = np.floor(uv[ok, 0]).astype(np.int64)
    rows = np.floor(uv[ok, 1]).astype(np.int64)
    inside = (cols >= 0) & (cols < width) & (rows >= 0) & (rows < height)
    pixels = np.stack([cols[inside], rows[inside]], 1)
    return splat(pixels, z[ok][inside], rgb[ok][inside], size)


def look_at(eye: np.ndarray, target: np.ndarray, down: np.ndarray = np.array([0.0, 1.0, 0.0])) -> np.ndarray:
    """T_view_world of a camera at ``eye`` looking at ``target`` (view frame: x right, y down, z forward)."""
    forward = np.asarray(target, float) - np.asarray(eye, float)
    forward /= np.linalg.norm(forward)
    right = np.cross(down, forward)
    if np.linalg.norm(right) < 1e-9:  # looking straight down: any right will do
        right = np.array([1.0, 0.0, 0.0])
    right /= np.linalg.norm(right)
    new_down = np.cross(forward, right)
    R = np.stack([right, new_down, forward])  # rows: the view axes in world coordinates
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ np.asarray(eye, float)
    return T


def chase_camera(positions: np.ndarray, back: float = 12.0, up: float = 7.0, ahead_m: float = 30.0) -> np.ndarray:
    """T_view_world ``back`` metres behind and ``up`` above the first position, looking at the road
    ``ahead_m`` metres along the start of the drive (the heading to the first position that far away)."""
    start = positions[0]
    dist = np.linalg.norm(positions - start, axis=1)
    far = np.flatnonzero(dist >= min(ahead_m, dist.max()))
    heading = positions[far[0]] - start if len(far) and dist.max() > 1.0 else np.array([0.0, 0.0, 1.0])
    heading[1] = 0.0  # level: y is the KITTI camera's down axis
    heading = heading / np.linalg.norm(heading) if np.linalg.norm(heading) > 1e-9 else np.array([0.0, 0.0, 1.0])
    eye = start - back * heading + np.array([0.0, -up, 0.0])  # y points down: minus is up
    return look_at(eye, start + ahead_m * heading + np.array([0.0, 1.5, 0.0]))  # the road, ~1.5 m below the camera


def picture_sample(n: int, max_points: int = MAX_POINTS, seed: int = 0) -> np.ndarray | None:
    """The sorted indices (max_points,) of the points `save_cloud_picture` draws of a cloud of ``n``; None: all."""
    if n <= max_points:
        return None
    return np.sort(np.random.default_rng(seed).choice(n, max_points, replace=False))


def save_cloud_picture(path: str | Path, xyz: np.ndarray, rgb: np.ndarray, positions: np.ndarray,
                       title: str = "", max_points: int = MAX_POINTS, seed: int = 0, total: int | None = None) -> Path:
    """Write ``path`` (PNG): top view with the camera path, and the chase-camera perspective view.

    xyz, rgb: (N, 3) cloud in the world frame (colours in [0, 1]); positions: (M, 3) camera centres.
    More than ``max_points`` points are subsampled (seeded, so the picture is reproducible). ``total``: the cloud's
    size where ``xyz`` is already `picture_sample`'s sample of it (the title says both).
    """
    from matplotlib.figure import Figure

    xyz, rgb = np.asarray(xyz), np.asarray(rgb)
    positions = np.asarray(positions, np.float64).reshape(-1, 3)
    _check(xyz, rgb)
    total = len(xyz) if total is None else int(total)
    keep = picture_sample(len(xyz), max_points, seed)
    if keep is not None:  # subsampled before any copy: a long drive's cloud is not copied whole
        xyz, rgb = xyz[keep], rgb[keep]
    xyz = np.asarray(xyz, np.float32)  # float32: half the memory traffic, centimetres at kilometres
    rgb = np.clip(np.asarray(rgb, np.float32), 0.0, 1.0)
    x0, x1, z0, z1 = _extent(xyz)
    if len(positions):  # the whole camera path stays in the picture
        x0, x1 = min(x0, positions[:, 0].min() - 2), max(x1, positions[:, 0].max() + 2)
        z0, z1 = min(z0, positions[:, 2].min() - 2), max(z1, positions[:, 2].max() + 2)
    top, (x0, x1, z0, z1) = top_view(xyz, rgb, 1000, (x0, x1, z0, z1))
    size = (960, 540)
    focal = 0.5 * size[0] / np.tan(np.radians(35))  # 70 degrees horizontal field of view
    K = np.array([[focal, 0, size[0] / 2], [0, focal, size[1] / 2], [0, 0, 1]])
    T_view_world = chase_camera(positions) if len(positions) else look_at(np.array([0.0, -10.0, -15.0]), np.zeros(3))
    view = perspective_view(xyz, rgb, T_view_world, K, size)

    fig = Figure(figsize=(16, 7), dpi=100, facecolor="white")
    ax_top = fig.add_axes([0.03, 0.06, 0.36, 0.86])
    ax_top.imshow(top, extent=(x0, x1, z0, z1), origin="upper", interpolation="nearest")
    if len(positions):
        ax_top.plot(positions[:, 0], positions[:, 2], color="#ff3b30", lw=1.2, label="camera path")
        ax_top.plot(positions[0, 0], positions[0, 2], "s", color="#ff3b30", ms=5, label="start")
        ax_top.legend(loc="upper right", fontsize=8)
    ax_top.set_xlabel("x [m]")
    ax_top.set_ylabel("z [m]")
    ax_top.set_title("top view")
    ax_view = fig.add_axes([0.42, 0.06, 0.56, 0.86])
    ax_view.imshow(view, interpolation="nearest")
    if len(positions):
        uv, z = project(positions, T_view_world, K)
        ok = z > 0.5
        ax_view.plot(uv[ok, 0], uv[ok, 1], color="#ff3b30", lw=1.0)
        ax_view.set_xlim(0, size[0])
        ax_view.set_ylim(size[1], 0)
    ax_view.set_axis_off()
    ax_view.set_title("view from behind the start")
    drawn = f"{len(xyz):,} points" if len(xyz) == total else f"{len(xyz):,} of {total:,} points"
    fig.suptitle(f"{title}{' - ' if title else ''}{drawn}", fontsize=11)
    path = Path(path)
    with atomic_open(path, "wb") as handle:
        fig.savefig(handle, format="png")
    return path


def _extent(points: np.ndarray) -> tuple[float, float, float, float]:
    if not len(points):
        return (-1.0, 1.0, -1.0, 1.0)
    (x0, z0), (x1, z1) = np.percentile(points[:, [0, 2]], [0.5, 99.5], axis=0)
    pad = 0.03 * max(x1 - x0, z1 - z0, 1e-6)
    return (x0 - pad, x1 + pad, z0 - pad, z1 + pad)
