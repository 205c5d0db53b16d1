"""Point clouds: back-projection against analytic scenes, filters, voxel means, PLY round trip, errors."""
from __future__ import annotations

import numpy as np
import pytest

from advo.pipeline.cloud import CloudConfig, build_cloud, write_cloud
from advo.depth.rig import disparity_to_depth, scale_intrinsics
from advo.pipeline.cloud.backproject import backproject, backproject_world, edge_score, keep_mask, pixel_rays, working_frame
from advo.pipeline.cloud.build import prefetch, write_ply_xyzrgb
from advo.pipeline.cloud.voxel_grid import VoxelAccumulator, morton_keys, reduce_by_key
from advo.depth.errors import InputError

W, H = 128, 64
K = np.array([[64.0, 0.0, 63.5], [0.0, 64.0, 20.0], [0.0, 0.0, 1.0]])
HEIGHT = 1.65  # camera above the ground plane: the road is y = +1.65 (y points down)
BOX = dict(z=8.0, x0=-1.0, x1=1.5, y0=-0.5, y1=HEIGHT)  # a frontal board standing on the road (world frame)


def pose(x=0.0, z=0.0, yaw=0.0):
    """T_w_cam: camera at (x, 0, z) turned by ``yaw`` about the (downward) y axis."""
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    T[:3, 3] = [x, 0.0, z]
    return T


def checker(xw, zw):
    """Ground colour at world (x, z): 1-m checker of red and blue."""
    red = (np.floor(xw) + np.floor(zw)).astype(int) % 2 == 0
    return np.where(red[..., None], [220, 30, 30], [30, 30, 220]).astype(np.uint8)


def render(T_w_cam, with_box=True, K=K, size=(W, H)):
    """Exact depth (h, w) metres (0 = sky) and RGB (h, w, 3) of the ground plane (+ the board)."""
    W, H = size
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)  # z = 1: t = depth
    d = rays @ T_w_cam[:3, :3].T
    c = T_w_cam[:3, 3]
    depth = np.zeros((H, W))
    rgb = np.zeros((H, W, 3), np.uint8)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (HEIGHT - c[1]) / d[..., 1]
    ground = np.isfinite(t) & (t > 0)
    depth[ground] = t[ground]
    p = c + d * np.where(ground, t, 0)[..., None]
    rgb[ground] = checker(p[..., 0], p[..., 2])[ground]
    if with_box:
        with np.errstate(divide="ignore", invalid="ignore"):
            tb = (BOX["z"] - c[2]) / d[..., 2]
        pb = c + d * np.where(np.isfinite(tb), tb, 0)[..., None]
        hit = (tb > 0) & (pb[..., 0] >= BOX["x0"]) & (pb[..., 0] <= BOX["x1"]) & (pb[..., 1] >= BOX["y0"]) & (pb[..., 1] < BOX["y1"])
        hit &= (depth == 0) | (tb < depth)
        depth[hit] = tb[hit]
        rgb[hit] = [30, 200, 30]
    return depth.astype(np.float32), rgb


def on_surface(xyz, tol):
    """Points within ``tol`` of the ground or of the board."""
    ground = np.abs(xyz[:, 1] - HEIGHT) < tol
    board = (np.abs(xyz[:, 2] - BOX["z"]) < tol) & (xyz[:, 0] > BOX["x0"] - tol) & (xyz[:, 0] < BOX["x1"] + tol)
    return ground | board


EXACT = CloudConfig(stride=1, voxel_size=0.0, max_width=0, border=0.0, edge_threshold=0.0, max_depth=60.0)
POSES = np.stack([pose(), pose(x=0.3, z=2.0, yaw=0.1), pose(x=0.5, z=4.0, yaw=-0.05)])


def test_disparity_to_depth_hand_worked():
    frac = np.array([[0.1, 0.0], [-0.2, np.nan]], np.float32)
    depth = disparity_to_depth(frac, 0.58, 0.54)
    assert depth[0, 0] == pytest.approx(0.58 * 0.54 / 0.1, rel=1e-6)
    assert (depth.ravel()[1:] == 0).all()  # no disparity = sky = no depth


def test_scale_intrinsics_keeps_pixel_centres():
    K2 = scale_intrinsics(K, (W, H), (W // 2, H // 2))
    # pixel centre 10 of the full image sits at 4.75 in the half image (OpenCV's resize convention)
    assert K2[0, 0] == 32 and K2[0, 2] == pytest.approx((63.5 + 0.5) / 2 - 0.5)
    assert K2[0, 0] / (W // 2) == K[0, 0] / W  # fx / W is size-independent


def test_ground_plane_and_board_back_project_onto_the_surfaces():
    depths, images = zip(*(render(T) for T in POSES))
    res = build_cloud(list(images), POSES, K, depths=list(depths), conf=EXACT, progress=False)
    xyz, rgb = np.asarray(res.cloud.points), np.asarray(res.cloud.colors)
    assert len(xyz) == sum(int((d > 0.5).sum() - (d > 60).sum()) for d in depths)
    assert on_surface(xyz, 1e-4).all()
    ground = np.abs(xyz[:, 1] - HEIGHT) < 1e-4
    assert ground.sum() > 0.5 * len(xyz) and (~ground).sum() > 100  # both surfaces seen
    # colours travel with their points: each ground point has the checker colour of its world position
    # (away from the checker lines, where a pixel straddles two squares)
    g = xyz[ground]
    inner = (np.abs(g[:, [0, 2]] - np.round(g[:, [0, 2]])) > 0.05).all(axis=1)
    np.testing.assert_allclose(rgb[ground][inner], checker(g[inner, 0], g[inner, 2]) / 255.0, atol=1e-6)


def test_two_frames_agree_in_the_world_frame():
    """The same world point seen from two poses lands at the same place (the pose is applied right)."""
    conf = EXACT
    d0, i0 = render(POSES[0])
    d1, i1 = render(POSES[1])
    a = np.asarray(build_cloud([i0], POSES[:1], K, depths=[d0], conf=conf, progress=False).cloud.points)
    b = np.asarray(build_cloud([i1], POSES[1:2], K, depths=[d1], conf=conf, progress=False).cloud.points)
    # board points of both frames: same plane z = 8 in the world, overlapping x ranges
    ba, bb = a[np.abs(a[:, 2] - BOX["z"]) < 1e-4], b[np.abs(b[:, 2] - BOX["z"]) < 1e-4]
    assert len(ba) > 50 and len(bb) > 50
    import open3d as o3d

    pa = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(ba))
    pb = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(bb))
    # nearest-neighbour gap is at most the pixel footprint (8 m / 64 px = 0.125 m), not a misplacement
    assert np.median(np.asarray(pb.compute_point_cloud_distance(pa))) < 0.1
    # a wrong pose (identity for frame 1) would put its board at z = 8 in the camera, i.e. 10 in the world
    wrong = np.asarray(build_cloud([i1], POSES[:1], K, depths=[d1], conf=conf, progress=False).cloud.points)
    assert not on_surface(wrong, 0.05).all()


def test_camera_extrinsic_is_applied():
    """Images of camera 2 (0.06 m left... right of camera 0) with camera-0 poses land on the surfaces."""
    T_cam2_cam0 = np.eye(4)
    T_cam2_cam0[0, 3] = 0.06  # KITTI: camera 2 sits 6 cm along -x of camera 0, so x_cam2 = x_cam0 + 0.06
    T_w_cam2 = POSES[1] @ np.linalg.inv(T_cam2_cam0)
    d, img = render(T_w_cam2)
    res = build_cloud([img], POSES[1:2], K, depths=[d], T_cam_cam0=T_cam2_cam0, conf=EXACT, progress=False)
    assert on_surface(np.asarray(res.cloud.points), 1e-4).all()
    res = build_cloud([img], POSES[1:2], K, depths=[d], conf=EXACT, progress=False)  # extrinsic ignored
    board = np.asarray(res.cloud.points)
    board = board[np.abs(board[:, 1] - HEIGHT) > 0.01]
    assert np.abs(board[:, 2] - BOX["z"]).min() > 1e-3  # shifted off the board plane by the 6 cm


def test_disparity_input_matches_depth_input():
    d, img = render(POSES[0])
    fx_over_w, B = K[0, 0] / W, 0.54
    frac = np.where(d > 0, fx_over_w * B / np.maximum(d, 1e-9), 0).astype(np.float32)
    a = build_cloud([img], POSES[:1], K, depths=[d], conf=EXACT, progress=False)
    b = build_cloud([img], POSES[:1], K, disparities=[frac], baseline=B, conf=EXACT, progress=False)
    np.testing.assert_allclose(np.asarray(b.cloud.points), np.asarray(a.cloud.points), atol=1e-4)


def test_low_resolution_depth_works_at_its_own_size():
    """A depth map smaller than the image (the network's size) back-projects with K scaled to it, and
    max_width shrinks a full-size map without moving the surfaces (inverse depth is area-averaged)."""
    d, img = render(POSES[0])
    small, _ = render(POSES[0], K=scale_intrinsics(K, (W, H), (W // 2, H // 2)), size=(W // 2, H // 2))
    res = build_cloud([img], POSES[:1], K, depths=[small], conf=EXACT, progress=False)
    xyz = np.asarray(res.cloud.points)
    assert 0.5 * (W // 2) * (H // 2) < len(xyz) <= (W // 2) * (H // 2)
    assert on_surface(xyz, 1e-4).all()
    shrunk = CloudConfig(stride=1, voxel_size=0.0, max_width=W // 2, border=0.0, max_depth=60.0)
    xyz = np.asarray(build_cloud([img], POSES[:1], K, depths=[d], conf=shrunk, progress=False).cloud.points)
    assert len(xyz) > 0.4 * (W // 2) * (H // 2)
    assert on_surface(xyz, 1e-3).mean() > 0.99


def test_filters_far_border_sky_and_depth_edges():
    d, img = render(POSES[0])
    conf = CloudConfig(max_depth=20.0, border=0.05, edge_threshold=30.0)
    keep = keep_mask(d, K[0, 0], conf)
    assert not keep[d == 0].any() and not keep[d > 20].any()  # sky and far
    b = round(0.05 * W)
    assert not keep[:b].any() and not keep[:, -b:].any()
    # the road scores Z / h (about the cotangent of the viewing angle), hand-worked at 10 m
    score = edge_score(d, K[0, 0])
    row = int(round(K[1, 2] + K[1, 1] * HEIGHT / 10.0))
    z = d[row, 5]
    assert score[row, 5] == pytest.approx(z / HEIGHT, rel=0.05)
    # a network's disparity is smooth across occlusions: blurred inverse depth puts points in mid-air
    # around the board; the edge filter removes most (rendered at 256 x 128, where a 5-px blur is
    # a realistic width for a depth edge)
    import cv2

    K2 = scale_intrinsics(K, (W, H), (2 * W, 2 * H))
    d2, img2 = render(POSES[0], K=K2, size=(2 * W, 2 * H))
    inv = cv2.blur(np.where(d2 > 0, 1 / np.maximum(d2, 1e-9), 0).astype(np.float32), (5, 5))
    blurred = np.where(inv > 0, 1 / np.maximum(inv, 1e-9), 0).astype(np.float32)
    loose = CloudConfig(stride=1, voxel_size=0.0, max_width=0, border=0.0, edge_threshold=0.0)
    tight = CloudConfig(stride=1, voxel_size=0.0, max_width=0, border=0.0, edge_threshold=30.0)
    xa = np.asarray(build_cloud([img2], POSES[:1], K2, depths=[blurred], conf=loose, progress=False).cloud.points)
    xb = np.asarray(build_cloud([img2], POSES[:1], K2, depths=[blurred], conf=tight, progress=False).cloud.points)
    off_a, off_b = (~on_surface(xa, 0.3)).mean(), (~on_surface(xb, 0.3)).mean()
    assert off_a > 0.01 and off_b < 0.3 * off_a
    assert len(xb) > 0.95 * len(xa)  # ... while the road and the board stay


def test_voxel_accumulator_keeps_exact_means_across_merges():
    rng = np.random.default_rng(1)
    acc = VoxelAccumulator(1.0, pending_limit=7)  # tiny limit: many merges
    pts = rng.uniform(0, 3, (500, 3))
    cols = rng.integers(0, 256, (500, 3)).astype(np.uint8)
    for k in range(0, 500, 50):
        acc.add(pts[k:k + 50], cols[k:k + 50])
    xyz, rgb = acc.points()
    keys = np.floor(pts).astype(int) @ [9, 3, 1]
    assert len(xyz) == len(np.unique(keys)) == len(acc)
    order = np.argsort(np.floor(xyz).astype(int) @ [9, 3, 1])
    for j, key in enumerate(np.unique(keys)):
        sel = keys == key
        np.testing.assert_allclose(xyz[order[j]], pts[sel].mean(0), atol=1e-12)
        np.testing.assert_allclose(rgb[order[j]], cols[sel].mean(0) / 255, atol=1e-12)


def test_voxel_means_hand_worked():
    """Four points in two 1-m voxels: the means and colours worked out by hand, whatever the split."""
    xyz = np.array([[0.2, 0.2, 0.2], [0.6, 0.4, 0.8], [1.5, 0.5, 0.5], [1.1, 0.9, 0.1]])
    rgb = np.array([[0, 0, 255], [100, 50, 255], [255, 0, 0], [155, 10, 0]], np.uint8)
    mean = {(0, 0, 0): ([0.4, 0.3, 0.5], [50, 25, 255]), (1, 0, 0): ([1.3, 0.7, 0.3], [205, 5, 0])}
    for splits in ([4], [1, 3], [2, 1, 1]):  # one add, or several adds merged
        acc = VoxelAccumulator(1.0, pending_limit=1)
        for a, b in zip(np.cumsum([0] + splits[:-1]), np.cumsum(splits)):
            acc.add(xyz[a:b], rgb[a:b])
        p, c = acc.points()
        assert len(p) == 2 == len(acc)
        for pi, ci in zip(p, c):
            want_p, want_c = mean[tuple(np.floor(pi).astype(int))]
            np.testing.assert_allclose(pi, want_p, atol=1e-12)
            np.testing.assert_allclose(ci, np.array(want_c) / 255, atol=1e-12)
    keys, sums, _, counts = reduce_by_key(np.array([7, 3, 7, 7]), xyz, rgb.astype(float))
    np.testing.assert_array_equal(keys, [3, 7])
    np.testing.assert_array_equal(counts, [1, 3])
    np.testing.assert_allclose(sums[1], xyz[[0, 2, 3]].sum(0), atol=1e-12)


def test_morton_keys_interleave_the_axes_and_are_one_to_one():
    idx = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [3, 0, 0], [1, 1, 1], [(1 << 21) - 1] * 3])
    np.testing.assert_array_equal(morton_keys(idx), [0, 1, 2, 4, 9, 7, (1 << 63) - 1])
    rng = np.random.default_rng(3)
    many = rng.integers(0, 1 << 21, (20000, 3))
    many[:5000] = many[:5000] % 8  # plenty of repeats
    assert len(np.unique(morton_keys(many))) == len(np.unique(many, axis=0))


def test_voxel_accumulator_float_colours_and_no_downsampling():
    acc = VoxelAccumulator(1.0)
    acc.add([[0.1, 0.1, 0.1], [0.3, 0.3, 0.3]], [[0.2, 0.4, 1.0], [0.4, 0.0, 0.0]])
    np.testing.assert_allclose(acc.points()[1], [[0.3, 0.2, 0.5]], atol=1e-12)
    keep = VoxelAccumulator(0.0)  # every point kept, in the order added
    pts = np.arange(12.0).reshape(4, 3)
    keep.add(pts[:3], np.zeros((3, 3), np.uint8))
    keep.add(pts[3:], np.full((1, 3), 255, np.uint8))
    p, c = keep.points()
    np.testing.assert_array_equal(p, pts)
    np.testing.assert_array_equal(c[:, 0], [0, 0, 0, 1])


def test_backprojection_of_a_plane_at_known_depth():
    """A fronto-parallel plane Z = 5 seen through a skewed K lies at K^-1 (u, v, 1) * 5, then at
    R p + t in the world; the two back-projections agree with each other and with the hand formula."""
    Ks = np.array([[50.0, 2.0, 20.0], [0.0, 40.0, 10.0], [0.0, 0.0, 1.0]])
    depth = np.full((16, 32), 5.0, np.float32)
    mask = np.zeros(depth.shape, bool)
    mask[[0, 3, 15], [0, 31, 7]] = True
    cam = backproject(depth, Ks, mask)
    v, u = np.nonzero(mask)
    y = (v - 10.0) / 40.0
    x = (u - 20.0 - 2.0 * y) / 50.0
    np.testing.assert_allclose(cam, np.stack([x, y, np.ones_like(x)], 1) * 5.0, atol=1e-12)
    np.testing.assert_allclose(pixel_rays(Ks, depth.shape)[v, u] @ Ks.T, np.stack([u, v, np.ones_like(u)], 1), atol=1e-12)
    T = pose(x=1.0, z=-2.0, yaw=0.3)
    world = backproject_world(depth, pixel_rays(Ks, depth.shape), mask, T)
    np.testing.assert_allclose(world, cam @ T[:3, :3].T + T[:3, 3], atol=1e-12)


def _reference_cloud(images, depths, poses, K, conf):
    """The slow, obvious build: a per-pixel loop and a dict of voxel sums (filters from keep_mask)."""
    sums = {}
    for img, d, T in zip(images, depths, poses):
        img_s, d_s, K_s = working_frame(img, d, K, conf.max_width)
        keep = keep_mask(d_s, K_s[0, 0], conf)
        Kinv = np.linalg.inv(K_s)
        for v in range(d_s.shape[0]):
            for u in range(d_s.shape[1]):
                if keep[v, u]:
                    p = T[:3, :3] @ (Kinv @ [u, v, 1.0] * d_s[v, u]) + T[:3, 3]
                    key = tuple(np.floor(p / conf.voxel_size).astype(int))
                    s = sums.setdefault(key, [np.zeros(3), np.zeros(3), 0])
                    s[0] += p
                    s[1] += img_s[v, u] / 255.0
                    s[2] += 1
    xyz = np.array([s[0] / s[2] for s in sums.values()])
    rgb = np.array([s[1] / s[2] for s in sums.values()])
    return xyz, rgb


def _sorted_rows(*arrays):
    order = np.lexsort(arrays[0].T[::-1])
    return [a[order] for a in arrays]


def test_build_cloud_equals_a_per_pixel_reference_on_random_frames():
    """Random depth, colours, intrinsics (with skew) and poses, several points per voxel, frames
    shrunk by max_width: the same voxel means and colours as the loop (the Morton order of the voxels
    changes nothing)."""
    rng = np.random.default_rng(7)
    Kr = np.array([[30.0, 0.5, 23.5], [0.0, 28.0, 11.0], [0.0, 0.0, 1.0]])
    images = [rng.integers(0, 256, (24, 48, 3), dtype=np.uint8) for _ in range(3)]
    depths = [rng.uniform(1.0, 6.0, (24, 48)).astype(np.float32) for _ in range(3)]
    depths[1][:3] = 0  # some pixels without depth
    poses = np.stack([pose(), pose(x=0.4, z=1.0, yaw=0.2), pose(x=-0.3, z=2.0, yaw=-0.4)])
    conf = CloudConfig(stride=1, voxel_size=1.0, border=0.05, edge_threshold=0.0, max_width=32)
    res = build_cloud(images, poses, Kr, depths=depths, conf=conf, progress=False)
    xyz, rgb = np.asarray(res.cloud.points), np.asarray(res.cloud.colors)
    ref_xyz, ref_rgb = _reference_cloud(images, depths, poses, Kr, conf)
    assert len(ref_xyz) < 0.5 * res.stats["raw_points"] and len(xyz) == len(ref_xyz)  # voxels do average
    xyz, rgb = _sorted_rows(xyz, rgb)
    ref_xyz, ref_rgb = _sorted_rows(ref_xyz, ref_rgb)
    # the grid sums float32 offsets from each voxel's corner: float32's 2^-24 of the edge, a few times over
    np.testing.assert_allclose(xyz, ref_xyz, rtol=0, atol=1e-6 * conf.voxel_size)
    assert np.abs(xyz - ref_xyz).max() > 1e-12  # (float64 sums would agree to 1e-12: the tolerance is float32's)
    np.testing.assert_allclose(rgb, ref_rgb, atol=1e-12)


def test_ply_writer_matches_open3d_byte_for_byte(tmp_path):
    import open3d as o3d

    rng = np.random.default_rng(5)
    xyz = rng.normal(0, 10, (1000, 3))
    rgb = rng.uniform(-0.1, 1.1, (1000, 3))  # out of range: clipped
    rgb[:10] = (np.arange(30).reshape(10, 3) + 0.5) / 255  # halves: open3d rounds them up
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
    cloud.colors = o3d.utility.Vector3dVector(rgb)
    assert o3d.io.write_point_cloud(str(tmp_path / "o3d.ply"), cloud, write_ascii=False, compressed=False)
    assert write_ply_xyzrgb(str(tmp_path / "ours.ply"), np.asarray(cloud.points), np.asarray(cloud.colors))
    assert (tmp_path / "ours.ply").read_bytes() == (tmp_path / "o3d.ply").read_bytes()
    assert write_ply_xyzrgb(str(tmp_path / "chunked.ply"), np.asarray(cloud.points), np.asarray(cloud.colors), chunk=77)
    assert (tmp_path / "chunked.ply").read_bytes() == (tmp_path / "o3d.ply").read_bytes()  # 1000 rows in 13 chunks
    assert write_ply_xyzrgb(str(tmp_path / "empty.ply"), np.empty((0, 3)), np.empty((0, 3)))  # a valid PLY of no vertex
    assert len(o3d.io.read_point_cloud(str(tmp_path / "empty.ply")).points) == 0
    assert (tmp_path / "empty.ply").read_bytes().startswith(b"ply\nformat binary_little_endian 1.0\n")


def test_prefetch_keeps_order_reads_ahead_boundedly_and_raises_at_the_frame():
    import threading

    reads, lock = [], threading.Lock()

    def read(i):
        with lock:
            reads.append(i)
        if i == 6:
            raise InputError("frame 6 is broken")
        return i * 10

    got = []
    with pytest.raises(InputError, match="frame 6"):
        for x in prefetch([0, 2, 4, 6, 8, 10], read, ahead=2):
            got.append(x)
            with lock:
                assert len(reads) <= len(got) + 2  # never more than `ahead` frames beyond the current
    assert got == [0, 20, 40] and reads[:4] == [0, 2, 4, 6]
    assert list(prefetch(range(5), lambda i: -i)) == [0, -1, -2, -3, -4]

    def slow_first(i):  # with two readers the later frames finish first: they still come in frame order
        import time

        time.sleep(0.05 if i == 0 else 0.0)
        with lock:
            reads.append(threading.current_thread().name)
        return i

    reads.clear()
    assert list(prefetch(range(8), slow_first, ahead=4, readers=2)) == list(range(8))
    assert len(set(reads)) == 2  # both readers read


def test_two_readers_build_the_same_cloud_as_one():
    """Frames read by two threads still accumulate in frame order (the sums' rounding depends on it), and the
    neighbour count splits its voxels between them: the same points, colours and order."""
    frames = [render(P) for P in POSES[:4]]
    args = ([img for _, img in frames], POSES[:4], K)
    conf = CloudConfig(stride=1, voxel_size=0.05, min_voxel_neighbors=2)
    one = build_cloud(*args, depths=[d for d, _ in frames], conf=conf, progress=False)
    two = build_cloud(*args, depths=[d for d, _ in frames], conf=conf, progress=False, readers=2)
    assert len(one.cloud.points) > 100
    np.testing.assert_array_equal(np.asarray(one.cloud.points), np.asarray(two.cloud.points))
    np.testing.assert_array_equal(np.asarray(one.cloud.colors), np.asarray(two.cloud.colors))


def test_voxel_downsampling_bounds_the_cloud_and_outliers_go():
    """Many frames of the same view cost no more points than one; a lone far point (an isolated voxel) is removed."""
    d, img = render(POSES[0])
    conf = CloudConfig(stride=1, voxel_size=0.2)
    one = build_cloud([img], POSES[:1], K, depths=[d], conf=conf, progress=False)
    many = build_cloud([img] * 6, np.repeat(POSES[:1], 6, 0), K, depths=[d] * 6, conf=conf, progress=False)
    assert len(many.cloud.points) == len(one.cloud.points) and many.stats["raw_points"] == 6 * one.stats["raw_points"]
    spiky = d.copy()
    spiky[40, 64] = 3.0  # one pixel far in front of the road
    conf = CloudConfig(stride=1, voxel_size=0.05, min_voxel_neighbors=1, edge_threshold=0.0)
    xyz = np.asarray(build_cloud([img], POSES[:1], K, depths=[spiky], conf=conf, progress=False).cloud.points)
    assert on_surface(xyz, 0.05).all()


def test_ply_reads_back_with_colours(tmp_path):
    import open3d as o3d

    depths, images = zip(*(render(T) for T in POSES))
    res = build_cloud(list(images), POSES, K, depths=list(depths), conf=CloudConfig(stride=1, voxel_size=0.1), progress=False)
    out = write_cloud(res, tmp_path / "sub" / "cloud.ply")
    assert out.read_bytes()[:200].find(b"format binary_little_endian") > 0
    back = o3d.io.read_point_cloud(str(out))
    assert back.has_colors() and len(back.points) == len(res.cloud.points) > 100
    np.testing.assert_allclose(np.asarray(back.points), np.asarray(res.cloud.points), atol=1e-6)
    np.testing.assert_allclose(np.asarray(back.colors), np.asarray(res.cloud.colors), atol=1 / 255 + 1e-6)
    assert sorted(p.name for p in out.parent.iterdir()) == ["cloud.ply"]  # no temporary left behind


def test_a_cloud_kept_as_its_grid_writes_the_same_file_a_chunk_at_a_time(tmp_path):
    from advo.pipeline.cloud import build

    depths, images = zip(*(render(T) for T in POSES))
    conf = CloudConfig(stride=1, voxel_size=0.1, min_voxel_neighbors=1)
    whole = build_cloud(list(images), POSES, K, depths=list(depths), conf=conf, progress=False)
    kept = build_cloud(list(images), POSES, K, depths=list(depths), conf=conf, progress=False, materialise=False)
    assert kept.cloud is None and kept.stats == whole.stats and len(kept.grid) == whole.stats["points"] > 100
    xyz, rgb = kept.grid.points()
    np.testing.assert_array_equal(xyz, np.asarray(whole.cloud.points))
    np.testing.assert_array_equal(rgb, np.asarray(whole.cloud.colors))
    np.testing.assert_array_equal(kept.grid.means("xyz", slice(7, 40)), xyz[7:40])  # a writer's chunk
    np.testing.assert_array_equal(kept.grid.means("rgb", slice(7, 40)), rgb[7:40])
    picked = np.array([3, 8, 60])  # sorted indices: the picture's sample
    np.testing.assert_array_equal(kept.grid.means("xyz", picked), xyz[picked])
    write_cloud(whole, tmp_path / "whole.ply")
    write_cloud(kept, tmp_path / "kept.ply")
    build.write_grid_ply(str(tmp_path / "chunks.ply"), kept.grid, chunk=13)  # chunks that do not divide the grid
    assert (tmp_path / "kept.ply").read_bytes() == (tmp_path / "whole.ply").read_bytes()
    assert (tmp_path / "chunks.ply").read_bytes() == (tmp_path / "whole.ply").read_bytes()


def test_a_streamed_cloud_is_built_and_written_without_open3d(tmp_path, monkeypatch):
    import sys

    depths, images = zip(*(render(T) for T in POSES))
    monkeypatch.setitem(sys.modules, "open3d", None)  # any `import open3d` now raises ImportError
    kept = build_cloud(list(images), POSES, K, depths=list(depths), conf=CloudConfig(stride=1, voxel_size=0.1),
                       progress=False, materialise=False)
    write_cloud(kept, tmp_path / "cloud.ply")  # advo run's path: Open3D's import (a second and more) never paid
    assert (tmp_path / "cloud.ply").stat().st_size > 27 * 100
    with pytest.raises(ImportError):
        build_cloud(list(images), POSES, K, depths=list(depths), conf=CloudConfig(stride=1, voxel_size=0.1), progress=False)


def test_tsdf_mesh_lies_on_the_ground(tmp_path):
    import open3d as o3d

    depths, images = zip(*(render(T, with_box=False) for T in POSES))
    conf = CloudConfig(stride=1, mesh=True, mesh_voxel=0.1, max_depth=15.0)
    res = build_cloud(list(images), POSES, K, depths=list(depths), conf=conf, progress=False)
    verts = np.asarray(res.mesh.vertices)
    assert len(res.mesh.triangles) > 100 and res.mesh.has_vertex_colors()
    assert np.median(np.abs(verts[:, 1] - HEIGHT)) < 0.02  # half a pixel off would be ~0.05 (see tsdf.py)
    write_cloud(res, tmp_path / "cloud.ply")
    mesh = o3d.io.read_triangle_mesh(str(tmp_path / "cloud_mesh.ply"))
    assert len(mesh.triangles) == len(res.mesh.triangles)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(images=[]), "no frames"),
        (dict(poses=POSES[:2]), "poses of shape"),
        (dict(depths=None), "exactly one of"),
        (dict(K=np.zeros((3, 3))), "intrinsics"),
        (dict(depths=None, disparities=[np.ones((H, W), np.float32)] * 3), "baseline"),
    ],
)
def test_bad_inputs_are_one_line_input_errors(kwargs, message):
    d, img = render(POSES[0])
    args = dict(images=[img] * 3, poses=POSES, K=K, depths=[d] * 3, conf=EXACT, progress=False)
    args.update(kwargs)
    with pytest.raises(InputError, match=message) as info:
        build_cloud(**args)
    assert "\n" not in str(info.value)


# ------------------------------------------------------------------ export-ply from files on disk
FX = K[0, 0]
T_CAM2_CAM0 = np.eye(4)
T_CAM2_CAM0[0, 3] = 0.06


def make_sequence(root, n=4, with_depth=True, gt=True):
    """A KITTI odometry layout of the analytic scene: image_2 (camera 2, 6 cm right of camera 0... as
    KITTI: P2[0,3] = fx * 0.06), depth_2 (uint16 metres*256), calib.txt, times.txt, poses/00.txt."""
    import cv2

    from advo.vo.pose_io import write_kitti_poses

    seq = root / "sequences" / "00"
    (seq / "image_2").mkdir(parents=True)
    poses = np.stack([pose(x=0.1 * i, z=1.5 * i, yaw=0.03 * i) for i in range(n)])
    for i, T in enumerate(poses):
        d, img = render(T @ np.linalg.inv(T_CAM2_CAM0))
        cv2.imwrite(str(seq / "image_2" / f"{i:06d}.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        if with_depth:
            (seq / "depth_2").mkdir(exist_ok=True)
            cv2.imwrite(str(seq / "depth_2" / f"{i:06d}.png"), np.clip(np.round(d * 256), 0, 65535).astype(np.uint16))
    Kp = np.hstack([K, np.zeros((3, 1))])
    lines = []
    for c, tx in enumerate((0.0, -0.54, 0.06, -0.48)):
        P = Kp.copy()
        P[0, 3] = FX * tx
        lines.append(f"P{c}: " + " ".join(f"{v:.12e}" for v in P.ravel()))
    (seq / "calib.txt").write_text("\n".join(lines) + "\n")
    (seq / "times.txt").write_text("".join(f"{0.1 * i:.6e}\n" for i in range(n)))
    if gt:
        write_kitti_poses(root / "poses" / "00.txt", poses)
    return root, poses


def export(tmp_path, **kw):
    from advo.pipeline.stages.export_ply import ExportConfig, main

    base = dict(data=str(tmp_path / "kitti"), seq="00", out=str(tmp_path / "out" / "cloud.ply"),
                cloud=CloudConfig(stride=1, voxel_size=0.05, max_depth=30.0))
    base.update(kw)
    return main(ExportConfig(**base))


def test_export_exact_depth_with_ground_truth_lies_on_the_surfaces(tmp_path):
    import open3d as o3d

    make_sequence(tmp_path / "kitti")
    out = export(tmp_path, poses="gt", exact_depth=True)
    cloud = o3d.io.read_point_cloud(str(out))
    xyz = np.asarray(cloud.points)
    assert cloud.has_colors() and len(xyz) > 1000
    assert on_surface(xyz, 0.01).mean() > 0.999  # depth PNGs hold 1/256 m steps
    road = np.abs(xyz[:, 1] - HEIGHT) < 0.2
    assert abs(np.median(xyz[road, 1]) - HEIGHT) < 0.005
    assert (out.parent / "cloud.yaml").is_file()


def test_export_trajectory_file_and_indexed_gaps(tmp_path):
    from advo.vo.pose_io import write_kitti_poses

    _, poses = make_sequence(tmp_path / "kitti", gt=False)
    write_kitti_poses(tmp_path / "traj.txt", poses)
    import open3d as o3d

    xyz = np.asarray(o3d.io.read_point_cloud(str(export(tmp_path, poses=str(tmp_path / "traj.txt"), exact_depth=True))).points)
    assert on_surface(xyz, 0.01).mean() > 0.999
    # indexed form with frames 1 and 2 missing: only frames 0 and 3 are used
    rows = [f"{i} " + " ".join(f"{v:.12e}" for v in poses[i, :3].ravel()) for i in (0, 3)]
    (tmp_path / "idx.txt").write_text("\n".join(rows) + "\n")
    from advo.pipeline.stages.export_ply import ExportConfig, resolve_inputs

    conf = ExportConfig(data=str(tmp_path / "kitti"), seq="00", poses=str(tmp_path / "idx.txt"), exact_depth=True,
                        cloud=CloudConfig(stride=1))
    _, frames, _ = resolve_inputs(conf)
    assert frames == [0, 3]
    xyz = np.asarray(o3d.io.read_point_cloud(str(export(tmp_path, poses=str(tmp_path / "idx.txt"), exact_depth=True))).points)
    assert on_surface(xyz, 0.01).mean() > 0.999


class ConstantDisparity:
    """Stand-in depth network: disparity 0.05 of the width everywhere, at 64 x 32."""

    input_size = (64, 32)
    post_process = False

    def predict(self, x):
        return x.new_full((x.shape[0], 1, 32, 64), 0.05)


def test_export_from_a_disparity_cache_uses_fx_over_w_and_the_baseline(tmp_path):
    from advo.pipeline.cache import CacheConfig
    from advo.pipeline.cache import main as fill_cache

    make_sequence(tmp_path / "kitti", n=2, with_depth=False)
    (tmp_path / "fake.pt").write_bytes(b"fake checkpoint")
    cache = fill_cache(CacheConfig(ckpt=str(tmp_path / "fake.pt"), data=str(tmp_path / "kitti"), out=str(tmp_path / "cache"),
                                   workers=0, batch_size=2), predictor=ConstantDisparity())
    cfg = CloudConfig(stride=2, voxel_size=0.0, border=0.0, edge_threshold=0.0)
    out = export(tmp_path, poses="gt", cache=str(cache), cloud=cfg)
    import open3d as o3d

    xyz = np.asarray(o3d.io.read_point_cloud(str(out)).points)
    # frame 0 only (stride 2): its camera-2 frame is the world shifted by the 6 cm extrinsic
    assert len(xyz) == 64 * 32
    np.testing.assert_allclose(xyz[:, 2], (FX / W) * 0.54 / 0.05, rtol=1e-3)  # float16 cache
    assert abs(xyz[:, 0].mean() + 0.06) < 1e-3  # without T_cam_cam0 the mean would be 0


@pytest.mark.parametrize(
    "kw, message",
    [
        (dict(poses="gt"), "exactly one depth source"),
        (dict(poses="", exact_depth=True), "no trajectory"),
        (dict(poses="MISSING", exact_depth=True), "no such file"),
        (dict(poses="SHORT", exact_depth=True), "3 poses but sequence 00 has 4 frames"),
        (dict(poses="gt", exact_depth=True, data="NOGT"), "no ground-truth poses"),
        (dict(poses="gt", exact_depth=True, data="NODEPTH"), "no exact depth"),
        (dict(poses="gt", exact_depth=True, data="NOCALIB"), "calib"),
        (dict(poses="gt", exact_depth=True, data="EMPTY"), "no images"),
    ],
)
def test_export_bad_inputs_are_one_line_errors_and_write_nothing(tmp_path, kw, message):
    from advo.vo.pose_io import write_kitti_poses

    _, poses = make_sequence(tmp_path / "kitti")
    write_kitti_poses(tmp_path / "short.txt", poses[:3])
    special = {"NOGT": (dict(gt=False), "nogt"), "NODEPTH": (dict(with_depth=False), "nodepth"),
               "NOCALIB": ({}, "nocalib"), "EMPTY": ({}, "empty")}
    if kw.get("data") in special:
        opts, name = special[kw["data"]]
        make_sequence(tmp_path / name, **opts)
        if name == "nocalib":
            (tmp_path / name / "sequences" / "00" / "calib.txt").unlink()
        if name == "empty":
            for p in (tmp_path / name / "sequences" / "00" / "image_2").iterdir():
                p.unlink()
        kw["data"] = str(tmp_path / name)
    kw["poses"] = {"MISSING": str(tmp_path / "nope.txt"), "SHORT": str(tmp_path / "short.txt")}.get(kw["poses"], kw["poses"])
    with pytest.raises(InputError, match=message) as info:
        export(tmp_path, **kw)
    assert "\n" not in str(info.value)
    assert not (tmp_path / "out").exists()


def test_cloud_distance_measures_a_known_offset():
    from advo.pipeline.cloud.accuracy import cloud_distance

    rng = np.random.default_rng(3)
    ref = np.column_stack([rng.uniform(-5, 5, 4000), np.full(4000, HEIGHT), rng.uniform(2, 20, 4000)])
    other = np.column_stack([rng.uniform(-5, 5, 2000), np.full(2000, HEIGHT + 0.05), rng.uniform(2, 20, 2000)])
    res = cloud_distance(other, ref)
    # point-to-surface sees the 5 cm offset; point-to-point adds the sampling gap between points
    assert res["p2s"]["median_m"] == pytest.approx(0.05, abs=1e-6)
    assert res["p2p"]["median_m"] > 0.05
    assert cloud_distance(ref, ref)["p2s"]["median_m"] == 0


# ------------------------------------------------------------------------ the synthetic world
@pytest.fixture(scope="module")
def synth_seq(tmp_path_factory):
    from _synth_short import synth_short

    return synth_short(tmp_path_factory)


def test_synthetic_road_points_lie_at_the_road_height(synth_seq, tmp_path):
    """Cloud of exact depth + ground truth: points on the lane ahead (within 1 m of the path, 3-12 m
    ahead of some frame) lie 1.65 m below the camera that drove over them (KITTI camera height)."""
    import open3d as o3d

    from advo.pipeline.stages.export_ply import ExportConfig, main
    from advo.pipeline.data.kitti import open_sequence

    out = main(ExportConfig(data=str(synth_seq), seq="04", poses="gt", exact_depth=True, out=str(tmp_path / "c.ply"),
                            cloud=CloudConfig(stride=1, voxel_size=0.05)))
    xyz = np.asarray(o3d.io.read_point_cloud(str(out)).points)
    poses = open_sequence(synth_seq, "04").poses
    cams = poses[:, :3, 3]
    # the camera that passed closest (in x-z) to each point, and the point in that camera's frame
    d2 = ((xyz[:, None, [0, 2]] - cams[None, :, [0, 2]]) ** 2).sum(-1)
    k = d2.argmin(1)
    local = np.einsum("nji,nj->ni", poses[k, :3, :3], xyz - cams[k])  # R^T (p - c)
    lane = (np.sqrt(d2[np.arange(len(xyz)), k]) < 1.0) & (local[:, 1] > 1.0) & (k > 0) & (k < len(poses) - 1)
    # ... and seen from a frame 3-12 m before (the road right under a camera is outside every view)
    assert lane.sum() > 200
    height = local[lane, 1]
    assert abs(np.median(height) - 1.65) < 0.03
    assert np.percentile(np.abs(height - 1.65), 90) < 0.08


def test_cli_export_ply_with_a_depth_checkpoint_and_bad_input(tmp_path, capsys):
    """`advo export-ply --checkpoint` runs an (untrained, tiny) depth network on the frames used."""
    import open3d as o3d

    from advo.pipeline.cli import main as advo

    make_sequence(tmp_path / "kitti", n=3, with_depth=False)
    from _ckpts import depth_checkpoint

    ckpt = depth_checkpoint(tmp_path / "depth.pt", (64, 32))
    out = tmp_path / "out" / "cloud.ply"
    base = ["-q", "export-ply", "--data", str(tmp_path / "kitti"), "--seq", "00", "--out", str(out)]
    # an untrained net's depth scatters: keep every voxel (the flag reaches the config)
    assert advo(base + ["--checkpoint", str(ckpt), "--poses", "gt", "--device", "cpu", "--max-depth", "1000",
                        "--min-voxel-neighbors", "0"]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    cloud = o3d.io.read_point_cloud(str(out))
    assert cloud.has_colors() and len(cloud.points) > 100
    # bad input: one line on stderr, exit 2, the earlier output untouched
    before = out.read_bytes()
    assert advo(base + ["--exact-depth", "--poses", str(tmp_path / "missing.txt")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("advo: error:") and "missing.txt" in err and "\n" not in err
    assert out.read_bytes() == before


def test_occupied_neighbours_hand_worked_and_against_brute_force():
    from advo.pipeline.cloud.isolated import occupied_neighbours

    plane = np.array([(x, y, 5) for x in range(3) for y in range(3)] + [(10, 10, 10)])
    counts = dict(zip(map(tuple, plane), occupied_neighbours(plane)))
    assert counts[(1, 1, 5)] == 8 and counts[(0, 0, 5)] == 3 and counts[(0, 1, 5)] == 5 and counts[(10, 10, 10)] == 0
    rng = np.random.default_rng(0)
    idx = np.unique(rng.integers(-3, 4, (150, 3)), axis=0)
    rng.shuffle(idx)
    occupied = set(map(tuple, idx))
    brute = [sum((x + a, y + b, z + c) in occupied for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)) - 1
             for x, y, z in idx]
    np.testing.assert_array_equal(occupied_neighbours(idx), brute)
    for cap in (1, 2, 5):  # the capped count stops early but is exact below the cap
        np.testing.assert_array_equal(occupied_neighbours(idx, up_to=cap), np.minimum(brute, cap))
    assert occupied_neighbours(np.zeros((0, 3), np.int64)).shape == (0,)
    with pytest.raises(ValueError, match="distinct"):
        occupied_neighbours(np.array([[1, 2, 3], [1, 2, 3]]))


def test_morton_index_inverts_morton_keys_and_the_grid_reports_its_voxels():
    from advo.pipeline.cloud.voxel_grid import morton_index

    idx = np.random.default_rng(1).integers(0, 1 << 21, (1000, 3))
    np.testing.assert_array_equal(morton_index(morton_keys(idx)), idx)
    acc = VoxelAccumulator(0.5)
    acc.add(np.array([[0.1, 0.1, 0.1], [0.2, 0.2, 0.2], [1.1, 0.1, -0.4]]), np.zeros((3, 3), np.uint8))
    xyz, _ = acc.points()
    index = acc.voxel_index()
    # the voxel of every mean, up to the grid's constant shift
    np.testing.assert_array_equal(index - index[0], np.floor(xyz / 0.5).astype(np.int64) - np.floor(xyz[0] / 0.5).astype(np.int64))


def test_isolated_voxel_filter_removes_a_lone_point_and_keeps_the_surface():
    d, img = render(POSES[0])
    spiky = d.copy()
    spiky[40, 64] = 3.0  # one pixel far in front of the road: a voxel with no neighbour
    # within 6 m the pixels of this small camera lie closer than a voxel: the surface is a connected sheet
    base = CloudConfig(stride=1, voxel_size=0.2, max_depth=6.0, min_voxel_neighbors=0, edge_threshold=0.0)
    kept = build_cloud([img], POSES[:1], K, depths=[spiky], conf=base, progress=False)
    assert not on_surface(np.asarray(kept.cloud.points), 0.2).all()
    import dataclasses

    filtered = build_cloud([img], POSES[:1], K, depths=[spiky], conf=dataclasses.replace(base, min_voxel_neighbors=2), progress=False)
    xyz = np.asarray(filtered.cloud.points)
    assert on_surface(xyz, 0.2).all() and len(xyz) > 0.9 * len(kept.cloud.points)
    assert len(filtered.cloud.colors) == len(xyz)
    with pytest.raises(InputError, match="min_voxel_neighbors"):
        CloudConfig(min_voxel_neighbors=27).check()
    every_point = build_cloud([img], POSES[:1], K, depths=[spiky], progress=False,
                              conf=dataclasses.replace(base, voxel_size=0.0, min_voxel_neighbors=2))
    assert every_point.stats["points"] == every_point.stats["raw_points"]  # no grid: nothing to count, nothing dropped


# ------------------------------------------------------------- settings checked against the input first
def test_voxel_too_fine_for_the_reach_is_refused_by_hand_worked_bound():
    # the grid holds 2^20 voxels on each side of its first point: 1e-6 m reaches 1.05 m, the default
    # max_depth of 40 m needs 80 m (two points of the first frame), so at least 80 / 2^20 = 7.6e-05 m
    with pytest.raises(InputError, match=r"cloud.voxel_size = 1e-06 m is too fine for a cloud reaching 80 m: .* at least 7.7e-05 m"):
        CloudConfig(voxel_size=1e-6).check()
    assert CloudConfig(voxel_size=1e-4).check() and CloudConfig(voxel_size=0.0).check()  # 0: no grid, no limit
    conf = CloudConfig(voxel_size=1e-4, max_depth=10.0)
    conf.check_reach(104.0)
    with pytest.raises(InputError, match="reaching 105"):
        conf.check_reach(105.0)  # 2^20 * 1e-4 = 104.86 m


def test_build_cloud_checks_the_reach_of_the_trajectory_before_any_frame():
    d, img = render(POSES[0])

    class Unread(list):
        def __getitem__(self, i):
            raise AssertionError("a frame was read before the settings were checked")

    far = np.stack([pose(), pose(z=200.0)])
    with pytest.raises(InputError, match="too fine for a cloud reaching 202"):
        build_cloud(Unread([img] * 2), far, K, depths=Unread([d] * 2), conf=CloudConfig(stride=1, voxel_size=1e-4, max_depth=1.0),
                    progress=False)


def test_the_reach_counts_the_rays_length_at_the_image_corners():
    # fx = fy = 16 on a 64x32 image with the principal point at its centre: the corner pixel's ray is (-2, -1, 1),
    # sqrt(6) = 2.449 long, so a 1 m depth there lies 2.449 m from the camera and two such points 4.9 m apart.
    # 3e-6 m voxels reach 2^20 * 3e-6 = 3.15 m: more than the 2 m the depths alone need, less than the rays'
    wide = np.array([[16.0, 0, 32], [0, 16.0, 16], [0, 0, 1]])
    conf = CloudConfig(stride=1, voxel_size=3e-6, max_depth=1.0, min_depth=0.1, max_width=0)
    conf.check()  # up front it passes
    img, depth = np.zeros((32, 64, 3), np.uint8), np.full((32, 64), 0.5, np.float32)
    with pytest.raises(InputError, match=r"too fine for a cloud reaching 4.899 m"):
        build_cloud([img], POSES[:1], wide, depths=[depth], conf=conf, progress=False)
    coarser = build_cloud([img], POSES[:1], wide, depths=[depth], conf=CloudConfig(stride=1, voxel_size=5e-6, max_depth=1.0,
                                                                                   min_depth=0.1, max_width=0,
                                                                                   min_voxel_neighbors=0), progress=False)
    assert coarser.stats["raw_points"] > 0  # 2^20 * 5e-6 = 5.2 m holds it


@pytest.mark.parametrize("max_width, border, size, ok", [
    (1, 0.02, (320, 96), False),   # 1x1 working frame
    (12, 0.02, (320, 96), False),  # 12x4: no pixel inside the 1 px border
    (40, 0.02, (320, 96), True),   # 40x12 - 2 px = 38x10
    (0, 0.0, (4, 4), True),
    (0, 0.02, (5, 5), False),      # 5x5 - 2 px border = 3x3
])
def test_max_width_is_checked_against_the_depth_maps(max_width, border, size, ok):
    conf = CloudConfig(max_width=max_width, border=border)
    if ok:
        assert conf.check_input(size) is conf
    else:
        with pytest.raises(InputError, match=f"cloud: depth maps of {size[0]}x{size[1]} pixels"):
            conf.check_input(size)


def test_an_empty_cloud_says_it_is_empty_and_writes_a_valid_ply(tmp_path, caplog):
    import logging

    d, img = render(POSES[0])
    conf = CloudConfig(stride=1, min_depth=0.5, max_depth=0.6)  # nothing of the scene is that near
    with caplog.at_level(logging.WARNING):
        res = build_cloud([img], POSES[:1], K, depths=[d], conf=conf, progress=False)
        path = write_cloud(res, tmp_path / "cloud.ply")
    assert res.stats["points"] == 0 and res.stats["raw_points"] == 0
    lines = [r.getMessage() for r in caplog.records]
    assert any(line.startswith("the cloud is empty: no pixel of the 1 frames used has a depth in (cloud.min_depth 0.5 m, "
                               "cloud.max_depth 0.6 m]") for line in lines), lines
    assert not any("could not write" in line for line in lines)
    import open3d as o3d

    assert len(o3d.io.read_point_cloud(str(path)).points) == 0


def test_open3d_is_quiet():
    from advo.pipeline.cloud.open3d_quiet import open3d

    mod = open3d()
    assert mod.utility.get_verbosity_level() == mod.utility.VerbosityLevel.Error


def test_voxel_grid_holds_36_bytes_a_voxel_and_merges_in_place_as_one_merge():
    """uint8 colours: key 8 + float32 coordinate offsets 12 + integer colour sums 12 + count 4 bytes a voxel; merging
    in many small batches (sums in place, new voxels inserted) gives the one-merge result, colours exactly."""
    rng = np.random.default_rng(5)
    pts = rng.uniform(-2, 2, (3000, 3))
    cols = rng.integers(0, 256, (3000, 3)).astype(np.uint8)
    one, many = VoxelAccumulator(1.0, pending_limit=10 ** 6), VoxelAccumulator(1.0, pending_limit=37)
    one.add(pts, cols)
    for k in range(0, 3000, 100):
        many.add(pts[k:k + 100], cols[k:k + 100])
    (p1, c1), (p2, c2) = one.points(), many.points()
    assert len(one) == len(many) == 64  # 4 x 4 x 4 cells of 1 m over 4 m, all occupied
    assert one.nbytes == many.nbytes == 36 * 64
    np.testing.assert_allclose(p2, p1, rtol=0, atol=1e-6)  # float32 offsets summed in another order: 1e-6 of the edge
    np.testing.assert_allclose(p1, [pts[np.all(np.floor(pts) == np.floor(q), axis=1)].mean(0) for q in p1], rtol=0, atol=1e-6)
    np.testing.assert_array_equal(c2, c1)  # integer sums: no rounding order
    keys = np.floor(pts).astype(int)
    first = np.all(keys == keys[0], axis=1)
    got = np.flatnonzero(np.all(np.floor(p1).astype(int) == keys[0], axis=1))
    np.testing.assert_array_equal(c1[got[0]] * 255 * first.sum(), cols[first].sum(0).astype(float))


def test_voxel_grid_colour_sums_widen_before_they_overflow_and_float_colours_join_exactly():
    acc = VoxelAccumulator(1.0, pending_limit=1)
    acc.add([[0.5, 0.5, 0.5]], np.full((1, 3), 255, np.uint8))
    acc._sums[3][0] = np.iinfo(np.uint32).max - 100  # as if 16.8 million white points had landed here
    acc.add([[0.5, 0.5, 0.5]], np.array([[255, 0, 0]], np.uint8))
    assert acc._sums[3].dtype == np.uint64 and int(acc._sums[3][0]) == np.iinfo(np.uint32).max - 100 + 255
    mixed = VoxelAccumulator(1.0, pending_limit=1)
    mixed.add([[0.5, 0.5, 0.5]], np.array([[255, 0, 51]], np.uint8))
    mixed.add([[0.7, 0.5, 0.5]], [[0.0, 1.0, 0.4]])  # a float colour: the grid's sums move to [0, 1] units
    np.testing.assert_allclose(mixed.points()[1], [[0.5, 0.5, 0.3]], atol=1e-12)
    np.testing.assert_allclose(mixed.points()[0], [[0.6, 0.5, 0.5]], atol=1e-12)


def test_morton_step_moves_a_key_one_voxel_as_encoding_the_moved_index_does():
    from advo.pipeline.cloud.isolated import morton_step

    top = (1 << 21) - 1
    rng = np.random.default_rng(9)
    idx = np.concatenate([rng.integers(0, top + 1, (500, 3)), [[0, 0, 0], [top, top, top], [7, 8, 15], [top, 0, 5]]])
    keys = morton_keys(idx).view(np.uint64)
    for axis in range(3):
        for step in (1, -1):
            moved, inside = morton_step(keys, axis, step)
            target = idx.copy()
            target[:, axis] += step
            want_inside = (target[:, axis] >= 0) & (target[:, axis] <= top)
            np.testing.assert_array_equal(inside, want_inside)
            np.testing.assert_array_equal(moved[inside], morton_keys(target[want_inside]).view(np.uint64))
    # hand-worked: (7, 8, 15) one voxel up in x is (8, 8, 15); x = 7 -> 8 carries through three of x's bits
    moved, inside = morton_step(morton_keys(np.array([[7, 8, 15]])).view(np.uint64), 0, 1)
    assert inside[0] and moved[0] == morton_keys(np.array([[8, 8, 15]])).view(np.uint64)[0]


def test_grid_neighbours_from_morton_keys_equal_occupied_neighbours_in_chunks_and_at_the_key_edge():
    from advo.pipeline.cloud.isolated import grid_neighbours, occupied_neighbours
    from advo.pipeline.cloud.voxel_grid import morton_index

    rng = np.random.default_rng(4)
    for lo in (0, (1 << 21) - 12):  # the last corner of the 21-bit keys: no neighbour beyond it
        idx = np.unique(rng.integers(0, 12, (900, 3)) + lo, axis=0)
        keys = np.sort(morton_keys(idx))
        for cap in (None, 1, 4):
            want = occupied_neighbours(morton_index(keys), up_to=cap)
            for threads in (1, 2, 3):  # each thread its own chunks, written into its own slice
                np.testing.assert_array_equal(grid_neighbours(keys, up_to=cap, chunk=97, threads=threads), want)
            np.testing.assert_array_equal(grid_neighbours(keys, up_to=cap, threads=2), want)  # two halves
    alone = morton_keys(np.array([[5, 5, 5], [5, 5, 6], [9, 9, 9]]))
    assert (alone[0] < alone[1] < alone[2]).all()  # (5, 5, 5) < (5, 5, 6) < (9, 9, 9) in Morton order
    np.testing.assert_array_equal(grid_neighbours(alone), [1, 1, 0])  # two face neighbours, one stray


def test_means_with_a_mask_and_release_give_the_points_and_free_the_sums():
    rng = np.random.default_rng(6)
    acc = VoxelAccumulator(0.5)
    acc.add(rng.uniform(0, 3, (400, 3)), rng.integers(0, 256, (400, 3)).astype(np.uint8))
    xyz, rgb = acc.points()
    keep = rng.random(len(acc)) < 0.5
    before = acc.nbytes
    np.testing.assert_array_equal(acc.means("xyz", keep, release=True), xyz[keep])
    assert acc.nbytes == before - 12 * len(keep)  # three float32 offset sums a voxel
    np.testing.assert_array_equal(acc.means("rgb", keep, release=True), rgb[keep])
    with pytest.raises(ValueError, match="released"):
        acc.means("xyz")
    small = VoxelAccumulator(0.5)
    small.add(rng.uniform(0, 3, (400, 3)), rng.integers(0, 256, (400, 3)).astype(np.uint8))
    xyz, rgb = small.points()
    keep = rng.random(len(small)) < 0.3
    small.compress(keep)
    assert len(small) == keep.sum() and small.nbytes == 36 * keep.sum()
    np.testing.assert_array_equal(small.means("xyz"), xyz[keep])
    np.testing.assert_array_equal(small.means("rgb"), rgb[keep])
    into = np.full((len(small), 3), np.nan)
    assert small.means("rgb", out=into) is into  # written in place (an Open3D cloud's own memory)
    np.testing.assert_array_equal(into, rgb[keep])
    with pytest.raises(ValueError, match="out must be"):
        small.means("xyz", out=np.empty((len(small), 3), np.float32))
