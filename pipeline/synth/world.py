"""The world along the drive: street, buildings and props laid out once, built in chunks, seen in windows.

Layout (per sequence, from the seed, in the ranges of its scene family, `advo.pipeline.synth.families`):
one street cross-section (`advo.pipeline.synth.street`), then along both sides lots of buildings
(`advo.pipeline.synth.buildings`), parked cars, trees and street lights (`advo.pipeline.synth.props`),
what a family adds beside the road (`advo.pipeline.synth.landscape`: hedges, guard rails,
embankments, woods) and a ground height field everywhere around. Object descriptors
for the whole drive are drawn once (numbers only); the triangles are built per chunk on demand.

Scenes are local in time (`World.active`): a frame sees the chunks of its stretch of the drive
(`advo.pipeline.synth.path.window`, some hundreds of metres either way), within `VIEW` metres. KITTI's
ground-truth heights drift by metres between two visits of one street, so one static world could
not put the road under the camera at both; a street re-driven much later is built anew for that
visit. Within a window the world is one and the same (a loop of a few hundred metres comes back to
the same buildings), and it depends on position only: the same place looks the same from every frame.

Clearance (`World.clear`), against every pass that can share a scene with an object:
- nothing but road within `HARD` metres of any pass: the car never drives through anything (road
  pieces of another street at another height are cut out of a car's volume, see `street.road_mesh`);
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
from dataclasses import replace

import numpy as np

from advo.pipeline.synth.buildings import buildings_mesh, draw_lots, draw_shops, lot_reach
from advo.pipeline.synth.families import STREETS as STREETS_FAMILY
from advo.pipeline.synth.families import Family
from advo.pipeline.synth.landscape import (draw_embankments, draw_garden_trees, draw_hedges, draw_rails, draw_woods,
                                           embankments_mesh, hedges_mesh, rails_mesh)
from advo.pipeline.synth.mesh import Mesh, MeshBuilder
from advo.pipeline.synth.path import BUCKET, PASS_WINDOW, SAME_SCENE, RoadPath
from advo.pipeline.synth.props import cars_mesh, draw_cars, draw_poles, draw_trees, draw_vans, poles_mesh, trees_mesh
from advo.pipeline.synth.street import (GROUND_DROP, HARD, NARROW_SETBACK, STREETS, draw_street, narrow_street,
                                        road_mesh, sidewalk_mesh)
from advo.pipeline.synth.textures import TextureSet

CHUNK = 32  # path samples (metres) per chunk
TILE = 64.0  # metres per ground tile side
TILE_CELLS = 16  # height-field cells per tile side
VIEW = 150.0  # metres: chunks and tiles closer than this are in the scene
CELL = 16.0  # metres: the scene is chosen per cell of this grid (see World.active)
GROUND_REACH = 170.0  # ground tiles exist this far from the path
REVISIT_REACH = 8.0  # metres: a later pass this close to, and parallel with, an earlier one re-drives its street

class World:
    """The world along ``path`` for ``seed_seq`` (e.g. ``[seed, seq]``), textured by ``textures``, of the
    scene ``family`` (`advo.pipeline.synth.families`; default: streets) with, for streets, the street
    profile ``streets`` (`STREETS`)."""

    def __init__(self, path: RoadPath, seed_seq: list[int], textures: TextureSet, cache_size: int = 96,
                 streets: str = "drawn", family: Family = STREETS_FAMILY):
        if streets not in STREETS:
            raise ValueError(f"streets must be one of {', '.join(STREETS)}, got {streets!r}")
        if streets != "drawn" and family.street is not None:
            raise ValueError(f"streets {streets!r} is a profile of the streets family, not of {family.name!r}")
        self.path = path
        self.tx = textures
        self.seed = list(seed_seq)
        self.streets = streets
        self.family = family
        rng = np.random.default_rng(self.seed + [11])
        self.street = draw_street(rng) if family.street is None else draw_street(rng, family.street)
        if streets == "narrow":  # drawn after the default profile, so its lane width and curb are the seed's
            self.street = narrow_street(self.street, rng)
        self.n_chunks = int(math.ceil((len(path) - 1) / CHUNK))
        self._lots, self._cars, self._trees, self._poles, self._hedges, self._rails, self._banks = (
            {c: [] for c in range(self.n_chunks)} for _ in range(7))
        for side in (-1, 1):
            lots, cars = self._draw_side(np.random.default_rng(self.seed + [12, side + 1]), side)
            if family.extras:  # a generator of their own: the draws above stay those of the streets
                self._draw_extras(np.random.default_rng(self.seed + [13, side + 1]), side, lots, cars)
        self._clamp_road()
        self._tiles: dict = {}
        self._rev_k0, self._rev = 0, np.zeros(0, dtype=bool)
        self._cache: OrderedDict = OrderedDict()
        self._cache_size = cache_size
        self._chunk_box = {}

    # ------------------------------------------------------------------------------- descriptors
    def _chunk_of(self, k: int) -> int:
        return min(max(k // CHUNK, 0), self.n_chunks - 1)

    def _add(self, table: dict, objs: list, key: str = "k") -> None:
        for o in objs:
            table[self._chunk_of(o[key])].append(o)

    def _draw_side(self, rng: np.random.Generator, side: int) -> tuple[list, list]:
        """Lots, parked cars, trees and poles of ``side``, in that order from one generator; returns the
        lots and the cars."""
        st, M, fam = self.street, len(self.path), self.family
        walk = st.walk_right if side > 0 else st.walk_left
        park = st.park_right if side > 0 else st.park_left
        style = replace(fam.lots, setback=NARROW_SETBACK) if self.streets == "narrow" else fam.lots
        lots, cars = draw_lots(rng, M, side, style, len(self.tx.facade_ids)), []
        self._add(self._lots, lots, "ka")
        if park:
            cars = draw_cars(rng, M, side, fam.car_occupancy)
            self._add(self._cars, cars)
        if walk >= 1.8 and rng.random() < fam.tree_p:
            self._add(self._trees, draw_trees(rng, M, side, fam.tree_spacing))
        self._add(self._poles, draw_poles(rng, M, side, fam.pole_spacing))
        return lots, cars

    def _draw_extras(self, rng: np.random.Generator, side: int, lots: list, cars: list) -> None:
        """The family's vans, shop fronts, hedges, guard rails, embankments, woods and garden trees of ``side``."""
        fam, M = self.family, len(self.path)
        walk = self.street.walk_right if side > 0 else self.street.walk_left
        if fam.van_share:
            draw_vans(rng, cars, fam.van_share)
        if fam.shop_share:
            draw_shops(rng, lots, fam.shop_share)
        if fam.hedge_share:
            self._add(self._hedges, draw_hedges(rng, lots, fam.hedge_share))
        if fam.rail_share:
            self._add(self._rails, draw_rails(rng, M, side, fam.rail_share))
        if fam.bank_share:
            self._add(self._banks, draw_embankments(rng, M, side, fam.bank_share))
        if any(fam.woods):
            self._add(self._trees, draw_woods(rng, M, side, walk, fam.woods))
        if fam.garden_trees:
            self._add(self._trees, draw_garden_trees(rng, M, side, walk, fam.garden_trees))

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
            # sidewalks, trees, cars; and what a family stands further out
            reach = max(st.left + st.walk_left, st.right + st.walk_right) + 4.0 + self.family.reach
            for lot in self._lots[c]:  # + 30: lots run up to 28 m past their first sample
                reach = max(reach, lot_reach(st, lot) + 30.0)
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
    def clear(self, pts: np.ndarray, ks, left: float, right: float, margin: float) -> np.ndarray:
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

    def revisit(self, k: int) -> bool:
        return bool(self._rev[k - self._rev_k0]) if self._rev_k0 <= k < self._rev_k0 + len(self._rev) else \
            bool(self.path.revisits(k, k + 1, REVISIT_REACH)[0])

    def accepted(self, objs: list, probes: list, left: float, right: float, margin: float) -> list:
        """The objects whose probe points (one (m,3) array each) are all clear (one query per chunk)."""
        if not objs:
            return []
        pts = np.concatenate(probes)
        ks = np.concatenate([np.full(len(p), o["k"]) for o, p in zip(objs, probes)])
        ok = self.clear(pts, ks, left, right, margin)
        owner = np.concatenate([np.full(len(p), i) for i, p in enumerate(probes)])
        bad = np.zeros(len(objs), dtype=bool)
        np.logical_or.at(bad, owner, ~ok)
        return [o for o, b in zip(objs, bad) if not b and not self.revisit(o["k"])]

    def chunk_mesh(self, c: int) -> Mesh:
        """Road, sidewalks, buildings and props of chunk ``c``."""
        b = MeshBuilder()
        k0, k1 = c * CHUNK, min((c + 1) * CHUNK, len(self.path) - 1)
        self._rev_k0 = k0
        self._rev = self.path.revisits(k0, min(k1 + 32, len(self.path)), REVISIT_REACH)
        road_mesh(self, b, k0, k1)
        for side in (-1, 1):
            sidewalk_mesh(self, b, k0, k1, side)
        buildings_mesh(self, b, self._lots[c])
        cars_mesh(self, b, self._cars[c])
        trees_mesh(self, b, self._trees[c])
        poles_mesh(self, b, self._poles[c])
        if self.family.extras:
            hedges_mesh(self, b, self._hedges[c])
            rails_mesh(self, b, self._rails[c])
            embankments_mesh(self, b, self._banks[c])
        return b.build()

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
