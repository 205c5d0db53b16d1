"""World-fixed procedural textures: a seeded set of tileable images per material, sampled by world UV.

Every surface carries (u, v) in metres that belong to the surface, not the screen (road: along/
across the street; facades: along the wall/height; everything else: a planar projection of the world
point), so a point looks the same from every camera and every frame: photometric losses and optical
flow have something exact to match.

Detail at several scales:
- each texture is periodic 1/f noise plus structure (slabs, windows, speckles, streaks), from about 1 cm
  to its period (2.5-10 m);
- a world-fixed macro map (period ~50 m) modulates the brightness of every material, so a texture never
  repeats visibly along a street.

Sampling is trilinear: a mip pyramid per texture (exact 2x2 averages, so periodicity holds at every
level), the level from the pixel's footprint in metres; all levels of all textures live in one atlas
with wrapped 2-texel borders, so one `cv2.remap` fetches bilinear samples for every pixel at once.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

S = 256  # texels per side of every texture
LEVELS = 7  # mip levels: 256 .. 4
PAD = 2  # wrapped border around every level in the atlas
MACRO_S, MACRO_TEXEL = 64, 0.8  # macro map: 64 texels of 0.8 m (period 51.2 m)

# Materials: name -> (texel size in metres, macro modulation strength, number of variants or None for
# the facade styles, whose count the caller chooses).
MATERIALS = {
    "asphalt": (0.02, 0.12),
    "sidewalk": (0.02, 0.08),
    "curb": (0.01, 0.05),
    "ground": (0.04, 0.22),
    "roof": (0.05, 0.10),
    "paint": (0.02, 0.02),
    "glass": (0.02, 0.05),
    "tyre": (0.02, 0.03),
    "bark": (0.01, 0.05),
    "leaves": (0.015, 0.12),
    "metal": (0.02, 0.04),
    "facade": (0.04, 0.06),
}


def fnoise(rng: np.random.Generator, beta: float, fmin: float = 1.0, fmax: float | None = None,
           aniso: tuple[float, float] = (1.0, 1.0), size: int = S) -> np.ndarray:
    """(size,size) float32 periodic noise with power spectrum 1/f^beta between fmin and fmax cycles
    per period; zero mean, unit standard deviation. ``aniso`` stretches frequencies along (v, u)."""
    fy = np.fft.fftfreq(size)[:, None] * size * aniso[0]
    fx = np.fft.fftfreq(size)[None, :] * size * aniso[1]
    f = np.sqrt(fx ** 2 + fy ** 2)
    amp = np.where(f >= fmin, np.maximum(f, 1e-9) ** (-beta / 2), 0.0)
    if fmax is not None:
        amp = np.where(f <= fmax, amp, 0.0)
    spec = np.fft.fft2(rng.standard_normal((size, size))) * amp
    out = np.real(np.fft.ifft2(spec))
    out -= out.mean()
    return (out / (out.std() + 1e-12)).astype(np.float32)


def _smoothstep(x, a, b):
    t = np.clip((x - a) / (b - a), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def _rgb(grey: np.ndarray, colour) -> np.ndarray:
    return np.clip(grey[..., None] * np.asarray(colour, dtype=np.float32), 0.0, 1.0)


# ---------------------------------------------------------------------------------- texture designs
def asphalt(rng):
    base = rng.uniform(0.24, 0.36)
    g = base + 0.045 * fnoise(rng, 1.2) + 0.035 * fnoise(rng, 0.1, fmin=24)
    g += (rng.random((S, S)) < 0.025) * rng.uniform(0.04, 0.16, (S, S))  # bright aggregate
    g -= 0.06 * _smoothstep(fnoise(rng, 2.6), 0.9, 1.4)  # tar patches
    g -= 0.05 * _smoothstep(np.abs(fnoise(rng, 2.0, fmin=2, aniso=(1, 0.3))), 0.0, 0.06) * (fnoise(rng, 3.0) > 0.8)  # cracks
    return _rgb(g, 1 + rng.normal(0, 0.03, 3))


def sidewalk(rng):
    n = int(rng.choice([8, 10, 16]))
    iu, iv = np.meshgrid(np.arange(S), np.arange(S))
    cu, cv = iu * n // S, iv * n // S
    slab = rng.normal(0, 0.045, (n, n))[cv, cu]
    eu = np.minimum((iu * n) % S, S - (iu * n) % S) / n  # texels to the nearest joint
    ev = np.minimum((iv * n) % S, S - (iv * n) % S) / n
    joint = np.minimum(eu, ev) < 1.0
    base = rng.uniform(0.5, 0.66)
    g = base + slab + 0.03 * fnoise(rng, 1.0) + 0.03 * fnoise(rng, 0.2, fmin=30)
    g = np.where(joint, g * 0.62, g)
    colour = [(1.0, 1.0, 1.0), (1.05, 0.93, 0.85), (1.0, 0.98, 0.94)][int(rng.integers(3))]
    return _rgb(g, colour)


def curb(rng):
    g = rng.uniform(0.6, 0.72) + 0.035 * fnoise(rng, 1.1) + 0.03 * fnoise(rng, 0.2, fmin=30)
    iu = np.arange(S)[None, :].repeat(S, 0)
    g = np.where((iu % 128) < 2, g * 0.6, g)  # joints every 1.28 m
    return _rgb(g, (1.0, 1.0, 0.97))


def ground(rng):
    mix = _smoothstep(fnoise(rng, 2.2), -0.6, 0.8)
    green = np.array([rng.uniform(0.18, 0.3), rng.uniform(0.3, 0.42), rng.uniform(0.1, 0.18)], np.float32)
    dirt = np.array([rng.uniform(0.36, 0.46), rng.uniform(0.3, 0.38), rng.uniform(0.2, 0.28)], np.float32)
    col = mix[..., None] * green + (1 - mix[..., None]) * dirt
    detail = 1 + 0.12 * fnoise(rng, 0.6, fmin=8) + 0.08 * fnoise(rng, 1.5)
    return np.clip(col * detail[..., None], 0, 1).astype(np.float32)


def roof(rng):
    g = rng.uniform(0.2, 0.32) + 0.03 * fnoise(rng, 1.3) + 0.03 * fnoise(rng, 0.2, fmin=30)
    colour = [(1.0, 1.0, 1.0), (1.35, 0.85, 0.7), (0.95, 1.0, 1.08)][int(rng.integers(3))]
    return _rgb(g, colour)


def paint(rng):
    return _rgb(0.82 + 0.018 * fnoise(rng, 1.5) + 0.012 * fnoise(rng, 0.3, fmin=30), (1, 1, 1))


def glass(rng):
    g = 0.16 + 0.05 * fnoise(rng, 1.5, aniso=(0.25, 1.0)) + 0.02 * fnoise(rng, 0.5, fmin=20)
    return _rgb(g, (0.85, 0.95, 1.12))


def tyre(rng):
    return _rgb(0.075 + 0.015 * fnoise(rng, 1.0), (1, 1, 1))


def bark(rng):
    g = 0.3 + 0.08 * fnoise(rng, 1.2, aniso=(0.15, 1.0)) + 0.04 * fnoise(rng, 0.4, fmin=20)
    return _rgb(g, (1.15, 0.9, 0.7))


def leaves(rng):
    clumps = fnoise(rng, 1.1, fmin=2)
    fine = fnoise(rng, 0.4, fmin=20)
    g = 0.75 + 0.22 * clumps + 0.14 * fine
    g = np.where(clumps + 0.5 * fine < -1.2, g * 0.35, g)  # gaps in the foliage
    colour = np.array([rng.uniform(0.2, 0.32), rng.uniform(0.34, 0.46), rng.uniform(0.1, 0.2)], np.float32)
    return _rgb(g, colour)


def metal(rng):
    return _rgb(rng.uniform(0.45, 0.6) + 0.03 * fnoise(rng, 1.2) + 0.02 * fnoise(rng, 0.2, fmin=30), (0.98, 1.0, 1.03))


WALL_COLOURS = [(0.80, 0.74, 0.62), (0.86, 0.85, 0.80), (0.62, 0.62, 0.60), (0.86, 0.76, 0.48),
                (0.80, 0.60, 0.50), (0.62, 0.70, 0.80), (0.66, 0.72, 0.60), (0.56, 0.32, 0.24),
                (0.50, 0.50, 0.47), (0.38, 0.35, 0.32)]


def facade(rng):
    """A 10.24 m square of wall: 3 floors of 3.41 m, 3-5 window bays; plaster, stone blocks or glass."""
    texel = MATERIALS["facade"][0]
    iu, iv = np.meshgrid(np.arange(S), np.arange(S))  # iv: height above the ground, upwards
    u, v = iu * texel, iv * texel
    kind = rng.choice(["plaster", "blocks", "glass"], p=[0.5, 0.28, 0.22])
    wall_col = np.array(WALL_COLOURS[int(rng.integers(len(WALL_COLOURS)))], np.float32) * rng.uniform(0.9, 1.1, 3)
    g = 1 + 0.05 * fnoise(rng, 1.6) + 0.035 * fnoise(rng, 0.3, fmin=30)
    wall = wall_col * g[..., None]
    bays, floors = int(rng.choice([3, 4, 5])), 3
    bw, fh = S * texel / bays, S * texel / floors
    if kind == "blocks":
        rows = int(round(fh / rng.uniform(0.3, 0.45)))
        bh = fh / rows
        row = np.floor(v / bh).astype(int)
        bl = rng.uniform(0.6, 1.1)
        shifted = u + (row % 2) * bl / 2
        block_id = (row * 97 + np.floor(shifted / bl).astype(int)) % 997
        wall *= (1 + rng.normal(0, 0.06, 997).astype(np.float32)[block_id])[..., None]
        mortar = (np.mod(v, bh) < texel * 1.01) | (np.mod(shifted, bl) < texel * 1.01)
        wall = np.where(mortar[..., None], wall * 0.7, wall)
    frame_col = np.float32(rng.choice([0.9, 0.25, 0.6]))
    if kind == "glass":
        mull = rng.uniform(0.08, 0.16)
        panel_w = bw / int(rng.choice([1, 2]))
        glass_col = np.array([0.18, 0.24, 0.3], np.float32) * rng.uniform(0.7, 1.3)
        refl = 1 + 0.25 * fnoise(rng, 1.4, aniso=(0.3, 1.0))
        pane = (np.mod(u, panel_w) > mull) & (np.mod(v, fh) > mull) & (np.mod(v, fh) < fh - 0.5)
        gl = glass_col * refl[..., None] * (0.8 + 0.4 * (np.mod(v, fh) / fh))[..., None]
        img = np.where(pane[..., None], gl, wall_col * 0.6 * g[..., None])
        return np.clip(img, 0, 1).astype(np.float32)
    ww, wh = rng.uniform(0.35, 0.6) * bw, rng.uniform(0.4, 0.58) * fh
    sill = rng.uniform(0.22, 0.32) * fh
    fu, fv = np.mod(u, bw) - (bw - ww) / 2, np.mod(v, fh) - sill
    bay_id, floor_id = np.floor(u / bw).astype(int), np.floor(v / fh).astype(int)
    win_id = floor_id * bays + bay_id
    n_win = bays * floors
    inside = (fu >= 0) & (fu < ww) & (fv >= 0) & (fv < wh)
    frame = inside & ((fu < 0.08) | (fu > ww - 0.08) | (fv < 0.08) | (fv > wh - 0.08) | (np.abs(fu - ww / 2) < 0.04))
    glass_lum = rng.uniform(0.1, 0.28, n_win).astype(np.float32)[win_id]
    curtain = (rng.random(n_win) < 0.3)[win_id] & (fv > wh * rng.uniform(0.3, 0.6))
    glass_img = (np.array([0.85, 0.95, 1.15], np.float32) * (glass_lum * (0.75 + 0.5 * fv / max(wh, 1e-6)))[..., None]
                 * (1 + 0.12 * fnoise(rng, 1.2, aniso=(0.3, 1.0)))[..., None])
    glass_img = np.where(curtain[..., None], np.array([0.75, 0.7, 0.62], np.float32) * g[..., None], glass_img)
    img = np.where(inside[..., None], glass_img, wall)
    img = np.where(frame[..., None], frame_col * g[..., None], img)
    ledge = (fv < 0) & (fv > -0.12) & (fu > -0.1) & (fu < ww + 0.1)
    img = np.where(ledge[..., None], img * 0.72, img)
    if rng.random() < 0.5:  # cornice between floors
        band = np.mod(v, fh) < rng.uniform(0.12, 0.25)
        img = np.where(band[..., None], img * rng.uniform(0.75, 1.15), img)
    return np.clip(img, 0, 1).astype(np.float32)


DESIGNS = {"asphalt": asphalt, "sidewalk": sidewalk, "curb": curb, "ground": ground, "roof": roof,
           "paint": paint, "glass": glass, "tyre": tyre, "bark": bark, "leaves": leaves, "metal": metal,
           "facade": facade}


# ------------------------------------------------------------------------------------------ the atlas
@dataclass(frozen=True)
class TextureSet:
    """All textures of one sequence. ``index[name]`` -> texture id; facades: ``facade_ids``."""

    atlas: np.ndarray  # (AH, AW, 3) float32
    origin: np.ndarray  # (T*LEVELS, 2) float32 atlas x, y of the first (unpadded) texel of each level
    texel_m: np.ndarray  # (T,) float32 metres per level-0 texel
    macro_amp: np.ndarray  # (T,) float32 strength of the macro brightness modulation
    macro: np.ndarray  # (MACRO_S+2*PAD, MACRO_S+2*PAD) float32, wrapped borders
    index: dict
    facade_ids: tuple

    @property
    def count(self) -> int:
        return len(self.texel_m)


def build_textures(seed_seq: list[int], n_facades: int = 8, designs: dict | None = None) -> TextureSet:
    """Deterministic textures for ``seed_seq`` (e.g. ``[seed, seq]``); ``designs`` (material name ->
    generator) replaces the generators of some materials (see `advo.pipeline.synth.materials`)."""
    designs = {**DESIGNS, **(designs or {})}
    images, texel, amp, index, facade_ids = [], [], [], {}, []
    for k, (name, (tm, ma)) in enumerate(MATERIALS.items()):
        count = n_facades if name == "facade" else 1
        for j in range(count):
            rng = np.random.default_rng(list(seed_seq) + [7, k, j])
            img = designs[name](rng).astype(np.float32)
            if img.shape != (S, S, 3):
                raise AssertionError(f"texture {name}: shape {img.shape}")
            if name == "facade":
                facade_ids.append(len(images))
            else:
                index[name] = len(images)
            images.append(img)
            texel.append(tm)
            amp.append(ma)
    atlas, origin = _pack(images)
    rng = np.random.default_rng(list(seed_seq) + [7, 99])
    macro = np.pad(fnoise(rng, 2.0, size=MACRO_S), PAD, mode="wrap")
    return TextureSet(atlas=atlas, origin=origin.reshape(-1, 2).astype(np.float32),
                      texel_m=np.array(texel, np.float32), macro_amp=np.array(amp, np.float32),
                      macro=macro, index=index, facade_ids=tuple(facade_ids))


def _pyramid(img: np.ndarray) -> list[np.ndarray]:
    levels = [img]
    for _ in range(LEVELS - 1):
        levels.append(cv2.resize(levels[-1], None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA))
    return levels


def _pack(images: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Atlas of blocks: level 0 on the left, levels 1.. stacked on its right; 2-texel wrapped borders."""
    bw = (S + 2 * PAD) + (S // 2 + 2 * PAD)
    bh = max(S + 2 * PAD, sum((S >> k) + 2 * PAD for k in range(1, LEVELS)))
    per_row = max(1, int(math.ceil(math.sqrt(len(images)))))
    rows = int(math.ceil(len(images) / per_row))
    atlas = np.zeros((rows * bh, per_row * bw, 3), np.float32)
    origin = np.zeros((len(images), LEVELS, 2))
    for t, img in enumerate(images):
        bx, by = (t % per_row) * bw, (t // per_row) * bh
        y = by
        for k, lvl in enumerate(_pyramid(img)):
            n = S >> k
            x0, y0 = (bx, by) if k == 0 else (bx + S + 2 * PAD, y)
            atlas[y0:y0 + n + 2 * PAD, x0:x0 + n + 2 * PAD] = np.pad(lvl, ((PAD, PAD), (PAD, PAD), (0, 0)), mode="wrap")
            origin[t, k] = (x0 + PAD, y0 + PAD)
            if k > 0:
                y += n + 2 * PAD
    return atlas, origin


def remap(img: np.ndarray, mx: np.ndarray, my: np.ndarray) -> np.ndarray:
    """Bilinear samples of ``img`` at float pixel coordinates (any 1-D length); (N,) or (N,C)."""
    n = len(mx)
    cols = 1024
    rows = -(-n // cols)
    mxr = np.zeros(rows * cols, np.float32)
    myr = np.zeros(rows * cols, np.float32)
    mxr[:n], myr[:n] = mx, my
    mxr, myr = mxr.reshape(rows, cols), myr.reshape(rows, cols)
    out = cv2.remap(img, mxr, myr, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(rows * cols, -1)[:n] if out.ndim == 3 else out.reshape(-1)[:n]


def _level_tables() -> np.ndarray:
    """(6, LEVELS) float32 per mip level l: l, 2^-l, texels per period, and atlas x/y offsets of level
    l and y of level l+1 within a texture's block (with the -0.5 of pixel-centre sampling)."""
    out = np.zeros((6, LEVELS), np.float32)
    for lv in range(LEVELS):
        scale = 2.0 ** -lv
        y_of = lambda k: PAD + (S * (1 - 2 * 2.0 ** -k) + 2 * PAD * (k - 1) if k >= 1 else 0.0)  # noqa: E731
        out[:, lv] = (lv, scale, S * scale, PAD + (S + 2 * PAD if lv >= 1 else 0) - 0.5, y_of(lv) - 0.5, y_of(lv + 1) - 0.5)
    return out


_LEVEL = _level_tables()


def texture_params(ts: TextureSet, tex: np.ndarray) -> np.ndarray:
    """(N, 4) float32 per texture id: 1/texel (1/m), macro strength, atlas block x, block y."""
    block = ts.origin.reshape(-1, LEVELS, 2)[:, 0] - PAD
    table = np.stack([1.0 / ts.texel_m, ts.macro_amp, block[:, 0], block[:, 1]], axis=1).astype(np.float32)
    return np.take(table, np.asarray(tex, dtype=np.int64), axis=0)


def sample(ts: TextureSet, tex: np.ndarray, u: np.ndarray, v: np.ndarray, footprint: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Colours of textures ``tex`` (N,) at (u, v) metres for pixels of ``footprint`` metres; see `sample_params`."""
    p = texture_params(ts, tex)
    return sample_params(ts, p[:, 0], p[:, 1], p[:, 2], p[:, 3], np.asarray(u, np.float32),
                         np.asarray(v, np.float32), np.asarray(footprint, np.float32))


def sample_params(ts: TextureSet, inv_texel, amp, bx, by, u, v, footprint) -> tuple[np.ndarray, np.ndarray]:
    """Trilinear texture samples from per-pixel texture parameters (`texture_params` columns), u/v in
    metres (float32, small: see `advo.pipeline.synth.mesh.UV_PERIOD`) and the pixel footprint in metres.

    Returns ``(rgb (N,3), gain (N,))``: the texture colour and the macro brightness factor that
    multiplies it (kept apart so the caller can fold it into its lighting)."""
    f32 = np.float32
    lod = np.log2(np.maximum(footprint * inv_texel, f32(1.0)))
    np.minimum(lod, f32(LEVELS - 1), out=lod)
    l0 = np.minimum(lod.astype(np.int32), LEVELS - 2)
    w = lod
    w -= np.take(_LEVEL[0], l0)  # the blend weight of level l0 + 1
    # Level-l0 texel coordinates, wrapped once; level l0+1 is exactly half of them.
    k = inv_texel * np.take(_LEVEL[1], l0)
    n = np.take(_LEVEL[2], l0)
    tu, tv = u * k, v * k
    tu -= np.floor(tu / n) * n
    tv -= np.floor(tv / n) * n
    # Atlas positions (see _pack): level 0 at the block corner, levels >= 1 stacked beside it; the
    # tables fold in the half-texel shift of pixel-centre sampling.
    c0 = remap(ts.atlas, bx + np.take(_LEVEL[3], l0) + tu, by + np.take(_LEVEL[4], l0) + tv)
    tu *= f32(0.5)
    tv *= f32(0.5)
    c1 = remap(ts.atlas, bx + f32(S + 3 * PAD - 0.5) + tu, by + np.take(_LEVEL[5], l0) + tv)
    c1 -= c0
    c1 *= w[:, None]
    c0 += c1
    mu, mv = u * f32(1.0 / MACRO_TEXEL), v * f32(1.0 / MACRO_TEXEL)
    mu -= np.floor(mu * f32(1.0 / MACRO_S)) * f32(MACRO_S)
    mv -= np.floor(mv * f32(1.0 / MACRO_S)) * f32(MACRO_S)
    mac = remap(ts.macro, mu + f32(PAD - 0.5), mv + f32(PAD - 0.5))
    np.clip(mac, -2.5, 2.5, out=mac)
    mac *= amp
    mac += f32(1.0)
    return c0, mac
