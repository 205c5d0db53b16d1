"""The street: its cross-section (lanes, parking lanes, curbs, sidewalks) and the surfaces built from it.

A `Street` is drawn once per sequence from the seed (`draw_street`): by default lanes of 3.0-3.6 m
with the car in the right-most lane, 0-1 lanes to its right and 1-3 to its left, parking lanes,
curbs of 11-15 cm and sidewalks of 1.8-4 m; scene families draw from other `StreetSpec` ranges.
`narrow_street` turns it into an old-town street: one lane each way, no parking lanes, narrow
sidewalks, so a turn faces the corner's facade from a few metres.

Lateral offsets ``l`` are metres right of the path (negative: left); ``left``/``right`` are the road's
outer edges including parking lanes. `road_mesh` and `sidewalk_mesh` build one chunk's surfaces
against a `advo.pipeline.synth.world.World` (its path, clamped road edges and clearance queries).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from advo.pipeline.synth.mesh import KIND_ROAD, MeshBuilder
from advo.pipeline.synth.path import MERGE_GAP, PASS_WINDOW

ROAD_STRIPS = 1  # lateral pieces of the road surface
GROUND_DROP = 0.25  # metres: ground lies below the road, so the road is always on top
HARD = 1.3  # metres each side of every pass where nothing but road may be (car half-width 0.9 + 0.4)
PARKING_W = 2.3  # metres: width of a parking lane

STREETS = ("drawn", "narrow")  # street profiles: the drawn cross-section, or old-town streets
NARROW_SETBACK = (0.3, 0.8)  # metres: where "narrow" puts the building fronts behind the sidewalk


@dataclass(frozen=True)
class Street:
    """One street cross-section, metres: lane width, lanes left/right of the car's, parking lanes,
    sidewalk widths and curb height."""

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
        return self.drive_left + PARKING_W * self.park_left

    @property
    def right(self) -> float:
        return self.drive_right + PARKING_W * self.park_right

    def lines(self) -> tuple:
        """Lane markings: (lateral offset l, width, dashed) in metres."""
        out = [(-self.drive_left, 0.14, False), (self.drive_right, 0.14, False)]
        out += [(self.lane_w * (0.5 + j), 0.12, True) for j in range(self.n_right)]
        out += [(-self.lane_w * (0.5 + j), 0.12, True) for j in range(self.n_left)]
        return tuple(sorted(out))


def narrow_street(street: Street, rng: np.random.Generator) -> Street:
    """``street`` as an old-town street: its lane width and curb, one lane each way, no parking lanes,
    sidewalks of 1.8-2.2 m. With fronts `NARROW_SETBACK` behind them the facades stand 3.6-4.8 m right
    of the car's lane centre (6.6-8.4 m left), so in a left turn of 6-12 m radius the camera faces the
    corner's facade at 7-12 m (the chord to the outer facade, sqrt(2 r d + d^2))."""
    return Street(lane_w=street.lane_w, n_left=1, n_right=0, park_left=False, park_right=False,
                  walk_left=float(rng.uniform(1.8, 2.2)), walk_right=float(rng.uniform(1.8, 2.2)),
                  curb_h=street.curb_h)


@dataclass(frozen=True)
class StreetSpec:
    """Ranges a scene family draws its street cross-section from (metres; probabilities in [0, 1])."""

    lane_w: tuple[float, float] = (3.0, 3.6)
    n_left: tuple[tuple[int, ...], tuple[float, ...]] = ((1, 2, 3), (0.6, 0.28, 0.12))  # (choices, probabilities)
    n_right: tuple[tuple[int, ...], tuple[float, ...]] = ((0, 1), (0.75, 0.25))
    park_left: float = 0.5
    park_right: float = 0.7
    walk: tuple[float, float] = (1.8, 4.0)
    curb_h: tuple[float, float] = (0.11, 0.15)


def draw_street(rng: np.random.Generator, spec: StreetSpec = StreetSpec()) -> Street:
    """A street cross-section drawn from the ranges of ``spec`` (default: the drawn streets')."""
    return Street(
        lane_w=float(rng.uniform(*spec.lane_w)),
        n_left=int(rng.choice(spec.n_left[0], p=spec.n_left[1])),
        n_right=int(rng.choice(spec.n_right[0], p=spec.n_right[1])),
        park_left=bool(rng.random() < spec.park_left),
        park_right=bool(rng.random() < spec.park_right),
        walk_left=float(rng.uniform(*spec.walk)),
        walk_right=float(rng.uniform(*spec.walk)),
        curb_h=float(rng.uniform(*spec.curb_h)),
    )


def road_mesh(world, b: MeshBuilder, k0: int, k1: int) -> None:
    """The road surface of samples ``k0..k1`` (between the clamped edges) and its skirts to the ground."""
    P, ks = world.path, np.arange(k0, k1 + 1)
    L, R = -world.left_edge[ks], world.right_edge[ks]
    left, right = P.at(ks, L), P.at(ks, R)
    s = P.s[ks]
    tex = world.tx.index["asphalt"]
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
    for edge in (left, right):  # skirts down to the ground where no curb hides the edge
        low = edge.copy()
        low[:, 1] += GROUND_DROP + 0.1
        uv_top, uv_low = np.stack([s, np.zeros_like(s)], 1), np.stack([s, np.full_like(s, -0.35)], 1)
        b.quads(edge[:-1], edge[1:], low[1:], low[:-1], uv_top[:-1], uv_top[1:], uv_low[1:], uv_low[:-1],
                world.tx.index["curb"], tint=(0.7, 0.7, 0.7))


def sidewalk_mesh(world, b: MeshBuilder, k0: int, k1: int, side: int) -> None:
    """Curb and sidewalk of samples ``k0..k1`` on ``side`` (+1 right, -1 left), where they are clear."""
    st, P = world.street, world.path
    edge = st.right if side > 0 else st.left
    walk = st.walk_right if side > 0 else st.walk_left
    ks = np.arange(k0, k1 + 1)
    eff = world.right_edge[ks] if side > 0 else world.left_edge[ks]
    inner, outer = side * edge, side * (edge + walk)
    pts = np.concatenate([P.at(ks, np.full(len(ks), inner + side * 0.02)), P.at(ks, np.full(len(ks), outer))])
    clear = world.clear(pts, np.concatenate([ks, ks]), st.left, st.right, -0.05).reshape(2, -1).all(axis=0)
    rev = np.array([world.revisit(k) for k in ks])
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
    curb, walk_tex = world.tx.index["curb"], world.tx.index["sidewalk"]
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
