"""Street furniture and traffic: parked cars, trees and street lights, drawn per side and built per chunk.

Each kind has a ``draw_*`` function (numbers only, for the whole drive, from the side's generator)
and a ``*_mesh`` function that builds the objects of one chunk that keep clear of every pass
(`advo.pipeline.synth.world.World.accepted`). Sizes are those of real objects: cars 3.8-4.9 m long,
1.7-1.9 m wide, 1.35-1.6 m high (vans and SUVs up to 2.3 m); trees with 2.8-4.5 m trunks and 1.5-2.8 m crowns; poles 6-8 m.
"""
from __future__ import annotations

import math

import numpy as np

from advo.pipeline.synth.mesh import MeshBuilder, icosphere, planar_uv

_ICO = icosphere(1)
_ICO_VERTS, _ICO_FACES = np.unique(_ICO.reshape(-1, 3).round(9), axis=0, return_inverse=True)
_ICO_FACES = _ICO_FACES.reshape(-1, 3)
UP = np.array([0.0, -1.0, 0.0])  # world y points down

CAR_COLOURS = [(0.75, 0.76, 0.78), (0.12, 0.12, 0.13), (0.9, 0.9, 0.88), (0.55, 0.08, 0.07), (0.1, 0.18, 0.45),
               (0.35, 0.36, 0.38), (0.2, 0.32, 0.22), (0.6, 0.55, 0.45), (0.85, 0.7, 0.15)]


def draw_cars(rng: np.random.Generator, M: int, side: int, occupancy: tuple[float, float] = (0.3, 0.85)) -> list:
    """Cars parked along samples ``0..M-1`` in the parking lane of ``side``."""
    cars = []
    occ = rng.uniform(*occupancy)
    k = int(rng.integers(0, 8))
    while k < M - 3:
        length = float(rng.uniform(3.8, 4.9))
        if rng.random() < occ:
            cars.append(dict(
                k=k, side=side, length=length, width=float(rng.uniform(1.7, 1.9)),
                height=float(rng.uniform(1.35, 1.6)), colour=np.array(CAR_COLOURS[int(rng.integers(len(CAR_COLOURS)))]),
                shade=float(rng.uniform(0.85, 1.1)), cabin=float(rng.uniform(0.45, 0.65)),
                shift=float(rng.uniform(-0.15, 0.15)), u0=float(rng.uniform(0, 50))))
        k += int(math.ceil(length + rng.uniform(0.8, 5.0)))
    return cars


def draw_vans(rng: np.random.Generator, cars: list, share: float) -> None:
    """Make about ``share`` of ``cars`` vans or tall SUVs, in place: same footprint, 1.85-2.3 m high,
    a cabin over most of their length."""
    for car in cars:
        if rng.random() < share:
            car.update(height=float(rng.uniform(1.85, 2.3)), cabin=float(rng.uniform(0.72, 0.9)))


def draw_trees(rng: np.random.Generator, M: int, side: int, spacing: tuple[float, float] = (7, 15),
               off: tuple[float, float] = (0.6, 0.9)) -> list:
    """Trees along samples ``0..M-1``, ``off`` metres beyond the road edge of ``side``."""
    trees = []
    step = rng.uniform(*spacing)
    s = rng.uniform(0, step)
    while s < M - 2:
        trees.append(dict(
            k=int(s), side=side, off=float(rng.uniform(*off)), trunk=float(rng.uniform(2.8, 4.5)),
            radius=float(rng.uniform(1.5, 2.8)), tint=rng.uniform(0.85, 1.15, 3), seed=int(rng.integers(1 << 30))))
        s += step * rng.uniform(0.8, 1.25)
    return trees


def draw_poles(rng: np.random.Generator, M: int, side: int, spacing: tuple[float, float] = (25, 40)) -> list:
    """Street lights along samples ``0..M-1`` on ``side``, evenly spaced."""
    poles = []
    spacing = rng.uniform(*spacing)
    s = rng.uniform(0, spacing)
    while s < M - 2:
        poles.append(dict(k=int(s), side=side, height=float(rng.uniform(6.0, 8.0))))
        s += spacing
    return poles


def cars_mesh(world, b: MeshBuilder, cars: list) -> None:
    """Boxes (body, cabin, roof, wheels) of the ``cars`` that fit their parking lane."""
    st, P = world.street, world.path
    objs, probes = [], []
    for car in cars:
        k, side = car["k"], car["side"]
        eff = world.right_edge[k] if side > 0 else world.left_edge[k]
        if eff < (st.right if side > 0 else st.left) - 1e-9:
            continue  # the road is pulled in here (tight turn): no parking lane
        drive = st.drive_right if side > 0 else st.drive_left
        centre = P.at(k, side * (drive + 1.15 + car["shift"]))
        hl, hw = car["length"] / 2, car["width"] / 2
        corners = np.array([centre + P.t[k] * a * hl + P.r[k] * c * hw for a in (-1, 0, 1) for c in (-1, 1)])
        objs.append(dict(car, centre=centre))
        probes.append(corners)
    cars = world.accepted(objs, probes, st.left, st.right, 0.0)
    if not cars:
        return
    paint, glass, tyre = world.tx.index["paint"], world.tx.index["glass"], world.tx.index["tyre"]
    up = UP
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


def trees_mesh(world, b: MeshBuilder, trees: list) -> None:
    """Trunks (boxes) and knobbly icosphere crowns of the clear ``trees``."""
    trees = _clear_beside_kerb(world, trees, lambda tree: tree["off"], 0.3)
    if not trees:
        return
    P, up = world.path, UP
    bark, leaves = world.tx.index["bark"], world.tx.index["leaves"]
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


def poles_mesh(world, b: MeshBuilder, poles: list) -> None:
    """Street lights (mast, arm, lamp head) of the clear ``poles``."""
    poles = _clear_beside_kerb(world, poles, lambda pole: 0.35, 0.2)
    if not poles:
        return
    P, up = world.path, UP
    metal = world.tx.index["metal"]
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


def _clear_beside_kerb(world, items: list, offset, margin: float) -> list:
    """``items`` (dicts with ``k``, ``side``) based ``offset(item)`` metres beyond their side's kerb, as dicts with
    ``base`` (3,), keeping those clear of every pass of the drive (``world.accepted`` at ``margin``)."""
    st, P = world.street, world.path
    objs = [dict(item, base=P.at(item["k"], item["side"] * ((st.right if item["side"] > 0 else st.left) + offset(item))))
            for item in items]
    return world.accepted(objs, [o["base"][None] for o in objs], st.left, st.right, margin)
