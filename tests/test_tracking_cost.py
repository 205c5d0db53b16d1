"""The tracker's cheaper forms give the same tracks as the plain ones (`advo.pipeline.classical.tracking`)."""
import cv2
import numpy as np
import pytest

from advo.pipeline.classical.config import TrackerConfig
from advo.pipeline.classical.tracking import Tracker, corner_mask


def _circles(shape, border, points, radius):
    """The mask as one cv2.circle per point draws it (the form corner_mask replaces)."""
    h, w = shape
    mask = np.zeros((h, w), np.uint8)
    mask[border:h - border, border:w - border] = 255
    for x, y in np.rint(points).astype(int).tolist():
        cv2.circle(mask, (x, y), radius, 0, -1)
    return mask


def test_corner_mask_is_the_union_of_cv2_circles_including_points_off_the_image():
    rng = np.random.default_rng(3)
    for radius in (2, 6, 11):
        pts = np.c_[rng.uniform(-15, 140, 80), rng.uniform(-15, 80, 80)].astype(np.float32)
        pts[0] = (10.5, 20.5)  # a half: rounded to even, as np.rint does
        got = corner_mask((64, 128), 2, pts, radius)
        assert np.array_equal(got, _circles((64, 128), 2, pts, radius))
        assert got[20, 10] == 0 and got.dtype == np.uint8


def test_corner_mask_without_points_is_the_border_frame():
    got = corner_mask((8, 10), 2, np.empty((0, 2), np.float32), 3)
    assert got.sum() == 255 * 4 * 6 and got[2, 2] == 255 and got[1, 2] == 0


def _textured(seed, shift):
    rng = np.random.default_rng(seed)
    base = cv2.GaussianBlur((rng.random((64, 128)) * 255).astype(np.uint8), (5, 5), 1.5)
    return np.roll(base, shift, axis=1)


def test_follow_checks_back_only_the_forward_tracks_and_keeps_the_plain_result():
    conf = TrackerConfig(fb_max_error=0.5)
    a, b = _textured(0, 0), _textured(0, 3)
    b[:, 60:] = _textured(1, 0)[:, 60:]  # half the image changes: some tracks fail either way
    t = Tracker(conf)
    t.step(a)
    ok, fwd = t._follow(b)
    lk = dict(winSize=(conf.lk_window, conf.lk_window), maxLevel=conf.lk_levels,
              criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
    f, s1, _ = cv2.calcOpticalFlowPyrLK(a, b, t.points.reshape(-1, 1, 2), None, **lk)
    r, s2, _ = cv2.calcOpticalFlowPyrLK(b, a, f, None, **lk)
    f, r = f.reshape(-1, 2), r.reshape(-1, 2)
    plain = (s1.ravel() == 1) & (s2.ravel() == 1) & (np.linalg.norm(r - t.points, axis=1) < conf.fb_max_error)
    bd = conf.border * 128
    plain &= (f[:, 0] >= bd) & (f[:, 0] <= 127 - bd) & (f[:, 1] >= bd) & (f[:, 1] <= 63 - bd)
    assert np.array_equal(ok, plain) and np.array_equal(fwd, f)
    assert 0 < ok.sum() < len(ok)  # the case has tracks that pass and tracks that fail
    assert abs(np.median(fwd[ok, 0] - t.points[ok, 0]) - 3) < 0.05  # the left half moved 3 px right


class _Worker:
    def __init__(self, running):
        self.running = running


class _Net:
    input_size = (64, 32)

    def __init__(self):
        self.seen = []

    def predict(self, images):
        import torch

        self.seen.append(torch.get_num_threads())
        return images * 2


def test_shared_cores_gives_the_net_one_thread_fewer_while_the_tracker_runs_and_restores():
    import torch

    from advo.pipeline.classical.background import SharedCores

    found = torch.get_num_threads()
    net, worker = _Net(), _Worker(True)
    shared = SharedCores(net, worker, cores=3)
    assert shared.input_size == (64, 32)  # attributes read through
    assert shared.predict(torch.ones(1)).item() == 2
    worker.running = False
    shared.predict(torch.ones(1))
    assert net.seen == [2, 3]
    shared.restore()
    assert torch.get_num_threads() == found
    assert SharedCores(net, _Worker(True), cores=1).threads() == 1 and SharedCores(net, None, cores=2).threads() == 2


def _pan(seed: int, n: int):
    """n frames (64, 128) of a sideways pan over a blurred noise texture, 8 px a frame, and their intrinsics K."""
    rng = np.random.default_rng(seed)
    world = cv2.GaussianBlur((rng.random((96, 400)) * 255).astype(np.uint8), (5, 5), 1.2)
    frames = [np.ascontiguousarray(world[16:80, 8 * k:8 * k + 128]) for k in range(n)]
    return frames, np.array([[100.0, 0, 64], [0, 100.0, 32], [0, 0, 1]])


def test_background_steps_with_one_opencv_thread_equal_the_inline_steps_and_the_count_comes_back():
    from advo.pipeline.classical import odometry
    from advo.pipeline.classical.background import BackgroundSteps, opencv_threads
    from advo.pipeline.classical.config import ClassicalVOConfig

    frames, K = _pan(seed=2, n=6)
    conf = ClassicalVOConfig()
    inline = odometry.estimate_steps(frames, K, conf, progress=False)
    found = cv2.getNumThreads()
    with opencv_threads():
        worker = BackgroundSteps(frames, K, conf)
        steps = worker.steps()
    assert cv2.getNumThreads() == found
    assert len(steps) == 5 and [s.status for s in steps] == [s.status for s in inline]
    assert all(np.array_equal(a.R, b.R) and np.array_equal(a.t, b.t) for a, b in zip(steps, inline))
    assert any(s.status == "ok" for s in steps)  # the case tracks something


def test_a_widened_worker_tracks_on_more_opencv_threads_from_its_next_frame_with_the_same_steps():
    """`BackgroundSteps.widen` (the run's depth stage is done): the worker takes the threads between two frames, the
    steps are the one-thread ones to the bit, and the caller's count comes back afterwards."""
    import threading

    from advo.pipeline.classical import odometry
    from advo.pipeline.classical.background import BackgroundSteps, opencv_threads
    from advo.pipeline.classical.config import ClassicalVOConfig

    frames, K = _pan(seed=3, n=8)
    conf = ClassicalVOConfig()
    inline = odometry.estimate_steps(frames, K, conf, progress=False)
    widened, seen = threading.Event(), []

    def estimate(frames, K, conf, progress=False):  # the tracker's own steps, the thread count noted at each
        for k, step in enumerate(odometry.iter_steps(frames, K, conf, progress=progress)):
            seen.append(cv2.getNumThreads())
            if k == 2:
                widened.wait(10)
            yield step

    found = cv2.getNumThreads()
    with opencv_threads():
        worker = BackgroundSteps(frames, K, conf, estimate=estimate)
        worker.widen(2)
        widened.set()
        steps = worker.steps()
    assert cv2.getNumThreads() == found
    assert seen[0] == 1 and seen[-1] == 2  # one thread beside the net, two once widened
    assert all(np.array_equal(a.R, b.R) and np.array_equal(a.t, b.t) for a, b in zip(steps, inline))


def test_pyramid_levels_grow_with_the_width_beyond_640_px():
    from advo.pipeline.classical.tracking import lk_pyramid_levels

    # log2(W / 640) rounded: 1241 -> 0.955 -> one more; 900 -> 0.49 -> none; 1920 -> 1.58 -> two more
    assert [lk_pyramid_levels(w, 3) for w in (96, 640, 900, 1241, 1920, 2560)] == [3, 3, 3, 4, 5, 5]
    assert lk_pyramid_levels(1241, 2) == 3


def test_the_default_tracker_follows_the_sharpest_kitti_turn_at_full_size(monkeypatch):
    """KITTI's sharpest turn (4.8 deg in one frame, 00 at 3685) moves a 1241-px image by about 60 px: the default
    window with the levels for that width follows it; the same window with 640 px's levels does not."""
    import advo.pipeline.classical.tracking as tracking

    rng = np.random.default_rng(0)
    texture = cv2.GaussianBlur((rng.random((376, 1400)) * 255).astype(np.uint8), (9, 9), 3)
    a, b = texture[:, 100:1341], np.roll(texture, 60, axis=1)[:, 100:1341]

    def followed() -> float:
        t = Tracker(TrackerConfig())
        t.step(a)
        p0, p1 = t.step(b)
        return float(np.mean(np.abs(p1[:, 0] - p0[:, 0] - 60) < 0.5)) if len(p0) else 0.0

    assert followed() > 0.8
    monkeypatch.setattr(tracking, "lk_pyramid_levels", lambda width, levels: levels)
    assert followed() < 0.3


def test_read_ahead_keeps_order_stays_bounded_raises_in_place_and_stops_when_closed():
    import threading
    import time

    from advo.pipeline.classical.read_ahead import read_ahead

    made = []

    def items(n, fail_at=None):
        for k in range(n):
            if k == fail_at:
                raise ValueError(f"item {k}")
            made.append(k)
            yield k

    assert list(read_ahead(items(10), 2)) == list(range(10))
    made.clear()
    reader = read_ahead(items(100), 3)
    assert next(reader) == 0
    time.sleep(0.2)  # the thread runs ahead, but no further than its bound
    assert len(made) <= 1 + 3 + 1  # the one taken, three waiting, one being put
    reader.close()  # the thread stops and is waited for
    assert not any(t.name == "read-ahead" for t in threading.enumerate())
    got = []
    with pytest.raises(ValueError, match="item 4"):
        for k in read_ahead(items(10, fail_at=4), 2):
            got.append(k)
    assert got == [0, 1, 2, 3]  # the items before the failure all arrive first


def test_a_widened_worker_reads_its_tracks_ahead_in_a_thread_with_the_same_steps(monkeypatch):
    """Widened before its first frame, the worker's default steps (`odometry.iter_steps`) have their frames tracked in a
    read-ahead thread from the first pair on: the steps are the inline ones to the bit."""
    from advo.pipeline.classical import odometry
    from advo.pipeline.classical.background import BackgroundSteps, opencv_threads
    from advo.pipeline.classical.config import ClassicalVOConfig

    frames, K = _pan(seed=4, n=8)
    conf = ClassicalVOConfig()
    inline = odometry.estimate_steps(frames, K, conf, progress=False)
    ahead = []

    def spy(items, n, name="read-ahead"):
        ahead.append(name)
        return read_ahead(items, n, name)

    from advo.pipeline.classical.read_ahead import read_ahead

    monkeypatch.setattr(odometry, "read_ahead", spy)
    with opencv_threads():
        worker = BackgroundSteps(_Slow(frames), K, conf)
        worker.widen(2)
        steps = worker.steps()
    assert ahead == ["advo-tracks"]
    assert len(steps) == len(inline) and all(np.array_equal(a.R, b.R) and np.array_equal(a.t, b.t)
                                            for a, b in zip(steps, inline))


class _Slow:
    """Frames read slowly at first, so a widening made after the worker started lands before its second pair."""

    def __init__(self, frames):
        self.frames = frames

    def __len__(self):
        return len(self.frames)

    def __getitem__(self, i):
        if i < 2:
            import time

            time.sleep(0.2)
        return self.frames[i]
