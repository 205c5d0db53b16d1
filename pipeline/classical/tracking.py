"""Shi-Tomasi corners tracked by pyramidal Lucas-Kanade, forward and backward (step 1 of the method).

Lucas-Kanade's cost is per tracked point (its pyramids are a small part; OpenCV's Python binding takes images, not
prebuilt pyramids), so the backward check reads only the points tracked forward, and the corner mask is laid down
by one dilation instead of a disc per existing point.
"""
from __future__ import annotations

import numpy as np

from advo.pipeline.classical.config import TrackerConfig


def to_gray(image: np.ndarray, max_width: int):
    """(H, W, 3) RGB or (H, W) grey -> (h, w) grey, shrunk (area) to at most ``max_width`` wide (0: full size)."""
    import cv2

    g = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image
    if max_width and g.shape[1] > max_width:
        g = cv2.resize(g, (max_width, round(g.shape[0] * max_width / g.shape[1])), interpolation=cv2.INTER_AREA)
    return g


def corner_mask(shape: tuple[int, int], border: int, existing: np.ndarray, radius: int) -> np.ndarray:
    """uint8 (h, w) mask of where new corners may go: 255 inside a ``border``-pixel frame, 0 within ``radius`` px
    of any ``existing`` (M, 2) point (rounded, halves to even): the filled discs `cv2.circle` draws, laid down at once
    by one dilation of the points with that disc."""
    import cv2

    h, w = shape
    mask = np.zeros((h, w), np.uint8)
    mask[border:h - border, border:w - border] = 255
    xy = np.rint(existing).astype(int).reshape(-1, 2)
    inside = (xy[:, 0] >= 0) & (xy[:, 0] < w) & (xy[:, 1] >= 0) & (xy[:, 1] < h)
    if inside.any():
        seeds = np.zeros((h, w), np.uint8)
        seeds[xy[inside, 1], xy[inside, 0]] = 1
        disc = np.zeros((2 * radius + 1, 2 * radius + 1), np.uint8)
        cv2.circle(disc, (radius, radius), radius, 1, -1)  # point-symmetric, so dilation lays it centred on each seed
        mask[cv2.dilate(seeds, disc, borderType=cv2.BORDER_CONSTANT, borderValue=0) > 0] = 0
    for x, y in xy[~inside].tolist():  # off the image: only the part of the disc that reaches in
        cv2.circle(mask, (x, y), radius, 0, -1)
    return mask


def lk_pyramid_levels(width: int, levels: int) -> int:
    """Lucas-Kanade pyramid levels for frames ``width`` px wide: ``levels`` up to 640 px, one more per doubling beyond
    (rounded), so the reach keeps its share of the width: a turn moves the image by a fixed share of it."""
    return levels + max(0, round(float(np.log2(width / 640.0)))) if width > 0 else levels


class Tracker:
    """Keeps a set of corners alive from frame to frame. ``step(gray) -> (p_prev (M, 2), p_cur (M, 2))``
    float32 pixel coordinates of the tracks that survived from the previous frame (empty at the first)."""

    def __init__(self, conf: TrackerConfig):
        self.conf = conf
        self.prev = None
        self.points = np.empty((0, 2), np.float32)

    def _detect(self, gray: np.ndarray, existing: np.ndarray) -> np.ndarray:
        import cv2

        c = self.conf
        w = gray.shape[1]
        mind = max(2.0, c.min_distance * w)
        mask = corner_mask(gray.shape, max(1, round(c.border * w)), existing, int(mind))
        found = cv2.goodFeaturesToTrack(gray, maxCorners=c.max_features, qualityLevel=c.quality, minDistance=mind,
                                        mask=mask, blockSize=7)
        return np.empty((0, 2), np.float32) if found is None else found.reshape(-1, 2).astype(np.float32)

    def _follow(self, gray: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The current points followed from the previous frame into ``gray``: (ok (M,) bool, their positions
        (M, 2)): tracked both ways within ``fb_max_error`` px and landing off the border. Only the points tracked
        forward are tracked back (Lucas-Kanade tracks each point on its own, so the others' tracks are unchanged)."""
        import cv2

        c = self.conf
        lk = dict(winSize=(c.lk_window, c.lk_window), maxLevel=lk_pyramid_levels(gray.shape[1], c.lk_levels),
                  criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
        fwd, st1, _ = cv2.calcOpticalFlowPyrLK(self.prev, gray, self.points.reshape(-1, 1, 2), None, **lk)
        fwd = fwd.reshape(-1, 2)
        ok = st1.ravel() == 1
        if ok.any():
            bwd, st2, _ = cv2.calcOpticalFlowPyrLK(gray, self.prev, fwd[ok].reshape(-1, 1, 2), None, **lk)
            ok[ok] = (st2.ravel() == 1) & (np.linalg.norm(bwd.reshape(-1, 2) - self.points[ok], axis=1) < c.fb_max_error)
        h, w = gray.shape
        b = c.border * w
        ok &= (fwd[:, 0] >= b) & (fwd[:, 0] <= w - 1 - b) & (fwd[:, 1] >= b) & (fwd[:, 1] <= h - 1 - b)
        return ok, fwd

    def step(self, gray: np.ndarray):
        c = self.conf
        empty = np.empty((0, 2), np.float32)
        if self.prev is None or len(self.points) == 0:
            p0 = p1 = empty
        else:
            ok, fwd = self._follow(gray)
            p0, p1 = self.points[ok], fwd[ok]
        keep = p1
        if len(keep) < c.min_tracks:
            keep = np.concatenate([keep, self._detect(gray, keep)])
        self.prev, self.points = gray, keep.astype(np.float32)
        return p0, p1


def tracked_pairs(images, K: np.ndarray, conf: TrackerConfig, progress: bool = False, desc: str = "tracking"):
    """N frames (H, W, 3) RGB or (H, W) grey of one camera and their intrinsics K (3, 3) -> for each pair
    (i-1, i), i >= 1: (i, p0, p1, Kt, small, full): its tracks (M, 2) px in the tracked images, the intrinsics at
    their size, that size and the frames' own (W, H). One tracker over all frames (a progress bar if ``progress``)."""
    from tqdm import tqdm

    from advo.depth.rig import scale_intrinsics

    tracker = Tracker(conf)
    Kt = small = full = None
    for i in tqdm(range(len(images)), desc=desc, unit="frame", disable=None if progress else True):
        image = np.asarray(images[i])
        gray = to_gray(image, conf.max_width)
        if Kt is None:
            full, small = (image.shape[1], image.shape[0]), (gray.shape[1], gray.shape[0])
            Kt = scale_intrinsics(K, full, small)
        p0, p1 = tracker.step(gray)
        if i > 0:
            yield i, p0, p1, Kt, small, full
