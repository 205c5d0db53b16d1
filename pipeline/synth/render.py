"""Ray casting and shading: exact depth and a Lambertian image for cameras 2 and 3 of the rig.

One ray per pixel through the pixel centre (pixel (u, v) at integer coordinates, as OpenCV and the
calibration use them), both cameras in one Embree call (`open3d.t.geometry.RaycastingScene`). Ray
directions are ``R_w_cam0 @ K^-1 [u, v, 1]``: their camera-z component is 1, so the ray parameter
of the hit IS the depth along the optical axis (KITTI depth is z, not the ray length).

Shading is view-independent on purpose, so a world point has the same colour in every view (what
photometric losses assume): texture (world UV, trilinear by footprint) x tint x (hemispherical
ambient + sun * max(0, n.L)), then a little distance haze towards the horizon colour. Lane markings
are drawn analytically from the road's (s, l) coordinates, anti-aliased by the pixel footprint. Rays
that hit nothing see a sky gradient with sun glow and clouds; their depth is 0.
"""
from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from advo.pipeline.synth.calib import StereoRig
from advo.pipeline.synth.mesh import KIND_ROAD, Mesh
from advo.pipeline.synth.textures import TextureSet, fnoise, remap, sample_params, texture_params

DASH, DASH_ON = 9.6, 3.2  # metres: period and length of dashed lane lines (the period divides UV_PERIOD)
CLOUD_S = 128
LIT = 14  # per-triangle shading table columns (see Renderer._tables)


@dataclass(frozen=True)
class Lighting:
    sun_dir: np.ndarray  # (3,) unit vector towards the sun (world, y down)
    sun: np.ndarray  # (3,) sun colour x intensity
    ambient: np.ndarray  # (3,) sky light
    zenith: np.ndarray
    horizon: np.ndarray
    fog_m: float
    clouds: np.ndarray  # (CLOUD_S+4, CLOUD_S+4) float32, wrapped borders
    cloud_cover: float


def draw_lighting(rng: np.random.Generator) -> Lighting:
    overcast = rng.random() < 0.25
    el, az = math.radians(rng.uniform(20, 65)), rng.uniform(0, 2 * math.pi)
    sun_dir = np.array([math.cos(el) * math.sin(az), -math.sin(el), math.cos(el) * math.cos(az)])
    warm = np.array([1.0, rng.uniform(0.93, 0.98), rng.uniform(0.82, 0.92)])
    if overcast:
        sun = warm * rng.uniform(0.12, 0.3)
        ambient = np.array([0.78, 0.79, 0.82]) * rng.uniform(0.85, 1.05)
        zenith = np.array([0.62, 0.64, 0.68]) * rng.uniform(0.9, 1.1)
        horizon = np.array([0.78, 0.79, 0.8]) * rng.uniform(0.9, 1.05)
        fog, cover = rng.uniform(180, 350), rng.uniform(0.6, 0.9)
    else:
        sun = warm * rng.uniform(0.75, 0.95)
        ambient = np.array([0.40, 0.44, 0.52]) * rng.uniform(0.8, 1.05)
        zenith = np.array([0.25, 0.42, 0.78]) * rng.uniform(0.85, 1.1)
        horizon = np.array([0.72, 0.8, 0.9]) * rng.uniform(0.92, 1.05)
        fog, cover = rng.uniform(300, 650), rng.uniform(0.0, 0.6)
    clouds = np.pad(fnoise(rng, 2.4, size=CLOUD_S), 2, mode="wrap")
    f32 = lambda x: np.asarray(x, dtype=np.float32)  # noqa: E731
    return Lighting(sun_dir=f32(sun_dir), sun=f32(sun), ambient=f32(ambient), zenith=f32(zenith),
                    horizon=f32(horizon), fog_m=float(fog), clouds=clouds, cloud_cover=float(cover))


class Renderer:
    """Renders cameras of ``rig`` (2 and 3 unless told) in the current mesh (`set_mesh`); with
    ``shadows``, a hit point that something hides from the sun gets no sunlight (one occlusion ray
    per pixel whose surface faces the sun)."""

    def __init__(self, rig: StereoRig, textures: TextureSet, lighting: Lighting, lines: tuple, threads: int = 0,
                 shadows: bool = False):
        import open3d as o3d  # heavy: only when rendering

        self._o3d = o3d
        self.rig, self.tx, self.light, self.lines = rig, textures, lighting, tuple(lines)
        self.threads = int(threads)
        self.shadows = bool(shadows)
        W, H = rig.size
        v, u = np.mgrid[0:H, 0:W]
        pix = np.stack([u.ravel(), v.ravel(), np.ones(W * H)], axis=1).astype(np.float64)
        self._dirs_c = (pix @ np.linalg.inv(rig.K).T).astype(np.float32)  # (HW, 3), z = 1
        self._dnorm = np.linalg.norm(self._dirs_c, axis=1).astype(np.float32)
        self._dnorm_tiled = np.tile(self._dnorm, 2)
        self._table_cache: OrderedDict = OrderedDict()
        self._scene = None
        self._lit, self._light2 = np.zeros((1, LIT), np.float32), np.zeros((2, 3), np.float32)
        self._sun2, self._sunlit2 = np.zeros((2, 3), np.float32), np.zeros(2, bool)

    def set_mesh(self, mesh: Mesh) -> None:
        """Build the ray-casting scene (Embree BVH) of ``mesh`` and its per-triangle shading tables."""
        self.set_scene([None], [mesh])

    def set_scene(self, keys: list, meshes: list) -> None:
        """The scene of several meshes (concatenated in order); the shading tables of meshes with a
        key (not None) are kept for the next scenes, so a scene change costs little more than the BVH."""
        o3d = self._o3d
        tables = []
        for key, mesh in zip(keys, meshes):
            if key is not None and key in self._table_cache:
                self._table_cache.move_to_end(key)
                tables.append(self._table_cache[key])
                continue
            t = self._tables(mesh)
            tables.append(t)
            if key is not None:
                self._table_cache[key] = t
                while len(self._table_cache) > 160:
                    self._table_cache.popitem(last=False)
        verts = np.concatenate([m.verts for m in meshes]) if meshes else np.zeros((0, 3), np.float32)
        if not len(verts):
            self._scene, self._lit, self._light2 = None, np.zeros((1, LIT), np.float32), np.zeros((2, 3), np.float32)
            self._sun2, self._sunlit2 = np.zeros((2, 3), np.float32), np.zeros(2, bool)
            return
        scene = o3d.t.geometry.RaycastingScene()
        tris = np.arange(len(verts), dtype=np.uint32).reshape(-1, 3)
        scene.add_triangles(o3d.core.Tensor.from_numpy(np.ascontiguousarray(verts)), o3d.core.Tensor.from_numpy(tris))
        self._scene = scene
        self._lit = np.concatenate([t[0] for t in tables])
        self._light2 = np.concatenate([t[1] for t in tables])
        self._sun2 = np.concatenate([t[2] for t in tables])
        self._sunlit2 = self._sun2.max(axis=1) > 0

    def _tables(self, mesh: Mesh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per triangle: (T, LIT) = kind, texture parameters (4), uv (6), unit normal (3); (2T, 3) =
        light x tint of its front side (row 2t) and back side (row 2t+1); (2T, 3) = the sun's part of it."""
        L = self.light
        V = mesh.verts.reshape(-1, 3, 3).astype(np.float64)
        if not len(V):
            return np.zeros((0, LIT), np.float32), np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32)
        n = np.cross(V[:, 1] - V[:, 0], V[:, 2] - V[:, 0])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-20)
        lit = np.empty((len(n), LIT), np.float32)
        lit[:, 0] = mesh.attr[:, 1]
        lit[:, 1:5] = texture_params(self.tx, mesh.attr[:, 0].astype(np.int64))
        lit[:, 5:11] = mesh.attr[:, 5:11]
        lit[:, 11:14] = n
        tint = mesh.attr[:, 2:5].astype(np.float64)
        light, sun = np.empty((len(n), 2, 3), np.float32), np.empty((len(n), 2, 3), np.float32)
        for side in (0, 1):
            ns = n * (1.0 - 2.0 * side)
            diffuse = np.maximum(ns @ L.sun_dir.astype(np.float64), 0.0)
            hemi = 0.75 - 0.25 * ns[:, 1]  # y is down: an upward face sees the whole sky
            light[:, side] = tint * (L.ambient[None, :] * hemi[:, None] + L.sun[None, :] * diffuse[:, None])
            sun[:, side] = tint * L.sun[None, :] * diffuse[:, None]
        return lit, light.reshape(-1, 3), sun.reshape(-1, 3)

    def cast(self, rays: np.ndarray) -> dict:
        """Raw hits of rays (R,6) float32 (origin, direction) in the current scene, as numpy arrays."""
        n = len(rays)
        if self._scene is None:
            return {"t_hit": np.full(n, np.inf, np.float32), "primitive_ids": np.zeros(n, np.uint32),
                    "primitive_uvs": np.zeros((n, 2), np.float32)}
        ans = self._scene.cast_rays(self._o3d.core.Tensor.from_numpy(rays), nthreads=self.threads)
        return {k: ans[k].numpy() for k in ("t_hit", "primitive_ids", "primitive_uvs")}

    def rays(self, T_w_cam0: np.ndarray, cams=(2, 3)) -> np.ndarray:
        """(C*H*W, 6) float32 rays of cameras ``cams`` (row-major pixels, camera after camera)."""
        HW = self.rig.size[0] * self.rig.size[1]
        R, t = T_w_cam0[:3, :3], T_w_cam0[:3, 3]
        rays = np.empty((len(cams) * HW, 6), np.float32)
        dc = self._dirs_c  # numpy's (N,3) @ (3,3) is slow: three fused columns instead; dc[:, 2] == 1
        for j in range(3):
            rays[:HW, 3 + j] = dc[:, 0] * np.float32(R[j, 0]) + dc[:, 1] * np.float32(R[j, 1]) + np.float32(R[j, 2])
        for i, c in enumerate(cams):
            rays[i * HW:(i + 1) * HW, :3] = R @ np.array([-self.rig.tx[c], 0.0, 0.0]) + t
            if i:
                rays[i * HW:(i + 1) * HW, 3:] = rays[:HW, 3:]
        return rays

    def render(self, T_w_cam0: np.ndarray, cams=(2, 3)) -> tuple[np.ndarray, np.ndarray]:
        """-> (images (C,H,W,3) uint8 RGB, depth (C,H,W) float32 metres along the optical axis, 0 = sky)."""
        W, H = self.rig.size
        n_cam = len(cams)
        rays = self.rays(T_w_cam0, cams)
        if len(self._dnorm_tiled) != n_cam * W * H:
            self._dnorm_tiled = np.tile(self._dnorm, n_cam)
        dnorm = self._dnorm_tiled
        hit = self.cast(rays)
        z = hit["t_hit"]
        ok = np.isfinite(z)
        zf = np.where(ok, z, np.float32(1.0))
        prim = np.where(ok, hit["primitive_ids"], 0).astype(np.int64)
        img = self._shade(zf, prim, hit["primitive_uvs"], rays, dnorm, ok)
        m = np.flatnonzero(~ok)
        if len(m):
            img[m] = self._sky(np.take(rays, m, axis=0)[:, 3:], np.take(dnorm, m))
        depth = np.where(ok, z, np.float32(0.0)).reshape(n_cam, H, W)
        img *= np.float32(255.0)
        img += np.float32(0.5)
        np.clip(img, 0, 255, out=img)
        return img.astype(np.uint8).reshape(n_cam, H, W, 3), depth

    def _shade(self, z, prim, bary, rays, dnorm, ok=None) -> np.ndarray:
        """(N,3) float32 colours of every ray (values for misses, not ``ok``, are overwritten by the sky)."""
        f32 = np.float32
        L = self.light
        A = np.take(self._lit, prim, axis=0)
        a, b = bary[:, 0], bary[:, 1]
        u = A[:, 5] + a * A[:, 7] + b * A[:, 9]
        v = A[:, 6] + a * A[:, 8] + b * A[:, 10]
        nd = A[:, 11] * rays[:, 3] + A[:, 12] * rays[:, 4] + A[:, 13] * rays[:, 5]
        dist = z * dnorm
        fp_lat = dist * f32(1.0 / self.rig.fx)
        cos = np.abs(nd) / dnorm
        fp = fp_lat / np.maximum(cos, f32(0.2))
        col, gain = sample_params(self.tx, A[:, 1], A[:, 2], A[:, 3], A[:, 4], u, v, fp)
        if self.lines:
            road = np.flatnonzero(A[:, 0] == KIND_ROAD)
            if len(road):
                col[road] = self._markings(np.take(col, road, axis=0), np.take(u, road), np.take(v, road),
                                           np.take(fp_lat, road), np.take(fp, road))
        # light of the side the ray sees (front: against the normal), times gain and haze transmission
        side = prim * 2 + (nd >= 0)
        fog = np.exp(dist * f32(-1.0 / L.fog_m))
        light = np.take(self._light2, side, axis=0)
        if self.shadows:
            light -= self._in_shadow(z, rays, side, ok)[:, None] * np.take(self._sun2, side, axis=0)
        gain *= fog
        light *= gain[:, None]
        col *= light
        fog -= f32(1.0)
        col -= L.horizon[None, :] * fog[:, None]
        return col

    def _in_shadow(self, z, rays, side, ok) -> np.ndarray:
        """(N,) float32 1 where the hit point of a ray whose visible side faces the sun is hidden from
        it: an occlusion ray towards the sun from just off the surface (2 cm back along the view ray,
        so on the side the camera sees, and 2 cm towards the sun)."""
        out = np.zeros(len(z), np.float32)
        lit = np.take(self._sunlit2, side)
        if ok is not None:
            lit &= ok
        m = np.flatnonzero(lit)
        if not len(m) or self._scene is None:
            return out
        r = np.take(rays, m, axis=0)
        sun = self.light.sun_dir.astype(np.float32)
        sr = np.empty_like(r)
        sr[:, :3] = r[:, 3:]
        sr[:, :3] *= (np.take(z, m) - np.float32(0.02))[:, None]
        sr[:, :3] += r[:, :3] + np.float32(0.02) * sun
        sr[:, 3:] = sun
        hid = self._scene.test_occlusions(self._o3d.core.Tensor.from_numpy(sr), nthreads=self.threads)
        out[m] = hid.numpy()
        return out

    def _markings(self, col, s, l, fp_l, fp_s) -> np.ndarray:
        cover = np.zeros(len(s), np.float32)
        dash = None
        for l0, width, dashed in self.lines:
            c = np.clip((np.float32(width / 2) - np.abs(l - np.float32(l0))) / fp_l + 0.5, 0, 1)
            if dashed:
                if dash is None:
                    p = s - np.float32(DASH_ON / 2) + np.float32(DASH / 2)
                    p = p - np.floor(p / np.float32(DASH)) * np.float32(DASH) - np.float32(DASH / 2)
                    dash = np.clip((np.float32(DASH_ON / 2) - np.abs(p)) / fp_s + 0.5, 0, 1)
                c = c * dash
            cover = np.maximum(cover, c)
        paint = np.float32(0.78) + np.float32(0.5) * (col - np.float32(0.3))
        return col + (paint - col) * cover[:, None]

    def _sky(self, d, dnorm) -> np.ndarray:
        L = self.light
        dn = d / dnorm[:, None]
        e = -dn[:, 1]
        t = np.sqrt(np.clip(e, 0, 1))[:, None]
        col = L.horizon[None, :] + (L.zenith - L.horizon)[None, :] * t
        up = np.flatnonzero(e > 0.03)
        if len(up) and L.cloud_cover > 0:
            k = np.float32(0.02 * CLOUD_S) / e[up]  # a cloud layer: direction -> plane coordinates
            cu = dn[up, 0] * k
            cv_ = dn[up, 2] * k
            cu = cu - np.floor(cu / CLOUD_S) * CLOUD_S + 1.5
            cv_ = cv_ - np.floor(cv_ / CLOUD_S) * CLOUD_S + 1.5
            cl = remap(L.clouds, cu, cv_)
            dens = np.clip((cl - (1.2 - 2.0 * L.cloud_cover)) * 0.8, 0, 1) * np.clip(e[up] * 8, 0, 1)
            white = np.float32(0.92) * (L.horizon / L.horizon.max())
            col[up] = col[up] + (white[None, :] - col[up]) * dens[:, None]
        cs = dn @ L.sun_dir
        glow = np.clip(cs, 0, 1) ** 24 * 0.35 + (cs > 0.9995) * 1.0
        return col + L.sun[None, :] * glow[:, None]
