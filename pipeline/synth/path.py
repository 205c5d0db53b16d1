"""The road under the drive: the camera path resampled every metre, smoothed and extended at both ends.

Everything in the world is laid out in the path's coordinates: ``s`` (metres along the path) and
``l`` (metres to the right of it, horizontal). `RoadPath.in_band` answers "does this point lie on the
road (or within a lateral band) of some part of the drive?" (optionally: of the parts within a range
of ``s``, crossing or parallel, with the point inside a car's volume there), which keeps every pass
of a looping drive clear: KITTI drives cross and re-drive their own streets.

Road height: the camera height (`CAMERA_HEIGHT`, or a scene family's) below the camera (on a grade too), except
where that cannot hold for one static road: at least that far below every camera over a sample,
shared by passes that meet (nearest partner within `MERGE` m), at most `MAX_GRADE` steep; all of
which only ever lowers the road, so a camera is sometimes higher above it (`RoadPath.height_gap`,
e.g. where a KITTI ground truth climbs steeply with a level camera).

World axes are KITTI's: y points down, so the road at a sample is ``camera position + camera height``
in y, and "up" is -y.
"""
from __future__ import annotations

import numpy as np

from advo.pipeline.synth.trajectory import CAMERA_HEIGHT

STEP = 1.0  # metres between samples
EXTEND = 160.0  # straight road beyond both ends of the drive (what the first/last frame sees)
SMOOTH = 2.0  # metres, Gaussian smoothing of the centreline (x and z)
MERGE, MERGE_GAP = 3.0, 30.0  # passes this close (corridors overlap; MERGE_GAP m apart along the path) share one road height
# Scenes are local in time (see `World.active`): parts of the drive further apart than PASS_WINDOW
# metres along the path never share a scene, so they need not agree (KITTI heights drift between visits).
BUCKET, REACH_T = 200.0, 400.0  # a scene holds the path within REACH_T of its BUCKET-long stretch
PASS_WINDOW = BUCKET + REACH_T + 40.0  # + a chunk: the furthest apart two visible samples can be
SAME_SCENE = REACH_T - 40.0  # samples closer than this along the path are always in one scene
MAX_GRADE = 0.15  # steepest road; real KITTI drives stay below 0.13 except the artefact of 08's start
# Road height bias: later samples lie lower, by up to 1 cm at the end, so where two parts of the
# drive overlap (turn corners, re-driven streets) the earlier road surface is always strictly on top.
BIAS_M = 0.01


def _gauss(x: np.ndarray, sigma: float) -> np.ndarray:
    r = max(1, int(3 * sigma))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    k /= k.sum()
    pad = np.pad(x, [(r, r)] + [(0, 0)] * (x.ndim - 1), mode="edge")
    if x.ndim == 1:
        return np.convolve(pad, k, mode="valid")
    return np.stack([np.convolve(pad[:, j], k, mode="valid") for j in range(x.shape[1])], axis=1)


class RoadPath:
    """Samples ``k = 0..M-1`` at arc length ``s[k]`` (the first frame at s = 0; negative before it).

    Arrays: ``s`` (M,), ``p`` (M,3) road centre points (world, on the road surface), ``t`` (M,3)
    horizontal unit tangents, ``r`` (M,3) horizontal unit right vectors, ``kappa`` (M,) signed
    curvature (1/m, positive = turning right), ``frame_s`` (N,) arc length of every source frame.
    ``camera_height``: metres of the camera over the road (the road lies that far below it).
    """

    def __init__(self, poses: np.ndarray, camera_height: float = CAMERA_HEIGHT):
        if poses.ndim != 3 or poses.shape[1:] != (4, 4) or len(poses) < 1:
            raise ValueError(f"poses must be (N,4,4), got {poses.shape}")
        cam = poses[:, :3, 3]
        step = np.linalg.norm(np.diff(cam[:, [0, 2]], axis=0), axis=1)
        frame_s = np.concatenate([[0.0], np.cumsum(step)])
        self.frame_s = frame_s
        moving = np.concatenate([[True], np.diff(frame_s) > 1e-6])
        fs, fp = frame_s[moving], cam[moving]
        total = fs[-1]
        fwd0 = _horizontal(poses[0, :3, 2])
        fwd1 = _horizontal(poses[-1, :3, 2])
        if len(fs) >= 2:  # directions of travel at the ends, from the path itself where it moves
            fwd0 = _horizontal(fp[min(len(fp) - 1, np.searchsorted(fs, 3.0))] - fp[0], fwd0)
            fwd1 = _horizontal(fp[-1] - fp[max(0, np.searchsorted(fs, total - 3.0) - 1)], fwd1)
        s = np.arange(-EXTEND, total + EXTEND + STEP, STEP)
        p = np.empty((len(s), 3))
        inside = (s >= 0) & (s <= total)
        for j in range(3):
            p[inside, j] = np.interp(s[inside], fs, fp[:, j]) if len(fs) >= 2 else fp[0, j]
        before, after = s < 0, s > total
        p[before] = fp[0] + s[before, None] * fwd0
        p[after] = fp[-1] + (s[after, None] - total) * fwd1
        self.camera_height = float(camera_height)
        road_y = p[:, 1] + camera_height
        p = _gauss(p, SMOOTH / STEP)
        # Height: at least camera_height below every camera over the sample (stops where the ground
        # truth drifts vertically), one height per place where passes meet (KITTI's ground truth
        # differs by up to 7 m between visits of one street), at most MAX_GRADE steep (08 starts with
        # a 15 m "climb" in 30 m with a level camera, a GPS altitude artefact). All of it only ever
        # lowers the road, so a camera is never less than camera_height above it, sometimes more.
        # where a camera would ride less than camera_height over the road between two samples (several heights at
        # one place), both samples are lowered by that much; on a grade the road stays exactly that far below
        # (lowering to a neighbouring sample's camera would sink it by grade x STEP, a few cm on a hill)
        after_k = np.clip(np.searchsorted(s, frame_s, side="right"), 1, len(s) - 1)
        short = np.maximum(cam[:, 1] + camera_height - np.interp(frame_s, s, road_y), 0.0)
        lower = np.zeros(len(s))
        np.maximum.at(lower, after_k - 1, short)
        np.maximum.at(lower, after_k, short)
        p[:, 1] = _reconciled(road_y + lower, p[:, [0, 2]], s)
        self.height_gap = np.interp(frame_s, s, p[:, 1]) - cam[:, 1]  # (N,) camera height above the road at each frame
        p[:, 1] += BIAS_M * (s - s[0]) / max(s[-1] - s[0], 1e-9)
        t = np.gradient(p, axis=0)
        t[:, 1] = 0.0
        t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-9)
        heading = np.unwrap(np.arctan2(t[:, 0], t[:, 2]))
        self.s, self.p, self.t = s, p, t
        self.r = np.stack([t[:, 2], np.zeros(len(s)), -t[:, 0]], axis=1)
        self.kappa = _gauss(np.gradient(heading) / STEP, 1.5)

    def __len__(self) -> int:
        return len(self.s)

    def index(self, s: float) -> int:
        return int(np.clip(round((s - self.s[0]) / STEP), 0, len(self.s) - 1))

    def at(self, k: np.ndarray, l: np.ndarray, up: np.ndarray | float = 0.0) -> np.ndarray:
        """World points ``l`` metres right of samples ``k`` and ``up`` metres above the road."""
        k = np.asarray(k)
        l = np.asarray(l, dtype=np.float64)
        pt = self.p[k] + l[..., None] * self.r[k]
        pt[..., 1] -= up
        return pt

    def in_band(self, points: np.ndarray, left: float, right: float, margin: float = 0.0,
                s_own=None, ds_range: tuple[float, float] | None = None, dirs=None, mode: str = "all",
                max_cos: float = 0.87, above_road: bool = False) -> np.ndarray:
        """(Q,) bool: point lies laterally within ``[-left - margin, right + margin]`` of a sample (and
        within half a step of it along the path). Optional filters on which samples count:

        - ``s_own`` ((Q,) or scalar arc length of each point's own sample) with ``ds_range=(lo, hi)``:
          only samples with ``lo < |s - s_own| <= hi``;
        - ``dirs`` ((Q,3) or (3,) horizontal unit vectors) with ``mode``: "crossing" = samples at least
          ~30 degrees off (|cos| < max_cos: turn corners, crossing streets), "parallel" = the others;
        - ``above_road``: only where the point lies above that sample's road (by > 5 cm) and below
          its camera + 2 m, i.e. inside the volume a car there occupies.
        """
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        out = np.zeros(len(points), dtype=bool)
        if not len(points):
            return out
        reach = max(left, right) + margin + STEP
        lo, hi = points[:, [0, 2]].min(axis=0) - reach, points[:, [0, 2]].max(axis=0) + reach
        pxz = self.p[:, [0, 2]]
        keep = ((pxz >= lo) & (pxz <= hi)).all(axis=1)
        if s_own is not None and ds_range is not None:
            so = np.broadcast_to(np.asarray(s_own, dtype=np.float64), (len(points),))
            keep &= (self.s > so.min() - ds_range[1]) & (self.s < so.max() + ds_range[1])
        cand = np.flatnonzero(keep)
        if not len(cand):
            return out
        if s_own is not None:
            s_own = np.broadcast_to(np.asarray(s_own, dtype=np.float64), (len(points),))
        if dirs is not None:
            dirs = np.broadcast_to(np.asarray(dirs, dtype=np.float64), points.shape)
        for a in range(0, len(points), 512):  # bounded (512 x candidates) pairwise blocks
            b = slice(a, a + 512)
            q = points[b, None, [0, 2]] - pxz[None, cand]
            along = q[..., 0] * self.t[cand, 0] + q[..., 1] * self.t[cand, 2]
            lat = q[..., 0] * self.r[cand, 0] + q[..., 1] * self.r[cand, 2]
            hit = (np.abs(along) <= 0.5 * STEP) & (lat >= -left - margin) & (lat <= right + margin)
            if s_own is not None and ds_range is not None:
                ds = np.abs(self.s[cand][None, :] - s_own[b, None])
                hit &= (ds > ds_range[0]) & (ds <= ds_range[1])
            if dirs is not None and mode != "all":
                c = np.abs(dirs[b] @ self.t[cand].T)
                hit &= (c < max_cos) if mode == "crossing" else (c >= max_cos)
            if above_road:
                dy = self.p[cand, 1][None, :] - points[b, 1, None]  # > 0: the point is above the road
                hit &= (dy > 0.05) & (dy < self.camera_height + 2.0)
            out[b] = hit.any(axis=1)
        return out

    def revisits(self, k0: int, k1: int, reach: float, gap: float = 60.0, min_cos: float = 0.87) -> np.ndarray:
        """(k1-k0,) bool: sample k re-drives a street driven shortly before: some sample ``gap`` to
        `SAME_SCENE` metres earlier (so always in the same scene) lies within ``reach`` metres and runs
        parallel or antiparallel to it."""
        ks = np.arange(k0, k1)
        pxz = self.p[:, [0, 2]]
        q = pxz[ks]
        lo, hi = q.min(axis=0) - reach, q.max(axis=0) + reach
        cand = np.flatnonzero(((pxz >= lo) & (pxz <= hi)).all(axis=1) & (self.s < self.s[k1 - 1] - gap))
        out = np.zeros(len(ks), dtype=bool)
        if not len(cand):
            return out
        d2 = ((q[:, None, :] - pxz[None, cand]) ** 2).sum(-1)
        par = np.abs(self.t[ks] @ self.t[cand].T) >= min_cos
        ds = self.s[ks][:, None] - self.s[cand][None, :]
        early = (ds > gap) & (ds <= SAME_SCENE)
        return ((d2 <= reach * reach) & par & early).any(axis=1)

    def nearest(self, xz: np.ndarray, subset: np.ndarray | None = None) -> np.ndarray:
        """(Q,) index of the horizontally nearest sample (of ``subset``, if given) to each (x, z)."""
        xz = np.asarray(xz, dtype=np.float64).reshape(-1, 2)
        idx = np.arange(len(self.s)) if subset is None else np.asarray(subset)
        pxz = self.p[idx][:, [0, 2]]
        out = np.empty(len(xz), dtype=np.int64)
        for a in range(0, len(xz), 256):
            d = ((xz[a:a + 256, None, :] - pxz[None]) ** 2).sum(-1)
            out[a:a + 256] = idx[d.argmin(axis=1)]
        return out

    def window(self, s: float) -> tuple[float, float]:
        """Arc-length range of the scene of a camera at arc length ``s`` (see `World.active`)."""
        b = np.floor(s / BUCKET)
        return float(b * BUCKET - REACH_T), float((b + 1) * BUCKET + REACH_T)


def _reconciled(y: np.ndarray, xz: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Road heights where a sample and its nearest sample of another pass within `MERGE` metres share
    the lower height (larger y), within `MAX_GRADE`. Two rounds, nearest partner only: taking the
    lowest of several neighbours on a slope would ratchet the road down round after round."""
    partner = np.full(len(xz), -1, dtype=np.int64)
    for a in range(0, len(xz), 256):  # the nearest sample in space that is far along the path
        d2 = ((xz[a:a + 256, None, :] - xz[None]) ** 2).sum(-1)
        ds = np.abs(s[a:a + 256, None] - s[None])
        d2 = np.where((ds > MERGE_GAP) & (ds <= PASS_WINDOW), d2, np.inf)
        j = d2.argmin(axis=1)
        ok = d2[np.arange(len(j)), j] <= MERGE * MERGE
        partner[a:a + 256] = np.where(ok, j, -1)
    has = np.flatnonzero(partner >= 0)
    y = _grade_limited(y, MAX_GRADE * STEP)
    for _ in range(2):
        merged = y.copy()
        merged[has] = np.maximum(y[has], y[partner[has]])
        y = _grade_limited(merged, MAX_GRADE * STEP)
    return y


def _grade_limited(y: np.ndarray, step: float) -> np.ndarray:
    """The lowest-lying road (largest y, y down) >= ``y`` whose height changes by at most ``step`` per sample."""
    y = y.copy()
    for k in range(1, len(y)):
        y[k] = max(y[k], y[k - 1] - step)
    for k in range(len(y) - 2, -1, -1):
        y[k] = max(y[k], y[k + 1] - step)
    return y


def _horizontal(v: np.ndarray, fallback: np.ndarray | None = None) -> np.ndarray:
    v = np.array([v[0], 0.0, v[2]], dtype=np.float64)
    n = np.linalg.norm(v)
    if n < 1e-6:
        return fallback if fallback is not None else np.array([0.0, 0.0, 1.0])
    return v / n
