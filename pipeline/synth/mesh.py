"""Triangle soups with per-triangle shading attributes: what the world hands to the ray caster.

A `Mesh` is ``verts`` (3T, 3) float32 (triangle t = rows 3t..3t+2) and ``attr`` (T, NATTR) float32,
one row per triangle: texture id, shading kind, RGB tint and the (u, v) texture coordinates (metres)
of its three corners as ``u0 v0 du1 dv1 du2 dv2`` (corner 0 plus the offsets of corners 1 and 2, so
a hit at barycentric (a, b) has ``uv = uv0 + a*duv1 + b*duv2``, Embree's convention).

Texture coordinates are wrapped per triangle by a whole number of `UV_PERIOD` (a multiple of every
texture's period), which keeps them small enough for float32 without changing what is sampled.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TEX, KIND, TINT, UV = 0, 1, slice(2, 5), slice(5, 11)
NATTR = 11
KIND_PLAIN, KIND_ROAD = 0, 1
FACES = ("front", "back", "right", "left", "top", "bottom")
UV_PERIOD = 153.6  # metres: common multiple of all texture periods (256 texels x 1/1.5/2/4/5 cm) and the macro map


@dataclass(frozen=True)
class Mesh:
    verts: np.ndarray  # (3T, 3) float32
    attr: np.ndarray  # (T, NATTR) float32

    def __len__(self) -> int:
        return len(self.attr)

    @property
    def bbox(self) -> np.ndarray:
        """(2, 3) min and max corner (zeros for an empty mesh)."""
        if not len(self.verts):
            return np.zeros((2, 3))
        return np.stack([self.verts.min(axis=0), self.verts.max(axis=0)]).astype(np.float64)

    @staticmethod
    def concat(meshes: list["Mesh"]) -> "Mesh":
        meshes = [m for m in meshes if len(m)]
        if not meshes:
            return Mesh(np.zeros((0, 3), np.float32), np.zeros((0, NATTR), np.float32))
        return Mesh(np.concatenate([m.verts for m in meshes]), np.concatenate([m.attr for m in meshes]))


class MeshBuilder:
    """Collects triangles and quads (vectorised: n at a time) into a `Mesh`."""

    def __init__(self):
        self._tris: list[np.ndarray] = []
        self._uv: list[np.ndarray] = []
        self._attr: list[np.ndarray] = []

    def tris(self, P: np.ndarray, uv: np.ndarray, tex, kind=KIND_PLAIN, tint=(1.0, 1.0, 1.0)) -> None:
        """``P`` (n,3,3) corners, ``uv`` (n,3,2) metres; ``tex``/``kind`` scalar or (n,), ``tint`` (3,) or (n,3)."""
        P = np.asarray(P, dtype=np.float64).reshape(-1, 3, 3)
        n = len(P)
        if not n:
            return
        a = np.zeros((n, 5), np.float64)
        a[:, 0] = tex
        a[:, 1] = kind
        a[:, 2:5] = np.broadcast_to(np.asarray(tint, dtype=np.float64), (n, 3))
        self._tris.append(P)
        self._uv.append(np.asarray(uv, dtype=np.float64).reshape(n, 3, 2))
        self._attr.append(a)

    def quads(self, A, B, C, D, uvA, uvB, uvC, uvD, tex, kind=KIND_PLAIN, tint=(1.0, 1.0, 1.0)) -> None:
        """Quads with corners A, B, C, D in order around the edge, each (n,3); uv* (n,2)."""
        A, B, C, D = (np.asarray(x, dtype=np.float64).reshape(-1, 3) for x in (A, B, C, D))
        n = len(A)
        if not n:
            return
        P = np.empty((2 * n, 3, 3))
        P[:n, 0], P[:n, 1], P[:n, 2], P[n:, 0], P[n:, 1], P[n:, 2] = A, B, C, A, C, D
        uv = np.empty((2 * n, 3, 2))
        uv[:n, 0], uv[:n, 1], uv[:n, 2], uv[n:, 0], uv[n:, 1], uv[n:, 2] = uvA, uvB, uvC, uvA, uvC, uvD
        a = np.empty((2 * n, 5))
        a[:, 0] = np.tile(np.broadcast_to(tex, (n,)), 2)
        a[:, 1] = np.tile(np.broadcast_to(kind, (n,)), 2)
        a[:, 2:5] = np.tile(np.broadcast_to(np.asarray(tint, dtype=np.float64), (n, 3)), (2, 1))
        self._tris.append(P)
        self._uv.append(uv)
        self._attr.append(a)

    def box(self, centre, axes, half, tex, tint=(1.0, 1.0, 1.0), uv_offset=(0.0, 0.0), faces=None) -> None:
        """One oriented box (see `boxes`); ``tex`` one id or a dict face name -> id (a face missing
        from the dict is left out), ``faces`` an optional subset of `FACES` to build."""
        ids = [tex.get(f, -1) if isinstance(tex, dict) else tex for f in FACES]
        if faces is not None:
            ids = [t if f in faces else -1 for f, t in zip(FACES, ids)]
        self.boxes(np.asarray(centre, dtype=np.float64)[None], np.asarray(axes, dtype=np.float64)[None],
                   np.asarray(half, dtype=np.float64)[None], np.array([ids]), np.asarray(tint, dtype=np.float64)[None],
                   np.asarray(uv_offset, dtype=np.float64)[None])

    def boxes(self, centres, axes, half, tex, tint, uv_offset) -> None:
        """n oriented boxes at once: ``centres`` (n,3); ``axes`` (n,3,3), columns = unit (along, up,
        across) directions in the world; ``half`` (n,3) half sizes along them; ``tex`` (n,6) texture id
        per face in `FACES` order (-1: no face); ``tint`` (n,3); ``uv_offset`` (n,2). Face UVs are
        face-local metres ('front' is +along)."""
        c = np.asarray(centres, dtype=np.float64)
        if not len(c):
            return
        ax = np.asarray(axes, dtype=np.float64)
        h = np.asarray(half, dtype=np.float64)
        a, up, x = ax[:, :, 0], ax[:, :, 1], ax[:, :, 2]
        h0, h1, h2 = h[:, 0:1], h[:, 1:2], h[:, 2:3]
        off = np.stack([a * h0, -a * h0, x * h2, -x * h2, up * h1, -up * h1], 1)  # (n,6,3)
        ua = np.stack([x, -x, -a, a, a, a], 1)
        va = np.stack([up, up, up, up, x, -x], 1)
        uh = np.concatenate([h2, h2, h0, h0, h0, h0], 1)  # (n,6)
        vh = np.concatenate([h1, h1, h1, h1, h2, h2], 1)
        tex = np.broadcast_to(np.asarray(tex), (len(c), 6))
        keep = tex >= 0
        fc = (c[:, None, :] + off)[keep]
        U = (ua * uh[..., None])[keep]
        V = (va * vh[..., None])[keep]
        du = np.broadcast_to(np.asarray(uv_offset, dtype=np.float64)[:, None, :], (len(c), 6, 2))[keep]
        uh2, vh2 = 2 * uh[keep], 2 * vh[keep]
        tint = np.broadcast_to(np.asarray(tint, dtype=np.float64)[:, None, :], (len(c), 6, 3))[keep]
        uv0 = du
        uv1 = du + np.stack([uh2, 0 * uh2], 1)
        uv2 = du + np.stack([uh2, vh2], 1)
        uv3 = du + np.stack([0 * uh2, vh2], 1)
        self.quads(fc - U - V, fc + U - V, fc + U + V, fc - U + V, uv0, uv1, uv2, uv3, tex[keep], tint=tint)

    def build(self) -> Mesh:
        if not self._tris:
            return Mesh(np.zeros((0, 3), np.float32), np.zeros((0, NATTR), np.float32))
        P = np.concatenate(self._tris)
        uv = np.concatenate(self._uv)
        base = np.concatenate(self._attr)
        lo = uv.min(axis=1, keepdims=True)  # (n,1,2)
        shift = np.where(np.abs(lo) >= UV_PERIOD, np.floor(lo / UV_PERIOD) * UV_PERIOD, 0.0)
        uv = uv - shift
        attr = np.empty((len(P), NATTR), np.float32)
        attr[:, :5] = base
        attr[:, 5:7] = uv[:, 0]
        attr[:, 7:9] = uv[:, 1] - uv[:, 0]
        attr[:, 9:11] = uv[:, 2] - uv[:, 0]
        return Mesh(P.reshape(-1, 3).astype(np.float32), attr)


def icosphere(subdivisions: int = 1) -> np.ndarray:
    """(F,3,3) triangles of a unit icosphere."""
    t = (1 + 5 ** 0.5) / 2
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
                  [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], dtype=np.float64)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2],
                  [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5],
                  [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    tris = v[f]
    tris /= np.linalg.norm(tris, axis=2, keepdims=True)
    for _ in range(subdivisions):
        a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
        ab, bc, ca = [(p + q) / np.linalg.norm(p + q, axis=1, keepdims=True) for p, q in ((a, b), (b, c), (c, a))]
        tris = np.concatenate([np.stack(x, 1) for x in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))])
    return tris


def planar_uv(P: np.ndarray) -> np.ndarray:
    """(n,3,2) world-planar texture coordinates for triangles (n,3,3): drop the axis closest to the normal."""
    n = np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0])
    dom = np.abs(n).argmax(axis=1)
    uv = np.empty(P.shape[:2] + (2,))
    for axis, (i, j) in enumerate(((2, 1), (0, 2), (0, 1))):  # x-facing: (z, -y); y-facing: (x, z); z-facing: (x, -y)
        m = dom == axis
        uv[m, :, 0] = P[m][..., i]
        uv[m, :, 1] = P[m][..., j] * (1 if j != 1 else -1)
    return uv
