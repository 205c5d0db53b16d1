"""Buildings along the street: lots drawn per side of the drive, built as blocks of facades and roofs.

A lot (`draw_lots`, ranges of a `LotStyle`; by default 8-28 path samples = metres) on one side holds
a front block (by default 2-7 floors, set back behind the sidewalk, one of the seeded facade styles
with a tint) and often a second, usually taller row behind it; `draw_shops` gives some front rows a
shop front. `buildings_mesh` builds the blocks of one chunk's lots whose
footprints keep clear of every pass (`advo.pipeline.synth.world.World.accepted`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from advo.pipeline.synth.mesh import MeshBuilder

FLOOR = 10.24 / 3  # facade texture floor height (3 floors per 10.24 m texture)
SETBACK = (0.3, 4.0)  # metres behind the sidewalk where drawn streets put the building fronts
SHOP_H = (3.0, 4.2)  # metres: height of a shop front's glazing


@dataclass(frozen=True)
class LotStyle:
    """Ranges lots are drawn from: share of lots built, lot width and empty gaps (path samples =
    metres), setback behind the sidewalk, block depth (m) and floors (integers, high exclusive) of
    the front row; chance, gap, depth and floors of a second row behind it."""

    density: tuple[float, float] = (0.65, 0.95)
    width: tuple[float, float] = (8, 28)
    gap: tuple[float, float] = (3, 14)
    setback: tuple[float, float] = SETBACK
    depth: tuple[float, float] = (8, 16)
    floors: tuple[int, int] = (2, 8)
    back_p: float = 0.6
    back_gap: tuple[float, float] = (2, 12)
    back_depth: tuple[float, float] = (10, 20)
    back_floors: tuple[int, int] = (3, 10)


def draw_lots(rng: np.random.Generator, M: int, side: int, style: LotStyle, n_styles: int) -> list:
    """Lots along samples ``0..M-1`` on ``side``: dicts with their first/last sample (ka, kb), setback,
    depth, floors, parapet, facade style and tint, texture offset and an optional back row."""
    lots = []
    density = rng.uniform(*style.density)  # share of lots with a building
    k = int(rng.integers(0, 10))
    while k < M - 2:
        if rng.random() < density:
            width = int(rng.uniform(*style.width))
            lot = dict(ka=k, kb=min(k + width, M - 1), side=side,
                       setback=float(rng.uniform(*style.setback)), depth=float(rng.uniform(*style.depth)),
                       floors=int(rng.integers(*style.floors)), parapet=float(rng.uniform(0.2, 1.0)),
                       style=int(rng.integers(n_styles)), tint=rng.uniform(0.9, 1.1, 3),
                       u0=float(rng.uniform(0, 100)), back=None, shop=None)
            if rng.random() < style.back_p:  # a second row behind, usually taller
                lot["back"] = dict(gap=float(rng.uniform(*style.back_gap)), depth=float(rng.uniform(*style.back_depth)),
                                   floors=int(rng.integers(*style.back_floors)), style=int(rng.integers(n_styles)),
                                   tint=rng.uniform(0.9, 1.1, 3), u0=float(rng.uniform(0, 100)))
            lots.append(lot)
            k += width + int(rng.integers(0, 2))
        else:
            k += int(rng.uniform(*style.gap))
    return lots


def draw_shops(rng: np.random.Generator, lots: list, share: float) -> None:
    """Give about ``share`` of ``lots`` a shop front (glazing and a sign band on the front row's ground
    floor), in place."""
    for lot in lots:
        if rng.random() < share:
            lot["shop"] = dict(height=float(rng.uniform(*SHOP_H)), sign=float(rng.uniform(0.5, 0.9)),
                               tint=rng.uniform(0.6, 1.2, 3), glass=float(rng.uniform(0.7, 1.3)))


def lot_reach(street, lot: dict) -> float:
    """Metres from the path to the far side of ``lot``'s last row."""
    edge = (street.right + street.walk_right) if lot["side"] > 0 else (street.left + street.walk_left)
    far = edge + lot["setback"] + lot["depth"]
    if lot["back"] is not None:
        far += lot["back"]["gap"] + lot["back"]["depth"]
    return far


def _blocks(world, lots: list) -> tuple[list, list]:
    """Candidate blocks (front and back rows) of ``lots`` and their clearance probe points."""
    st, P = world.street, world.path
    blocks, probes = [], []
    for lot in lots:
        side = lot["side"]
        ks = np.arange(lot["ka"], lot["kb"] + 1)
        if len(ks) < 3 or any(world.revisit(k) for k in ks[::4]):
            continue
        front = ((st.right + st.walk_right) if side > 0 else (st.left + st.walk_left)) + lot["setback"]
        rows = [(front, lot["depth"], lot["floors"], lot["parapet"], lot["style"], lot["tint"], lot["u0"],
                 lot.get("shop"))]
        back = lot["back"]
        if back is not None:
            rows.append((front + lot["depth"] + back["gap"], back["depth"], back["floors"], 0.5,
                         back["style"], back["tint"], back["u0"], None))
        for front_l, depth, floors, parapet, style, tint, u0, shop in rows:
            F = P.at(ks, np.full(len(ks), side * front_l))
            B = P.at(ks, np.full(len(ks), side * (front_l + depth)))
            step_f = np.linalg.norm(np.diff(F[:, [0, 2]], axis=0), axis=1)
            step_b = np.linalg.norm(np.diff(B[:, [0, 2]], axis=0), axis=1)
            if step_f.min() < 0.25 or step_b.min() < 0.25:  # a polyline that bunches up (fold)
                continue
            blocks.append(dict(k=int(ks[len(ks) // 2]), ks=ks, F=F, B=B, sf=step_f, sb=step_b, depth=depth,
                               floors=floors, parapet=parapet, style=style, tint=tint, u0=u0, shop=shop,
                               S=P.at(ks, np.full(len(ks), side * (front_l - 0.06)))))
            probes.append(np.concatenate([F, B, 0.5 * (F[:-1] + F[1:]), 0.5 * (B[:-1] + B[1:])]))
    return blocks, probes


def buildings_mesh(world, b: MeshBuilder, lots: list) -> None:
    """The blocks of ``lots`` (front row and second row), clearance checked in one query."""
    st, P = world.street, world.path
    band = (st.left + st.walk_left, st.right + st.walk_right)
    blocks = world.accepted(*_blocks(world, lots), band[0], band[1], 0.15)
    if not blocks:
        return
    walls, roofs = [[] for _ in range(8)], [[] for _ in range(4)]
    wtex, wtint = [], []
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
            wtex.append(np.full(len(A), world.tx.facade_ids[blk["style"]]))
            wtint.append(np.broadcast_to(blk["tint"], (len(A), 3)))
        for lst, val in zip(roofs, (Ft[a], Ft[c], Bt[c], Bt[a])):
            lst.append(val)
    b.quads(*[np.concatenate(x) for x in walls], np.concatenate(wtex), tint=np.concatenate(wtint))
    R = [np.concatenate(x) for x in roofs]
    b.quads(*R, *[r[:, [0, 2]] for r in R], world.tx.index["roof"])
    for blk in blocks:
        if blk["shop"] is not None:
            _shop_front(world, b, blk)


def _shop_front(world, b: MeshBuilder, blk: dict) -> None:
    """Shop glazing from the pavement to the shop's height and a sign band above it, a few cm in
    front of the facade (``blk["S"]``, the polyline in front of its front wall)."""
    shop, S = blk["shop"], blk["S"]
    y = world.path.p[blk["ks"], 1]
    u = blk["u0"] + np.concatenate([[0.0], np.cumsum(blk["sf"])])
    a, c = slice(0, -1), slice(1, None)
    for lo, hi, tex, tint in ((0.0, shop["height"], "glass", np.full(3, shop["glass"])),
                              (shop["height"], shop["height"] + shop["sign"], "paint", shop["tint"])):
        bot, top = S.copy(), S.copy()
        bot[:, 1], top[:, 1] = y - lo, y - hi
        b.quads(bot[a], bot[c], top[c], top[a], np.stack([u[a], np.full(len(u) - 1, lo)], 1),
                np.stack([u[c], np.full(len(u) - 1, lo)], 1), np.stack([u[c], np.full(len(u) - 1, hi)], 1),
                np.stack([u[a], np.full(len(u) - 1, hi)], 1), world.tx.index[tex], tint=tint)
