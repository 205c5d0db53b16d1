"""More texture generators per material, for the scene families: house walls, lawns, meadows, fields,
gravel shoulders, paving stones and worn asphalt.

Each generator ``f(rng) -> (S,S,3) float32`` in [0, 1] is periodic like those of
`advo.pipeline.synth.textures` (same size, texel size and macro modulation as the material it
stands in for), so any of them can serve that material. `pick_designs` chooses one per material
for a drive.
"""
from __future__ import annotations

import numpy as np

from advo.pipeline.synth import textures as tx
from advo.pipeline.synth.textures import S, _rgb, _smoothstep, fnoise


def lawn(rng):
    """Mown grass: fine green speckle, darker and yellowed patches."""
    base = np.array([rng.uniform(0.2, 0.3), rng.uniform(0.36, 0.5), rng.uniform(0.1, 0.18)], np.float32)
    g = 1 + 0.18 * fnoise(rng, 0.3, fmin=40) + 0.1 * fnoise(rng, 1.6)
    dry = _smoothstep(fnoise(rng, 2.4), 0.6, 1.6)[..., None]
    col = base * g[..., None] * (1 - dry) + np.array([0.42, 0.4, 0.2], np.float32) * g[..., None] * dry
    return np.clip(col, 0, 1).astype(np.float32)


def meadow(rng):
    """Long grass with flowers and bare spots."""
    col = lawn(rng) * (1 + 0.15 * fnoise(rng, 1.0, fmin=4))[..., None]
    flowers = rng.random((S, S)) < rng.uniform(0.002, 0.01)
    tint = np.array([[0.9, 0.85, 0.3], [0.9, 0.9, 0.9], [0.7, 0.3, 0.6]][int(rng.integers(3))], np.float32)
    col = np.where(flowers[..., None], tint, col)
    return np.clip(col, 0, 1).astype(np.float32)


def field(rng):
    """Crop rows or ploughed furrows: stripes along one texture axis, in crop or soil colours."""
    rows = int(rng.choice([8, 12, 16, 24]))  # rows per period
    iu = np.arange(S)[None, :].repeat(S, 0)
    phase = np.cos(2 * np.pi * iu * rows / S + 0.6 * fnoise(rng, 2.0, fmax=4))
    crop = np.array([[0.55, 0.5, 0.22], [0.25, 0.42, 0.12], [0.4, 0.3, 0.2], [0.62, 0.56, 0.3]][int(rng.integers(4))],
                    np.float32) * rng.uniform(0.9, 1.1, 3).astype(np.float32)
    soil = np.array([0.33, 0.26, 0.18], np.float32) * rng.uniform(0.85, 1.15)
    m = _smoothstep(phase + 0.3 * fnoise(rng, 0.5, fmin=20), -0.4, 0.6)[..., None]
    col = m * crop + (1 - m) * soil
    return np.clip(col * (1 + 0.08 * fnoise(rng, 1.5))[..., None], 0, 1).astype(np.float32)


def gravel(rng):
    """A gravel shoulder: grey-brown grit with pebbles."""
    g = rng.uniform(0.4, 0.55) + 0.05 * fnoise(rng, 1.0) + 0.08 * fnoise(rng, 0.0, fmin=40)
    g += (rng.random((S, S)) < 0.04) * rng.uniform(-0.12, 0.12, (S, S))
    return _rgb(g, (1.05, 1.0, 0.9))


def pavers(rng):
    """Paving stones in running bond, joints darker, per-stone brightness."""
    iu, iv = np.meshgrid(np.arange(S), np.arange(S))
    n_rows, n_cols = int(rng.choice([16, 20, 32])), int(rng.choice([8, 10, 16]))
    row = iv * n_rows // S
    col = (iu + (row % 2) * (S // (2 * n_cols))) * n_cols // S % n_cols
    stone = rng.normal(0, 0.05, (n_rows, n_cols))[row, col]
    eu = ((iu + (row % 2) * (S // (2 * n_cols))) * n_cols) % S < n_cols
    ev = (iv * n_rows) % S < n_rows
    g = rng.uniform(0.45, 0.62) + stone + 0.03 * fnoise(rng, 1.0)
    g = np.where(eu | ev, g * 0.6, g)
    colour = [(1.0, 1.0, 1.0), (1.12, 0.88, 0.75), (0.95, 0.97, 1.0)][int(rng.integers(3))]
    return _rgb(g, colour).astype(np.float32)


def worn_asphalt(rng):
    """Older asphalt: lighter, with patches of repair and a polished wheel track."""
    img = tx.asphalt(rng)
    patch = _smoothstep(fnoise(rng, 2.2), 0.5, 0.9)[..., None]
    light = rng.uniform(1.1, 1.35)
    return np.clip(img * (1 + (light - 1) * (1 - patch)) - 0.04 * patch, 0, 1).astype(np.float32)


HOUSE_COLOURS = [(0.92, 0.9, 0.84), (0.86, 0.8, 0.66), (0.7, 0.76, 0.8), (0.78, 0.62, 0.5), (0.62, 0.68, 0.56),
                 (0.9, 0.86, 0.7), (0.55, 0.33, 0.26)]


def house(rng):
    """A house wall, 10.24 m square like `textures.facade` (3 floors of 3.41 m): siding boards, plaster
    or brick, 3-4 window bays of white-framed windows, some with shutters."""
    texel = tx.MATERIALS["facade"][0]
    iu, iv = np.meshgrid(np.arange(S), np.arange(S))
    u, v = iu * texel, iv * texel
    colour = np.array(HOUSE_COLOURS[int(rng.integers(len(HOUSE_COLOURS)))], np.float32) * rng.uniform(0.9, 1.1, 3)
    g = 1 + 0.04 * fnoise(rng, 1.6) + 0.03 * fnoise(rng, 0.3, fmin=30)
    kind = int(rng.integers(3))  # siding, plaster, brick
    if kind == 0:
        board = rng.uniform(0.15, 0.25)
        g = g * (0.82 + 0.18 * (np.mod(v, board) / board))
    elif kind == 2:
        row = np.floor(v / 0.075).astype(int)
        brick = (row * 131 + np.floor((u + (row % 2) * 0.12) / 0.24).astype(int)) % 509
        g = g * (1 + rng.normal(0, 0.07, 509).astype(np.float32)[brick])
        g = np.where((np.mod(v, 0.075) < texel) | (np.mod(u + (row % 2) * 0.12, 0.24) < texel), g * 0.75, g)
    wall = colour * g[..., None]
    bays, fh = int(rng.choice([3, 4])), S * texel / 3
    bw = S * texel / bays
    ww, wh, sill = rng.uniform(0.9, 1.4), rng.uniform(1.1, 1.5), rng.uniform(0.8, 1.0)
    fu, fv = np.mod(u, bw) - (bw - ww) / 2, np.mod(v, fh) - sill
    inside = (fu >= 0) & (fu < ww) & (fv >= 0) & (fv < wh)
    frame = inside & ((fu < 0.07) | (fu > ww - 0.07) | (fv < 0.07) | (fv > wh - 0.07) | (np.abs(fu - ww / 2) < 0.03))
    shade = (0.7 + 0.4 * fv / wh) * (1 + 0.1 * fnoise(rng, 1.2))
    glass = np.array([0.2, 0.24, 0.3], np.float32) * shade[..., None]
    img = np.where(inside[..., None], glass, wall)
    img = np.where(frame[..., None], np.float32(0.9) * g[..., None], img)
    if rng.random() < 0.4:  # shutters beside the windows
        tint = np.array([[0.2, 0.3, 0.2], [0.35, 0.2, 0.15], [0.25, 0.3, 0.4]][int(rng.integers(3))], np.float32)
        shutter = (fv >= 0) & (fv < wh) & (((fu < 0) & (fu > -0.45)) | ((fu >= ww) & (fu < ww + 0.45)))
        img = np.where(shutter[..., None], tint * g[..., None], img)
    return np.clip(img, 0, 1).astype(np.float32)


DESIGNS = {"house": house, "lawn": lawn, "meadow": meadow, "field": field, "gravel": gravel, "pavers": pavers,
           "worn_asphalt": worn_asphalt}


def design(name: str):
    """A generator by name: one of `DESIGNS` or a base material's own (`textures.DESIGNS`)."""
    return DESIGNS[name] if name in DESIGNS else tx.DESIGNS[name]


def pick_designs(rng: np.random.Generator, choices: dict) -> dict:
    """Material -> generator, one of each material's ``choices`` (names), in sorted material order."""
    return {m: design(names[int(rng.integers(len(names)))]) for m, names in sorted(choices.items())}
