"""cloud.png: z-buffered splats, the top view's pixel grid, the look-at camera, the written picture."""
import cv2
import numpy as np
import pytest

from advo.pipeline.cloud.picture import BACKGROUND, look_at, perspective_view, project, save_cloud_picture, splat, top_view

RED, GREEN, BLUE = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)


def test_splat_keeps_the_smallest_key_per_pixel_and_leaves_the_rest_background():
    pixels = np.array([[1, 2], [1, 2], [1, 2], [4, 0]])
    key = np.array([5.0, -1.0, 3.0, 7.0])
    rgb = np.array([RED, GREEN, BLUE, RED])
    image = splat(pixels, key, rgb, (6, 4))
    assert image.shape == (4, 6, 3)
    np.testing.assert_allclose(image[2, 1], GREEN)  # key -1 is in front of 3 and 5
    np.testing.assert_allclose(image[0, 4], RED)
    np.testing.assert_allclose(image[3, 5], BACKGROUND)  # no point and no filled neighbour


def test_splat_closes_a_hole_surrounded_by_points_but_not_the_edge_of_the_cloud():
    ring = np.array([[c, r] for r in range(3) for c in range(3) if (c, r) != (1, 1)])
    image = splat(ring, np.zeros(len(ring)), np.tile(BLUE, (len(ring), 1)), (5, 5))
    np.testing.assert_allclose(image[1, 1], BLUE)  # 8 blue neighbours: a gap between splats
    np.testing.assert_allclose(image[4, 4], BACKGROUND)  # one diagonal neighbour: outside the cloud


def test_top_view_puts_points_on_the_metric_grid_and_shows_the_highest():
    # KITTI camera frame: y points down, so y = -3 is above y = 0
    xyz = np.array([[0.5, 0.0, 9.5], [0.5, -3.0, 9.5], [9.5, 0.0, 0.5]])
    rgb = np.array([RED, GREEN, BLUE])
    image, extent = top_view(xyz, rgb, longest=10, extent=(0.0, 10.0, 0.0, 10.0))
    assert image.shape == (10, 10, 3) and extent == (0.0, 10.0, 0.0, 10.0)
    np.testing.assert_allclose(image[0, 0], GREEN)  # far (z = 9.5) is at the top; the roof hides the road
    np.testing.assert_allclose(image[9, 9], BLUE)  # x = 9.5, z = 0.5: bottom right
    wide, extent = top_view(xyz, rgb, longest=20, extent=(0.0, 10.0, 0.0, 5.0))
    assert wide.shape == (10, 20, 3) and extent == (0.0, 10.0, 0.0, 5.0)  # 0.5 m pixels both ways


def test_look_at_and_projection_match_the_pinhole_model():
    T = look_at(np.array([0.0, 0.0, -10.0]), np.zeros(3))
    np.testing.assert_allclose(T, [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 10], [0, 0, 0, 1]], atol=1e-12)
    K = np.array([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]])
    uv, z = project(np.array([[0.0, 0, 0], [1.0, 0, 0], [0.0, -2.0, 10.0]]), T, K)
    np.testing.assert_allclose(z, [10.0, 10.0, 20.0])
    np.testing.assert_allclose(uv, [[50, 40], [60, 40], [50, 30]])  # u = fx x / z + cx; up (-y) is up in the image
    # looking down from above at 45 degrees: the world's down axis stays down in the picture
    T = look_at(np.array([0.0, -10.0, -10.0]), np.zeros(3))
    uv, _ = project(np.array([[0.0, 0, 0], [0.0, 0, 5.0]]), T, K)
    np.testing.assert_allclose(uv[0], [50, 40], atol=1e-9)
    assert uv[1, 1] < 40  # farther along the road is higher in the image


def test_perspective_view_hides_points_behind_nearer_ones():
    K = np.array([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]])
    xyz = np.array([[0.0, 0, 20.0], [0.0, 0, 10.0], [0.0, 0, -5.0]])  # far red, near green, behind blue
    image = perspective_view(xyz, np.array([RED, GREEN, BLUE]), np.eye(4), K, (100, 80))
    np.testing.assert_allclose(image[40, 50], GREEN)
    assert not np.isclose(image, BLUE).all(axis=-1).any()  # behind the camera: not drawn


@pytest.mark.parametrize("points", [5000, 0])
def test_save_cloud_picture_writes_a_png(tmp_path, points):
    rng = np.random.default_rng(0)
    xyz = np.column_stack([rng.uniform(-5, 5, points), rng.uniform(0, 1.6, points), rng.uniform(0, 40, points)])
    positions = np.column_stack([np.zeros(30), np.zeros(30), np.linspace(0, 30, 30)])
    path = save_cloud_picture(tmp_path / "cloud.png", xyz, rng.uniform(0, 1, (points, 3)), positions, title="t", max_points=2000)
    image = cv2.imread(str(path))
    assert image is not None and image.shape == (700, 1600, 3)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cloud.png"]  # written atomically, no temporary left
    with pytest.raises(ValueError, match="shape"):
        save_cloud_picture(tmp_path / "bad.png", xyz[:, :2], xyz[:, :2], positions)


def test_a_cloud_sampled_by_picture_sample_first_draws_the_same_picture(tmp_path):
    from advo.pipeline.cloud.picture import picture_sample

    rng = np.random.default_rng(3)
    xyz = rng.uniform(-10, 10, (5000, 3))
    rgb = rng.uniform(0, 1, (5000, 3))
    positions = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 5.0]])
    assert picture_sample(1000, 1000) is None
    sample = picture_sample(len(xyz), 800)
    assert len(sample) == 800 and (np.diff(sample) > 0).all()
    whole = save_cloud_picture(tmp_path / "whole.png", xyz, rgb, positions, max_points=800)
    first = save_cloud_picture(tmp_path / "first.png", xyz[sample], rgb[sample], positions, max_points=800,
                               total=len(xyz))
    assert whole.read_bytes() == first.read_bytes()  # what advo run does with a cloud kept as its grid
    untold = save_cloud_picture(tmp_path / "untold.png", xyz[sample], rgb[sample], positions, max_points=800)
    assert untold.read_bytes() != whole.read_bytes()  # the title: "800 points" against "800 of 5,000 points"


def test_the_pictures_import_ahead_loads_matplotlibs_figure_in_a_thread():
    """`advo.pipeline.plots.import_ahead` (advo run, while it waits for the tracker): in a fresh interpreter the figure
    module is not loaded before and is once the returned thread is done, and the caller went on meanwhile."""
    import subprocess
    import sys

    code = ("import sys, threading\nfrom advo.pipeline.plots import import_ahead\n"
            "assert 'matplotlib.figure' not in sys.modules\nt = import_ahead()\n"
            "assert isinstance(t, threading.Thread) and t is not threading.current_thread()\n"
            "t.join()\nassert 'matplotlib.figure' in sys.modules\nprint('ok')\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr
