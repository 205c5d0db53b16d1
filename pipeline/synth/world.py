"""The street world, laid out along the drive and built in chunks.

Layout (per sequence, from the seed): one street cross-section (lanes of 3.0-3.6 m, the car in the
right-most lane, 0-1 lanes to its right, 1-3 to its left, parking lanes, curbs of 11-15 cm,
sidewalks of 1.8-4 m), then along both sides lots of 8-28 m: building blocks (a front and a second
row, 2-7 floors, set back 0.3-4 m behind the sidewalk, eight seeded facade styles with tints) and
gaps; ``streets="narrow"`` (`STREETS`) builds old-town streets instead: one lane each way, no parking
lanes, sidewalks of 1.8-2.2 m and fronts 0.3-0.8 m behind them, so a turn faces the corner's facade
from a few metres, as KITTI 08's first turn does; parked cars in the parking lanes; trees and street lights on the sidewalks; a ground height
field everywhere around. Object descriptors for the whole drive are drawn once (numbers only); the
triangles are built per chunk on demand.

Scenes are local in time (`World.active`): a frame sees the chunks of its stretch of the drive
(`advo.pipeline.synth.path.window`, some hundreds of metres either way), within `VIEW` metres. KITTI's
ground-truth heights drift by metres between two visits of one street, so one static world could
not put the road 1.65 m under both; a street re-driven much later is built anew for that visit.
Within a window the world is one and the same (a loop of a few hundred metres comes back to the
same buildings), and it depends on position only: the same place looks the same from every frame.

Clearance (`World._clear`), against every pass that can share a scene with an object:
- nothing but road within `HARD` metres of any pass: the car never drives through anything (road
  pieces of another street at another height are cut out of a car's volume, see `_road`);
- a street that crosses (or the corner of a turn) keeps its road clear of curbs, cars, trees and
  poles, and its road and sidewalks clear of buildings: samples at least ~30 degrees off an object's
  own direction count with their full cross-section;
- a later pass along a street driven shortly before (parallel or antiparallel within
  `REVISIT_REACH`, always in the same scene) adds no second street: it drives through the first one;
  passes that only sometimes share a scene keep off each other's roads;
- where the drive turns tightly, the inner road edge is pulled in so the road strip never folds.

Chunks: path chunks of `CHUNK` samples (road, curbs, sidewalks and the objects anchored there) and
ground tiles of `TILE` metres per scene window; memory stays bounded however long the drive (LRU).
"""
from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from advo.pipeline.synth.mesh import KIND_ROAD, Mesh, MeshBuilder, icosphere, planar_uv
from advo.pipeline.synth.path import BUCKET, MERGE_GAP, PASS_WINDOW, SAME_SCENE, RoadPath
from advo.pipeline.synth.textures import TextureSet

CHUNK = 32  # path samples (metres) per chunk
ROAD_STRIPS = 1  # lateral pieces of the road surface (more did not speed up Embree here)
TILE = 64.0  # metres per ground tile side
TILE_CELLS = 16  # height-field cells per tile side
VIEW = 150.0  # metres: chunks and tiles closer than this are in the scene
CELL = 16.0  # metres: the scene is chosen per cell of this grid (see World.active)
GROUND_REACH = 170.0  # ground tiles exist this far from the path
GROUND_DROP = 0.25  # metres: ground lies below the road, so the road is always on top
HARD = 1.3  # metres each side of every pass where nothing but road may be (car half-width 0.9 + 0.4)
REVISIT_REACH = 8.0  # metres: a later pass this close to, and parallel with, an earlier one re-drives its street
FLOOR = 10.24 / 3  # facade texture floor height (3 floors per 10.24 m texture)


@dataclass(frozen=True)
class Street:
    lane_w: float
    n_left: int
    n_right: int
    park_left: bool
    park_right: bool
    walk_left: float
    walk_right: float
    curb_h: float

    @property
    def drive_left(self) -> float:
        return self.lane_w * (0.5 + self.n_left)

    @property
    def drive_right(self) -> float:
        return self.lane_w * (0.5 + self.n_right)

    @property
    def left(self) -> float:
        return self.drive_left + 2.3 * self.park_left

    @property
    def right(self) -> float:
        return self.drive_right + 2.3 * self.park_right

    def lines(self) -> tuple:
        """Lane markings: (lateral offset l, width, dashed) in metres."""
        out = [(-self.drive_left, 0.14, False), (self.drive_right, 0.14, False)]
        out += [(self.lane_w * (0.5 + j), 0.12, True) for j in range(self.n_right)]
        out += [(-self.lane_w * (0.5 + j), 0.12, True) for j in range(self.n_left)]
        return tuple(sorted(out))


STREETS = ("drawn", "narrow")  # World's street profiles: the drawn cross-section, or old-town streets
NARROW_SETBACK = (0.3, 0.8)  # metres: where "narrow" puts the building fronts behind the sidewalk


def narrow_street(street: Street, rng: np.random.Generator) -> Street:
    """``street`` as an old-town street: its lane width and curb, one lane each way, no parking lanes,
    sidewalks of 1.8-2.2 m. With fronts `NARROW_SETBACK` behind them the facades stand 3.6-4.8 m right
    of the car's lane centre (6.6-8.4 m left), so in a left turn of 6-12 m radius the camera faces the
    corner's facade at 7-12 m (the chord to the outer facade, sqrt(2 r d + d^2))."""
    return Street(lane_w=street.lane_w, n_left=1, n_right=0, park_left=False, park_right=False,
                  walk_left=float(rng.uniform(1.8, 2.2)), walk_right=float(rng.uniform(1.8, 2.2)),
                  curb_h=street.curb_h)


def draw_street(rng: np.random.Generator) -> Street:
    return Street(
        lane_w=float(rng.uniform(3.0, 3.6)),
        n_left=int(rng.choice([1, 2, 3], p=[0.6, 0.28, 0.12])),
        n_right=int(rng.choice([0, 1], p=[0.75, 0.25])),
        park_left=bool(rng.random() < 0.5),
        park_right=bool(rng.random() < 0.7),
        walk_left=float(rng.uniform(1.8, 4.0)),
        walk_right=float(rng.uniform(1.8, 4.0)),
        curb_h=float(rng.uniform(0.11, 0.15)),
    )


_ICO = icosphere(1)
_ICO_VERTS, _ICO_FACES = np.unique(_ICO.reshape(-1, 3).round(9), axis=0, return_inverse=True)
_ICO_FACES = _ICO_FACES.reshape(-1, 3)

CAR_COLOURS = [(0.75, 0.76, 0.78), (0.12, 0.12, 0.13), (0.9, 0.9, 0.88), (0.55, 0.08, 0.07), (0.1, 0.18, 0.45),
               (0.35, 0.36, 0.38), (0.2, 0.32, 0.22), (0.6, 0.55, 0.45), (0.85, 0.7, 0.15)]


class World:
    """The world along ``path`` for ``seed_seq`` (e.g. ``[seed, seq]``), textured by ``textures``, with
    the street profile ``streets`` (`STREETS`)."""

    def __init__(self, path: RoadPath, seed_seq: list[int], textures: TextureSet, cache_size: int = 96,
                 streets: str = "drawn"):
        if streets not in STREETS:
            raise ValueError(f"streets must be one of {', '.join(STREETS)}, got {streets!r}")
        self.path = path
        self.tx = textures
        self.seed = list(seed_seq)
        self.streets = streets
        rng = np.random.default_rng(self.seed + [11])
        self.street = draw_street(rng)
        if streets == "narrow":  # drawn after the default profile, so its lane width and curb are the seed's
            self.street = narrow_street(self.street, rng)
        self.n_chunks = int(math.ceil((len(path) - 1) / CHUNK))
        self._lots = {c: [] for c in range(self.n_chunks)}
        self._cars = {c: [] for c in range(self.n_chunks)}
        self._trees = {c: [] for c in range(self.n_chunks)}
        self._poles = {c: [] for c in range(self.n_chunks)}
        for side in (-1, 1):
            self._draw_side(np.random.default_rng(self.seed + [12, side + 1]), side)
        self._clamp_road()
        self._tiles: dict = {}
        self._rev_k0, self._rev = 0, np.zeros(0, dtype=bool)
        self._cache: OrderedDict = OrderedDict()
        self._cache_size = cache_size
        self._chunk_box = {}

    # ------------------------------------------------------------------------------- descriptors
    def _chunk_of(self, k: int) -> int:
        return min(max(k // CHUNK, 0), self.n_chunks - 1)

    def _draw_side(self, rng: np.random.Generator, side: int) -> None:
        st, M = self.street, len(self.path)
        walk = st.walk_right if side > 0 else st.walk_left
        park = st.park_right if side > 0 else st.park_left
        setback = NARROW_SETBACK if self.streets == "narrow" else (0.3, 4.0)
        density = rng.uniform(0.65, 0.95)  # share of lots with a building
        k = int(rng.integers(0, 10))
        while k < M - 2:
            if rng.random() < density:
                width = int(rng.uniform(8, 28))
                lot = dict(ka=k, kb=min(k + width, M - 1), side=side,
                           setback=float(rng.uniform(*setback)), depth=float(rng.uniform(8, 16)),
                           floors=int(rng.integers(2, 8)), parapet=float(rng.uniform(0.2, 1.0)),
                           style=int(rng.integers(len(self.tx.facade_ids))), tint=rng.uniform(0.9, 1.1, 3),
                           u0=float(rng.uniform(0, 100)), back=None)
                if rng.random() < 0.6:  # a second row behind, usually taller
                    lot["back"] = dict(gap=float(rng.uniform(2, 12)), depth=float(rng.uniform(10, 20)),
                                       floors=int(rng.integers(3, 10)), style=int(rng.integers(len(self.tx.facade_ids))),
                                       tint=rng.uniform(0.9, 1.1, 3), u0=float(rng.uniform(0, 100)))
                self._lots[self._chunk_of(k)].append(lot)
                k += width + int(rng.integers(0, 2))
            else:
                k += int(rng.uniform(3, 14))
        if park:
            occupancy = rng.uniform(0.3, 0.85)
            k = int(rng.integers(0, 8))
            while k < M - 3:
                length = float(rng.uniform(3.8, 4.9))
                if rng.random() < occupancy:
                    self._cars[self._chunk_of(k)].append(dict(
                        k=k, side=side, length=length, width=float(rng.uniform(1.7, 1.9)),
                        height=float(rng.uniform(1.35, 1.6)), colour=np.array(CAR_COLOURS[int(rng.integers(len(CAR_COLOURS)))]),
                        shade=float(rng.uniform(0.85, 1.1)), cabin=float(rng.uniform(0.45, 0.65)),
                        shift=float(rng.uniform(-0.15, 0.15)), u0=float(rng.uniform(0, 50))))
                k += int(math.ceil(length + rng.uniform(0.8, 5.0)))
        if walk >= 1.8 and rng.random() < 0.75:
            spacing = rng.uniform(7, 15)
            s = rng.uniform(0, spacing)
            while s < M - 2:
                self._trees[self._chunk_of(int(s))].append(dict(
                    k=int(s), side=side, off=float(rng.uniform(0.6, 0.9)), trunk=float(rng.uniform(2.8, 4.5)),
                    radius=float(rng.uniform(1.5, 2.8)), tint=rng.uniform(0.85, 1.15, 3), seed=int(rng.integers(1 << 30))))
                s += spacing * rng.uniform(0.8, 1.25)
        spacing = rng.uniform(25, 40)
        s = rng.uniform(0, spacing)
        while s < M - 2:
            self._poles[self._chunk_of(int(s))].append(dict(k=int(s), side=side, height=float(rng.uniform(6.0, 8.0))))
            s += spacing

    def _clamp_road(self) -> None:
        """Inner road edges at tight turns: at most 85% of the turn radius, so the strip never folds."""
        kap = self.path.kappa
        win = 8
        pad_r = np.pad(np.maximum(kap, 0), win, mode="edge")
        pad_l = np.pad(np.maximum(-kap, 0), win, mode="edge")
        kr = np.max(np.lib.stride_tricks.sliding_window_view(pad_r, 2 * win + 1), axis=1)
        kl = np.max(np.lib.stride_tricks.sliding_window_view(pad_l, 2 * win + 1), axis=1)
        self.right_edge = np.minimum(self.street.right, 0.85 / np.maximum(kr, 1e-9))
        self.left_edge = np.minimum(self.street.left, 0.85 / np.maximum(kl, 1e-9))

    def _window_samples(self, bucket: int) -> np.ndarray:
        lo, hi = self.path.window(bucket * BUCKET)
        return np.flatnonzero((self.path.s >= lo) & (self.path.s <= hi))

    def _bucket_tiles(self, bucket: int) -> set:
        """Ground tiles of a scene window: those within `GROUND_REACH` of one of its samples."""
        if bucket in self._tiles:
            return self._tiles[bucket]
        xz = self.path.p[self._window_samples(bucket)][:, [0, 2]]
        reach = int(math.ceil(GROUND_REACH / TILE))
        base = np.unique(np.floor(xz / TILE).astype(np.int64), axis=0)
        off = np.arange(-reach, reach + 1)
        cand = (base[:, None, None, :] + np.stack(np.meshgrid(off, off, indexing="ij"), -1)[None]).reshape(-1, 2)
        cand = np.unique(cand, axis=0)
        centre = (cand + 0.5) * TILE
        keep = np.zeros(len(cand), dtype=bool)
        for a in range(0, len(cand), 256):  # a tile exists if some sample is within reach of its centre
            d = ((centre[a:a + 256, None, :] - xz[None]) ** 2).sum(-1).min(axis=1)
            keep[a:a + 256] = d <= (GROUND_REACH + TILE * 0.71) ** 2
        self._tiles[bucket] = {(int(i), int(j)) for i, j in cand[keep]}
        if len(self._tiles) > 8:
            self._tiles.pop(next(iter(self._tiles)))
        return self._tiles[bucket]

    # ---------------------------------------------------------------------------------- the scene
    def active(self, position: np.ndarray, s: float) -> tuple:
        """Sorted keys of what a camera at ``position`` and arc length ``s`` sees: the chunks and ground
        tiles within `VIEW` metres (horizontally) that belong to its stretch of the drive,
        ``path.window(s)``. Scenes are local in time: a street driven again much later is built anew
        for that visit, so KITTI's height drift between visits never puts two roads on top of each
        other; within a window (up to a few hundred metres of driving) the world is one and the same."""
        # The scene of a whole CELL-metre grid cell (everything within VIEW of any point in it), so it
        # changes every CELL metres, not every metre; still a function of position alone.
        x = (math.floor(float(position[0]) / CELL) + 0.5) * CELL
        z = (math.floor(float(position[2]) / CELL) + 0.5) * CELL
        view = VIEW + CELL * 0.7072
        lo_s, hi_s = self.path.window(s)
        bucket = int(np.floor(s / BUCKET))
        keys = []
        for c in range(self.n_chunks):
            k0, k1 = c * CHUNK, min((c + 1) * CHUNK, len(self.path) - 1)
            if self.path.s[k1] < lo_s or self.path.s[k0] > hi_s:
                continue
            lo, hi = self._chunk_bounds(c)
            dx = max(lo[0] - x, 0.0, x - hi[0])
            dz = max(lo[1] - z, 0.0, z - hi[1])
            if dx * dx + dz * dz <= view * view:
                keys.append(("c", c))
        tiles = self._bucket_tiles(bucket)
        r = int(math.ceil(view / TILE))
        i0, j0 = int(math.floor(x / TILE)), int(math.floor(z / TILE))
        for i in range(i0 - r, i0 + r + 1):
            for j in range(j0 - r, j0 + r + 1):
                if (i, j) not in tiles:
                    continue
                dx = max(i * TILE - x, 0.0, x - (i + 1) * TILE)
                dz = max(j * TILE - z, 0.0, z - (j + 1) * TILE)
                if dx * dx + dz * dz <= view * view:
                    keys.append(("g", i, j, bucket))
        return tuple(keys)

    def _chunk_bounds(self, c: int):
        """Conservative horizontal bounds of chunk ``c``: its samples plus the lateral reach of what it holds."""
        if c not in self._chunk_box:
            st = self.street
            k0, k1 = c * CHUNK, min((c + 1) * CHUNK, len(self.path) - 1)
            pts = self.path.p[k0:k1 + 1][:, [0, 2]]
            reach = max(st.left + st.walk_left, st.right + st.walk_right) + 4.0  # sidewalks, trees, cars
            for lot in self._lots[c]:
                edge = (st.right + st.walk_right) if lot["side"] > 0 else (st.left + st.walk_left)
                far = edge + lot["setback"] + lot["depth"]
                if lot["back"] is not None:
                    far += lot["back"]["gap"] + lot["back"]["depth"]
                reach = max(reach, far + 30.0)  # + 30: lots run up to 28 m past their first sample
            self._chunk_box[c] = (pts.min(axis=0) - reach, pts.max(axis=0) + reach)
        return self._chunk_box[c]

    def mesh(self, keys) -> Mesh:
        """The triangles of ``keys`` (from `active`), concatenated in key order."""
        return Mesh.concat([self._get(k) for k in keys])

    def meshes(self, keys) -> list:
        """The meshes of ``keys`` (from `active`), in key order."""
        return [self._get(k) for k in keys]

    def _get(self, key) -> Mesh:
        if key in self._cache:
            self._cache.move_to_end(key)
            return self._cache[key]
        m = self.chunk_mesh(key[1]) if key[0] == "c" else self.tile_mesh(key[1], key[2], key[3])
        self._cache[key] = m
        while len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return m

    # ------------------------------------------------------------------------------ chunk meshes
    def _clear(self, pts: np.ndarray, ks, left: float, right: float, margin: float) -> np.ndarray:
        """(Q,) bool: points (Q,3) that belong to samples ``ks`` (scalar or (Q,)) are clear of the hard
        corridor of every pass that can share a scene with them, of the ``[-left, right]`` band
        (+ margin) of crossing samples, and of that band of parallel passes that are not always in
        the same scene (those build a street of their own)."""
        P = self.path
        pts = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
        ks = np.broadcast_to(np.asarray(ks), (len(pts),))
        s_own, dirs = P.s[ks], P.t[ks]
        win = (-1.0, PASS_WINDOW)
        bad = P.in_band(pts, HARD, HARD, s_own=s_own, ds_range=win)
        bad |= P.in_band(pts, left, right, margin, s_own=s_own, ds_range=win, dirs=dirs, mode="crossing")
        bad |= P.in_band(pts, left, right, margin, s_own=s_own, ds_range=(SAME_SCENE, PASS_WINDOW),
                         dirs=dirs, mode="parallel")
        return ~bad

    def _revisit(self, k: int) -> bool:
        return bool(self._rev[k - self._rev_k0]) if self._rev_k0 <= k < self._rev_k0 + len(self._rev) else \
            bool(self.path.revisits(k, k + 1, REVISIT_REACH)[0])

    def chunk_mesh(self, c: int) -> Mesh:
        b = MeshBuilder()
        k0, k1 = c * CHUNK, min((c + 1) * CHUNK, len(self.path) - 1)
        self._rev_k0 = k0
        self._rev = self.path.revisits(k0, min(k1 + 32, len(self.path)), REVISIT_REACH)
        self._road(b, k0, k1)
        for side in (-1, 1):
            self._sidewalk(b, k0, k1, side)
        self._buildings_of(b, self._lots[c])
        self._cars_of(b, self._cars[c])
        self._trees_of(b, self._trees[c])
        self._poles_of(b, self._poles[c])
        return b.build()

    def _road(self, b: MeshBuilder, k0: int, k1: int) -> None:
        P, ks = self.path, np.arange(k0, k1 + 1)
        L, R = -self.left_edge[ks], self.right_edge[ks]
        left, right = P.at(ks, L), P.at(ks, R)
        s = P.s[ks]
        tex = self.tx.index["asphalt"]
        n_lat = ROAD_STRIPS
        for j in range(n_lat):
            la, lb = L + (R - L) * (j / n_lat), L + (R - L) * ((j + 1) / n_lat)
            A, B = P.at(ks, la), P.at(ks, lb)
            # Road pieces inside the volume of a car of another pass at another height (two streets
            # near each other at different levels) are cut out: the car never drives through them.
            probe = np.concatenate([A[:-1], A[1:], B[1:], B[:-1], 0.25 * (A[:-1] + A[1:] + B[1:] + B[:-1])])
            own = np.tile(ks[:-1], 5)
            hit = P.in_band(probe, HARD, HARD, s_own=P.s[own], ds_range=(MERGE_GAP, PASS_WINDOW), above_road=True)
            keep = ~hit.reshape(5, -1).any(axis=0)
            uva, uvb = np.stack([s, la], 1), np.stack([s, lb], 1)
            q, q1 = np.flatnonzero(keep), np.flatnonzero(keep) + 1
            b.quads(A[q], A[q1], B[q1], B[q], uva[q], uva[q1], uvb[q1], uvb[q], tex, KIND_ROAD)
        for edge, l in ((left, L), (right, R)):  # skirts down to the ground where no curb hides the edge
            low = edge.copy()
            low[:, 1] += GROUND_DROP + 0.1
            uv_top, uv_low = np.stack([s, np.zeros_like(s)], 1), np.stack([s, np.full_like(s, -0.35)], 1)
            b.quads(edge[:-1], edge[1:], low[1:], low[:-1], uv_top[:-1], uv_top[1:], uv_low[1:], uv_low[:-1],
                    self.tx.index["curb"], tint=(0.7, 0.7, 0.7))

    def _sidewalk(self, b: MeshBuilder, k0: int, k1: int, side: int) -> None:
        st, P = self.street, self.path
        edge = st.right if side > 0 else st.left
        walk = st.walk_right if side > 0 else st.walk_left
        ks = np.arange(k0, k1 + 1)
        eff = self.right_edge[ks] if side > 0 else self.left_edge[ks]
        inner, outer = side * edge, side * (edge + walk)
        pts = np.concatenate([P.at(ks, np.full(len(ks), inner + side * 0.02)), P.at(ks, np.full(len(ks), outer))])
        clear = self._clear(pts, np.concatenate([ks, ks]), st.left, st.right, -0.05).reshape(2, -1).all(axis=0)
        rev = np.array([self._revisit(k) for k in ks])
        bad = ~clear | rev | (eff < edge - 1e-9)
        ok = ~(bad[:-1] | bad[1:])
        if not ok.any():
            return
        i = np.flatnonzero(ok)
        s = P.s[ks]
        h = st.curb_h
        road_in = P.at(ks, np.full(len(ks), inner))
        top_in = P.at(ks, np.full(len(ks), inner), up=h)
        top_out = P.at(ks, np.full(len(ks), outer), up=h)
        low_out = P.at(ks, np.full(len(ks), outer), up=-(GROUND_DROP + 0.1))
        curb, walk_tex = self.tx.index["curb"], self.tx.index["sidewalk"]
        a, c = i, i + 1
        z0, zh = np.zeros(len(ks)), np.full(len(ks), h)
        b.quads(road_in[a], road_in[c], top_in[c], top_in[a], np.stack([s[a], z0[a]], 1), np.stack([s[c], z0[c]], 1),
                np.stack([s[c], zh[c]], 1), np.stack([s[a], zh[a]], 1), curb)
        li, lo = np.full(len(ks), inner), np.full(len(ks), outer)
        b.quads(top_in[a], top_in[c], top_out[c], top_out[a], np.stack([s[a], li[a]], 1), np.stack([s[c], li[c]], 1),
                np.stack([s[c], lo[c]], 1), np.stack([s[a], lo[a]], 1), walk_tex)
        b.quads(top_out[a], top_out[c], low_out[c], low_out[a], np.stack([s[a], zh[a]], 1), np.stack([s[c], zh[c]], 1),
                np.stack([s[c], z0[c] - 0.35], 1), np.stack([s[a], z0[a] - 0.35], 1), curb)
        # end caps where a stretch of sidewalk stops (intersections): close the curb's side
        starts = i[~np.isin(i - 1, i)]
        ends = i[~np.isin(i + 1, i)] + 1
        for k in np.concatenate([starts, ends]):
            b.quads(road_in[k], low_out[k], top_out[k], top_in[k], (0, 0), (walk, -0.35), (walk, h), (0, h), curb)

    def _footprint_ok(self, pts: np.ndarray, k: int, left: float, right: float, margin: float) -> bool:
        return not self._revisit(k) and bool(self._clear(pts, k, left, right, margin).all())

    def _buildings_of(self, b: MeshBuilder, lots: list) -> None:
        """The blocks of ``lots`` (front row and second row), clearance checked in one query."""
        st, P = self.street, self.path
        band = (st.left + st.walk_left, st.right + st.walk_right)
        blocks, probes = [], []
        for lot in lots:
            side = lot["side"]
            ks = np.arange(lot["ka"], lot["kb"] + 1)
            if len(ks) < 3 or any(self._revisit(k) for k in ks[::4]):
                continue
            front = ((st.right + st.walk_right) if side > 0 else (st.left + st.walk_left)) + lot["setback"]
            rows = [(front, lot["depth"], lot["floors"], lot["parapet"], lot["style"], lot["tint"], lot["u0"])]
            back = lot["back"]
            if back is not None:
                rows.append((front + lot["depth"] + back["gap"], back["depth"], back["floors"], 0.5,
                             back["style"], back["tint"], back["u0"]))
            for front_l, depth, floors, parapet, style, tint, u0 in rows:
                F = P.at(ks, np.full(len(ks), side * front_l))
                B = P.at(ks, np.full(len(ks), side * (front_l + depth)))
                step_f = np.linalg.norm(np.diff(F[:, [0, 2]], axis=0), axis=1)
                step_b = np.linalg.norm(np.diff(B[:, [0, 2]], axis=0), axis=1)
                if step_f.min() < 0.25 or step_b.min() < 0.25:  # a polyline that bunches up (fold)
                    continue
                blocks.append(dict(k=int(ks[len(ks) // 2]), ks=ks, F=F, B=B, sf=step_f, sb=step_b, depth=depth,
                                   floors=floors, parapet=parapet, style=style, tint=tint, u0=u0))
                probes.append(np.concatenate([F, B, 0.5 * (F[:-1] + F[1:]), 0.5 * (B[:-1] + B[1:])]))
        blocks = self._accepted(blocks, probes, band[0], band[1], 0.15)
        if not blocks:
            return
        walls, roofs = [[] for _ in range(8)], [[] for _ in range(4)]
        wtex, wtint, rtex = [], [], []
        for blk in blocks:
            ks, F, B = blk["ks"], blk["F"], blk["B"]
            road_y = P.p[ks, 1]
            top_y = road_y.min() - (blk["floors"] * FLOOR + blk["parapet"])
            Ft, Bt, Fb, Bb = F.copy(), B.copy(), F.copy(), B.copy()
            Ft[:, 1], Bt[:, 1] = top_y, top_y
            Fb[:, 1], Bb[:, 1] = road_y + 0.5, road_y + 0.5  # walls reach below the ground on slopes
            h_top, h_base = road_y - top_y, np.full(len(ks), -0.5)
            u0 = blk["u0"]
            uf = u0 + np.concatenate([[0.0], np.cumsum(blk["sf"])])
            ub = u0 + np.concatenate([[0.0], np.cumsum(blk["sb"])])
            a, c = slice(0, -1), slice(1, None)
            e = [0, len(ks) - 1]  # the two side walls
            d = blk["depth"]
            parts = [
                (Fb[a], Fb[c], Ft[c], Ft[a], (uf[a], h_base[a]), (uf[c], h_base[c]), (uf[c], h_top[c]), (uf[a], h_top[a])),
                (Bb[a], Bb[c], Bt[c], Bt[a], (ub[a], h_base[a]), (ub[c], h_base[c]), (ub[c], h_top[c]), (ub[a], h_top[a])),
                (Fb[e], Bb[e], Bt[e], Ft[e], (np.full(2, u0), h_base[e]), (np.full(2, u0 + d), h_base[e]),
                 (np.full(2, u0 + d), h_top[e]), (np.full(2, u0), h_top[e])),
            ]
            for A, Bq, C, D, ua, ub_, uc, ud in parts:
                for lst, val in zip(walls, (A, Bq, C, D, np.stack(ua, 1), np.stack(ub_, 1), np.stack(uc, 1), np.stack(ud, 1))):
                    lst.append(val)
                wtex.append(np.full(len(A), self.tx.facade_ids[blk["style"]]))
                wtint.append(np.broadcast_to(blk["tint"], (len(A), 3)))
            for lst, val in zip(roofs, (Ft[a], Ft[c], Bt[c], Bt[a])):
                lst.append(val)
        b.quads(*[np.concatenate(x) for x in walls], np.concatenate(wtex), tint=np.concatenate(wtint))
        R = [np.concatenate(x) for x in roofs]
        b.quads(*R, *[r[:, [0, 2]] for r in R], self.tx.index["roof"])

    def _accepted(self, objs: list, probes: list, left: float, right: float, margin: float) -> list:
        """The objects whose probe points (one (m,3) array each) are all clear (one query per chunk)."""
        if not objs:
            return []
        pts = np.concatenate(probes)
        ks = np.concatenate([np.full(len(p), o["k"]) for o, p in zip(objs, probes)])
        ok = self._clear(pts, ks, left, right, margin)
        owner = np.concatenate([np.full(len(p), i) for i, p in enumerate(probes)])
        bad = np.zeros(len(objs), dtype=bool)
        np.logical_or.at(bad, owner, ~ok)
        return [o for o, b in zip(objs, bad) if not b and not self._revisit(o["k"])]

    def _cars_of(self, b: MeshBuilder, cars: list) -> None:
        st, P = self.street, self.path
        objs, probes = [], []
        for car in cars:
            k, side = car["k"], car["side"]
            eff = self.right_edge[k] if side > 0 else self.left_edge[k]
            if eff < (st.right if side > 0 else st.left) - 1e-9:
                continue  # the road is pulled in here (tight turn): no parking lane
            drive = st.drive_right if side > 0 else st.drive_left
            centre = P.at(k, side * (drive + 1.15 + car["shift"]))
            hl, hw = car["length"] / 2, car["width"] / 2
            corners = np.array([centre + P.t[k] * a * hl + P.r[k] * c * hw for a in (-1, 0, 1) for c in (-1, 1)])
            objs.append(dict(car, centre=centre))
            probes.append(corners)
        cars = self._accepted(objs, probes, st.left, st.right, 0.0)
        if not cars:
            return
        paint, glass, tyre = self.tx.index["paint"], self.tx.index["glass"], self.tx.index["tyre"]
        up = np.array([0.0, -1.0, 0.0])
        C, X, Hf, T, N, UV = [], [], [], [], [], []
        for car in cars:
            k, centre = car["k"], car["centre"]
            t, r = P.t[k], P.r[k]
            axes = np.stack([t, up, r], 1)
            hl, hw = car["length"] / 2, car["width"] / 2
            tint = car["colour"] * car["shade"]
            body_h = car["height"] * 0.5
            cab_l = car["length"] * car["cabin"] / 2
            cab_h = car["height"] - 0.28 - body_h
            cab_c = centre + up * (0.28 + body_h + cab_h / 2) - t * 0.1 * hl
            parts = [  # (centre, half sizes, face textures, tint)
                (centre + up * (0.28 + body_h / 2), (hl, body_h / 2, hw), [paint] * 6, tint),
                (cab_c, (cab_l, cab_h / 2, hw - 0.08), [glass, glass, glass, glass, paint, -1], (1.0, 1.0, 1.0)),
                (cab_c + up * cab_h / 2, (cab_l, 0.03, hw - 0.07), [-1, -1, -1, -1, paint, -1], tint),
            ]
            for a in (-0.68, 0.68):
                for c in (-1, 1):
                    parts.append((centre + t * a * hl + r * c * (hw - 0.12) + up * 0.33, (0.33, 0.33, 0.12), [tyre] * 6, (1.0, 1.0, 1.0)))
            for pc, half, faces, tn in parts:
                C.append(pc), X.append(axes), Hf.append(half), T.append(faces), N.append(tn), UV.append((car["u0"], 0.0))
        b.boxes(np.array(C), np.array(X), np.array(Hf), np.array(T), np.array(N, dtype=np.float64), np.array(UV))

    def _trees_of(self, b: MeshBuilder, trees: list) -> None:
        st, P = self.street, self.path
        objs, probes = [], []
        for tree in trees:
            k, side = tree["k"], tree["side"]
            base = P.at(k, side * ((st.right if side > 0 else st.left) + tree["off"]))
            objs.append(dict(tree, base=base))
            probes.append(base[None])
        trees = self._accepted(objs, probes, st.left, st.right, 0.3)
        if not trees:
            return
        up = np.array([0.0, -1.0, 0.0])
        bark, leaves = self.tx.index["bark"], self.tx.index["leaves"]
        C, X, Hf = [], [], []
        crowns, tints = [], []
        for tree in trees:
            k, base, h, r = tree["k"], tree["base"], tree["trunk"], tree["radius"]
            C.append(base + up * (h + 0.5 * r) / 2 - up * 0.2)
            X.append(np.stack([P.t[k], up, P.r[k]], 1))
            Hf.append((0.14, (h + 0.5 * r) / 2 + 0.1, 0.14))
            rng = np.random.default_rng(tree["seed"])
            verts = _ICO_VERTS * rng.uniform(0.82, 1.12, (len(_ICO_VERTS), 1))  # knobbly, per shared vertex
            crowns.append(verts[_ICO_FACES] * np.array([r, 0.8 * r, r]) + base + up * (h + 0.8 * r))
            tints.append(np.broadcast_to(tree["tint"], (len(_ICO_FACES), 3)))
        n = len(C)
        b.boxes(np.array(C), np.array(X), np.array(Hf), np.full((n, 6), bark), np.ones((n, 3)), np.zeros((n, 2)))
        tris = np.concatenate(crowns)
        b.tris(tris, planar_uv(tris), leaves, tint=np.concatenate(tints))

    def _poles_of(self, b: MeshBuilder, poles: list) -> None:
        st, P = self.street, self.path
        objs, probes = [], []
        for pole in poles:
            k, side = pole["k"], pole["side"]
            base = P.at(k, side * ((st.right if side > 0 else st.left) + 0.35))
            objs.append(dict(pole, base=base))
            probes.append(base[None])
        poles = self._accepted(objs, probes, st.left, st.right, 0.2)
        if not poles:
            return
        up = np.array([0.0, -1.0, 0.0])
        metal = self.tx.index["metal"]
        C, X, Hf, N = [], [], [], []
        for pole in poles:
            k, side, base, h = pole["k"], pole["side"], pole["base"], pole["height"]
            axes = np.stack([P.t[k], up, P.r[k]], 1)
            r = P.r[k]
            for pc, half, tn in ((base + up * (h / 2 - 0.2), (0.08, h / 2 + 0.2, 0.08), (1.0, 1.0, 1.0)),
                                 (base + up * (h - 0.1) - r * side * 0.9, (0.05, 0.05, 0.95), (1.0, 1.0, 1.0)),
                                 (base + up * (h - 0.2) - r * side * 1.7, (0.22, 0.08, 0.35), (1.3, 1.3, 1.25))):
                C.append(pc), X.append(axes), Hf.append(half), N.append(tn)
        n = len(C)
        b.boxes(np.array(C), np.array(X), np.array(Hf), np.full((n, 6), metal), np.array(N), np.zeros((n, 2)))

    # ------------------------------------------------------------------------------- ground tiles
    def tile_mesh(self, i: int, j: int, bucket: int) -> Mesh:
        """Ground tile (i, j) of the scene window ``bucket``: heights of its nearest window sample."""
        n = TILE_CELLS
        g = np.linspace(0.0, TILE, n + 1)
        X, Z = np.meshgrid(i * TILE + g, j * TILE + g, indexing="ij")
        xz = np.stack([X.ravel(), Z.ravel()], 1)
        Y = self.path.p[self.path.nearest(xz, self._window_samples(bucket)), 1] + GROUND_DROP
        V = np.stack([xz[:, 0], Y, xz[:, 1]], 1).reshape(n + 1, n + 1, 3)
        A, B, C, D = V[:-1, :-1], V[1:, :-1], V[1:, 1:], V[:-1, 1:]
        A, B, C, D = (x.reshape(-1, 3) for x in (A, B, C, D))
        b = MeshBuilder()
        b.quads(A, B, C, D, A[:, [0, 2]], B[:, [0, 2]], C[:, [0, 2]], D[:, [0, 2]], self.tx.index["ground"])
        return b.build()
