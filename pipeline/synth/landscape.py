"""What lies beside roads outside town: hedges, guard rails, embankments, tree lines and woods.

Scene families (`advo.pipeline.synth.families`) switch these on; each kind has a ``draw_*`` function
(numbers only, for the whole drive, from a generator of its own, so families without it draw the
same as before) and, where it is not a tree, a ``*_mesh`` function that builds one chunk's pieces
that keep clear of every pass (`advo.pipeline.synth.world.World.accepted`). Trees of tree lines and
woods are `advo.pipeline.synth.props` trees (built by `props.trees_mesh`) set further back.

Lengths along the path are in samples (metres); lateral offsets ``off`` are metres beyond the outer
edge of the sidewalk or shoulder (``street.right + street.walk_right`` on the right). Long features
are drawn in pieces of at most `PIECE` samples, so a clash removes a piece and not the whole feature.
"""
from __future__ import annotations

import numpy as np

from advo.pipeline.synth.mesh import MeshBuilder

PIECE = 16  # samples per piece of a hedge, guard rail or embankment


def _pieces(ka: int, kb: int) -> list[tuple[int, int]]:
    return [(a, min(a + PIECE, kb)) for a in range(ka, kb, PIECE) if min(a + PIECE, kb) - a >= 2]


def _outer(street, side: int) -> float:
    """Metres from the path to the outer edge of the sidewalk (or shoulder) on ``side``."""
    return (street.right + street.walk_right) if side > 0 else (street.left + street.walk_left)


def prism(world, b: MeshBuilder, ks: np.ndarray, l0: float, l1: float, lo: float, hi: float, tex: int,
          tint=(1.0, 1.0, 1.0)) -> None:
    """A solid along samples ``ks`` between lateral offsets ``l0 < l1`` (metres right of the path) and
    ``lo < hi`` metres above the road: top, both long sides and the two end caps."""
    P = world.path
    s = P.s[ks]
    n = len(ks)
    corner = {(l, h): P.at(ks, np.full(n, l), up=h) for l in (l0, l1) for h in (lo, hi)}
    a, c = slice(0, -1), slice(1, None)
    faces = (((l0, hi), (l1, hi), (l0, l1)), ((l0, lo), (l0, hi), (lo, hi)), ((l1, lo), (l1, hi), (lo, hi)))
    for (p0, p1, (v0, v1)) in faces:
        A, B = corner[p0], corner[p1]
        w0, w1 = np.full(n - 1, v0), np.full(n - 1, v1)
        b.quads(A[a], A[c], B[c], B[a], np.stack([s[a], w0], 1), np.stack([s[c], w0], 1), np.stack([s[c], w1], 1),
                np.stack([s[a], w1], 1), tex, tint=tint)
    for e in (0, n - 1):
        b.quads(corner[(l0, lo)][e], corner[(l1, lo)][e], corner[(l1, hi)][e], corner[(l0, hi)][e],
                (l0, lo), (l1, lo), (l1, hi), (l0, hi), tex, tint=tint)


# ------------------------------------------------------------------------------------------ hedges
def draw_hedges(rng: np.random.Generator, lots: list, share: float) -> list:
    """Hedges along the street front of about ``share`` of ``lots`` (a gap for the driveway), in pieces."""
    out = []
    for lot in lots:
        if rng.random() >= share:
            continue
        drive = int(rng.integers(3, 6))
        off, thick = float(rng.uniform(0.3, 1.0)), float(rng.uniform(0.5, 0.9))
        height, tint = float(rng.uniform(0.8, 1.7)), rng.uniform(0.55, 0.85, 3)
        for a, b in _pieces(lot["ka"] + drive, lot["kb"]):
            out.append(dict(k=(a + b) // 2, ka=a, kb=b, side=lot["side"], off=off, thick=thick, height=height,
                            tint=tint))
    return out


def _lateral(street, piece: dict, start: float, width: float) -> tuple[float, float]:
    """Signed lateral span (l0 < l1) ``start .. start + width`` metres beyond the outer edge."""
    side, base = piece["side"], _outer(street, piece["side"]) + start
    return (base, base + width) if side > 0 else (-(base + width), -base)


def _probes(world, piece: dict, l0: float, l1: float) -> np.ndarray:
    ks = np.arange(piece["ka"], piece["kb"] + 1)
    P = world.path
    return np.concatenate([P.at(ks, np.full(len(ks), l0)), P.at(ks, np.full(len(ks), l1))])


def _clear_pieces(world, pieces: list, span) -> list:
    st = world.street
    spans = [span(p) for p in pieces]
    ok = world.accepted([dict(p, span=sp) for p, sp in zip(pieces, spans)],
                        [_probes(world, p, *sp) for p, sp in zip(pieces, spans)],
                        st.left + st.walk_left, st.right + st.walk_right, 0.1)
    return ok


def hedges_mesh(world, b: MeshBuilder, hedges: list) -> None:
    """Box hedges (leaves texture, darker tint) of the clear ``hedges``."""
    st, leaves = world.street, world.tx.index["leaves"]
    for h in _clear_pieces(world, hedges, lambda p: _lateral(st, p, p["off"], p["thick"])):
        prism(world, b, np.arange(h["ka"], h["kb"] + 1), *h["span"], -0.3, h["height"], leaves, tint=h["tint"])


# ------------------------------------------------------------------------------------- guard rails
def draw_rails(rng: np.random.Generator, M: int, side: int, share: float) -> list:
    """Guard rails along about ``share`` of the drive on ``side``: stretches of 40-300 m, in pieces."""
    out, k = [], int(rng.integers(0, 50))
    while k < M - 2:
        length = int(rng.uniform(40, 300))
        if rng.random() < share:
            off = float(rng.uniform(0.2, 0.6))
            for a, b in _pieces(k, min(k + length, M - 1)):
                out.append(dict(k=(a + b) // 2, ka=a, kb=b, side=side, off=off))
        k += length + int(rng.uniform(10, 80))
    return out


def rails_mesh(world, b: MeshBuilder, rails: list) -> None:
    """Guard rails of the clear ``rails``: a beam 0.5-0.8 m above the road on posts every 2 m."""
    st, P, metal = world.street, world.path, world.tx.index["metal"]
    up = np.array([0.0, -1.0, 0.0])
    C, X, Hf = [], [], []
    for r in _clear_pieces(world, rails, lambda p: _lateral(st, p, p["off"], 0.12)):
        ks = np.arange(r["ka"], r["kb"] + 1)
        l0, l1 = r["span"]
        prism(world, b, ks, l0, l1, 0.5, 0.8, metal)
        for k in ks[::2]:
            C.append(P.at(k, 0.5 * (l0 + l1) + 0.1 * np.sign(l0)) + up * 0.3)
            X.append(np.stack([P.t[k], up, P.r[k]], 1))
            Hf.append((0.05, 0.5, 0.05))
    if C:
        n = len(C)
        b.boxes(np.array(C), np.array(X), np.array(Hf), np.full((n, 6), metal), np.full((n, 3), 0.8), np.zeros((n, 2)))


# ------------------------------------------------------------------------------------- embankments
def draw_embankments(rng: np.random.Generator, M: int, side: int, share: float) -> list:
    """Earth banks rising beside the road along about ``share`` of the drive on ``side``: stretches of
    30-200 m, 1-4 m high, slopes 3-8 m wide, in pieces."""
    out, k = [], int(rng.integers(0, 80))
    while k < M - 2:
        length = int(rng.uniform(30, 200))
        if rng.random() < share:
            bank = dict(off=float(rng.uniform(0.8, 2.0)), rise=float(rng.uniform(1.0, 4.0)),
                        width=float(rng.uniform(3.0, 8.0)), top=float(rng.uniform(2.0, 6.0)))
            for a, b in _pieces(k, min(k + length, M - 1)):
                out.append(dict(bank, k=(a + b) // 2, ka=a, kb=b, side=side))
        k += length + int(rng.uniform(20, 150))
    return out


def embankments_mesh(world, b: MeshBuilder, banks: list) -> None:
    """Slope, flat top and back slope (ground texture) of the clear ``banks``."""
    st, P, ground = world.street, world.path, world.tx.index["ground"]
    a, c = slice(0, -1), slice(1, None)
    for e in _clear_pieces(world, banks, lambda p: _lateral(st, p, p["off"], 1.5 * p["width"] + p["top"])):
        ks = np.arange(e["ka"], e["kb"] + 1)
        n, side, base = len(ks), e["side"], _outer(st, e["side"]) + e["off"]
        profile = ((0.0, -0.3), (e["width"], e["rise"]), (e["width"] + e["top"], e["rise"]),
                   (1.5 * e["width"] + e["top"], -0.3))  # (metres out, metres up)
        rows = [P.at(ks, np.full(n, side * (base + d)), up=h) for d, h in profile]
        for i in range(len(rows) - 1):
            A, B = (rows[i], rows[i + 1]) if side > 0 else (rows[i + 1], rows[i])
            b.quads(A[a], A[c], B[c], B[a], A[a][:, [0, 2]], A[c][:, [0, 2]], B[c][:, [0, 2]], B[a][:, [0, 2]], ground)


# ------------------------------------------------------------------------------ tree lines and woods
def _tree(rng: np.random.Generator, k: int, side: int, off: float, trunk, radius) -> dict:
    return dict(k=int(k), side=side, off=float(off), trunk=float(rng.uniform(*trunk)),
                radius=float(rng.uniform(*radius)), tint=rng.uniform(0.75, 1.15, 3), seed=int(rng.integers(1 << 30)))


def draw_woods(rng: np.random.Generator, M: int, side: int, walk: float, shares: tuple[float, float]) -> list:
    """Trees (`props` descriptors, ``off`` beyond the road edge) of tree lines and woods on ``side``:
    stretches of 40-250 m are open field, a tree line 10-30 m out, or a wood from 12-40 m out and
    15-40 m deep (never beyond 80 m), with probabilities ``shares`` = (tree line, wood)."""
    out, k = [], int(rng.integers(0, 30))
    while k < M - 2:
        length, pick = int(rng.uniform(40, 250)), rng.random()
        end = min(k + length, M - 2)
        if pick < shares[0]:
            off, s = rng.uniform(10, 30), k + rng.uniform(0, 6)
            while s < end:
                out.append(_tree(rng, s, side, walk + off + rng.uniform(-1.5, 1.5), (2.5, 5.0), (1.6, 3.2)))
                s += rng.uniform(4, 9)
        elif pick < shares[0] + shares[1]:
            near = rng.uniform(12, 40)
            far = min(near + rng.uniform(15, 40), 80.0)
            step = rng.uniform(5, 8)
            for row in np.arange(near, far, step):
                s = k + rng.uniform(0, step)
                while s < end:
                    out.append(_tree(rng, s, side, walk + row + rng.uniform(-2, 2), (3.0, 7.0), (2.0, 3.8)))
                    s += step * rng.uniform(0.7, 1.3)
        k += length
    return out


def draw_garden_trees(rng: np.random.Generator, M: int, side: int, walk: float, spacing: tuple[float, float]) -> list:
    """Trees on the lawns between the sidewalk and the houses, 1.5-3.5 m beyond the sidewalk."""
    out, s = [], rng.uniform(0, spacing[1])
    while s < M - 2:
        out.append(_tree(rng, s, side, walk + rng.uniform(1.5, 3.5), (2.0, 4.0), (1.2, 2.2)))
        s += rng.uniform(*spacing)
    return out
