"""Procedural colours: table tops, the floor or clutter beyond the table, and object surfaces (RGB in [0, 1])."""
from __future__ import annotations

import colorsys

import cv2
import numpy as np

TABLE_KINDS = ("foam", "wood", "concrete", "checker", "fabric", "paper")
# Cornell's white foam board is the most common; Jacquard's grey concrete next.
TABLE_WEIGHTS = np.array([0.38, 0.14, 0.22, 0.06, 0.10, 0.10])
# Not drawn with those weights, only asked for (SceneConfig.coloured_table_prob): one saturated
# colour, like the fluorescent foam boards and coloured mats of robot benches.
COLOURED_TABLE = "coloured"


def value_noise(rng: np.random.Generator, shape: tuple[int, int], feature: float, octaves: int = 3) -> np.ndarray:
    """Smooth noise in about [-1, 1] with features of ``feature`` pixels (cheap: upsampled random grids)."""
    h, w = shape
    out = np.zeros(shape, np.float32)
    amp, total = 1.0, 0.0
    for _ in range(octaves):
        gh, gw = max(2, int(h / feature) + 2), max(2, int(w / feature) + 2)
        small = rng.standard_normal((gh, gw)).astype(np.float32)
        out += amp * cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
        total += amp
        amp *= 0.5
        feature = max(feature / 2.0, 1.0)
    return np.clip(out / total, -1.5, 1.5)


def random_colour(rng: np.random.Generator, palette: str = "object") -> np.ndarray:
    """An RGB colour (float32); objects lean to saturated or dark colours, tables to light neutral ones."""
    return _random_colour(rng, palette).astype(np.float32)


def _random_colour(rng: np.random.Generator, palette: str) -> np.ndarray:
    if palette == "table":
        v = rng.uniform(0.55, 0.98)
        return np.clip(np.array([v, v, v]) * (1 + rng.normal(0, 0.04, 3)), 0, 1)
    r = rng.random()
    if r < 0.2:    # dark (remotes, tools' handles)
        v = rng.uniform(0.03, 0.2)
        return np.clip(np.full(3, v) + rng.normal(0, 0.02, 3), 0, 1)
    if r < 0.3:    # white / grey
        v = rng.uniform(0.5, 0.95)
        return np.clip(np.full(3, v) + rng.normal(0, 0.03, 3), 0, 1)
    hue, sat, val = rng.random(), rng.uniform(0.35, 1.0), rng.uniform(0.3, 1.0)
    return np.array(colorsys.hsv_to_rgb(hue, sat, val))


def table_texture(rng: np.random.Generator, size: int, cell: float, kind: str | None = None) -> tuple[np.ndarray, str]:
    """``size x size x 3`` table texture, ``cell`` metres per texel; returns (texture, kind)."""
    if kind is None:
        kind = str(rng.choice(TABLE_KINDS, p=TABLE_WEIGHTS / TABLE_WEIGHTS.sum()))
    shape = (size, size)
    px = lambda metres: max(metres / cell, 1.0)  # noqa: E731 - metres -> texels
    if kind == "foam":
        base = random_colour(rng, "table") * 0.3 + 0.7 * rng.uniform(0.85, 1.0)
        shade = 0.05 * value_noise(rng, shape, px(0.3)) + 0.015 * value_noise(rng, shape, px(0.01))
        tex = base.astype(np.float32)[None, None, :] * (1 + shade[..., None])
        tex = _scuffs(rng, tex, cell)
    elif kind == "wood":
        hue = rng.uniform(0.05, 0.11)
        light = np.array(colorsys.hsv_to_rgb(hue, rng.uniform(0.3, 0.6), rng.uniform(0.55, 0.9)))
        dark = light * rng.uniform(0.6, 0.85)
        yy, xx = np.mgrid[:size, :size].astype(np.float32)
        theta = rng.uniform(0, np.pi)
        along = xx * np.cos(theta) + yy * np.sin(theta)
        warp = value_noise(rng, shape, px(0.3), 2) * px(rng.uniform(0.005, 0.02))
        grain = 0.5 + 0.5 * np.sin((along + warp) * 2 * np.pi / px(rng.uniform(0.008, 0.03)))
        t = (grain ** 2)[..., None]
        tex = light.astype(np.float32) * (1 - t) + dark.astype(np.float32) * t
        tex *= (1 + 0.05 * value_noise(rng, shape, px(0.05)))[..., None]
    elif kind == "concrete":
        v = rng.uniform(0.55, 0.85)
        blotch = 0.06 * value_noise(rng, shape, px(0.08), 4) + 0.03 * value_noise(rng, shape, px(0.006))
        tex = np.full((size, size, 3), v, np.float32) * (1 + blotch[..., None])
        pits = rng.random(shape) < 0.002
        tex[pits] *= 0.8
    elif kind == "checker":
        a, b = random_colour(rng, "table"), random_colour(rng, "object") * 0.5 + 0.4
        square = px(rng.uniform(0.02, 0.08))
        yy, xx = np.mgrid[:size, :size]
        t = (((xx // square) + (yy // square)) % 2).astype(np.float32)[..., None]
        tex = a * (1 - t) + b * t
    elif kind == COLOURED_TABLE:
        base = np.array(colorsys.hsv_to_rgb(rng.random(), rng.uniform(0.5, 1.0), rng.uniform(0.6, 1.0)), np.float32)
        shade = 0.04 * value_noise(rng, shape, px(0.3)) + 0.01 * value_noise(rng, shape, px(0.01))
        tex = _scuffs(rng, base[None, None, :] * (1 + shade[..., None]), cell)
    elif kind == "fabric":
        base = random_colour(rng, "object") * 0.6 + 0.25
        weave = 0.08 * value_noise(rng, shape, px(0.002), 1) + 0.05 * value_noise(rng, shape, px(0.1))
        tex = base.astype(np.float32)[None, None, :] * (1 + weave[..., None])
    else:  # paper: light, plain, faint fibres
        base = random_colour(rng, "table") * 0.2 + 0.8 * rng.uniform(0.85, 1.0) * np.array([1.0, 0.99, rng.uniform(0.92, 1.0)])
        tex = base.astype(np.float32)[None, None, :] * (1 + 0.02 * value_noise(rng, shape, px(0.003), 2)[..., None])
    tex = tex.astype(np.float32, copy=False)
    np.clip(tex, 0, 1, out=tex)
    return tex, kind


def _scuffs(rng, tex, cell):
    """A few faint grey marks (the real Cornell board has them), drawn in place."""
    size = tex.shape[0]
    for _ in range(int(rng.integers(0, 8))):
        cx, cy = (int(c) for c in rng.integers(0, size, 2))
        axes = (max(1, int(rng.uniform(0.002, 0.02) / cell)), max(1, int(rng.uniform(0.001, 0.005) / cell)))
        shade = np.float32(rng.uniform(0.75, 0.95))
        r = max(axes) + 1
        y0, y1, x0, x1 = max(cy - r, 0), min(cy + r + 1, size), max(cx - r, 0), min(cx + r + 1, size)
        mark = np.zeros((y1 - y0, x1 - x0), np.uint8)
        cv2.ellipse(mark, (cx - x0, cy - y0), axes, float(rng.uniform(0, 180)), 0, 360, 1, -1)
        tex[y0:y1, x0:x1][mark > 0] *= shade
    return tex


def floor_texture(rng: np.random.Generator, size: int, cell: float) -> np.ndarray:
    """Carpet or a dark floor, seen beyond the table's edge."""
    base = np.array(colorsys.hsv_to_rgb(rng.uniform(0.0, 0.15), rng.uniform(0.05, 0.35), rng.uniform(0.2, 0.6)))
    noise = 0.15 * value_noise(rng, (size, size), max(0.004 / cell, 1.0), 2) + 0.1 * value_noise(rng, (size, size), max(0.2 / cell, 1.0))
    return np.clip(base[None, None, :] * (1 + noise[..., None]), 0, 1).astype(np.float32)


def clutter_texture(rng: np.random.Generator, size: int, cell: float) -> np.ndarray:
    """Things of many colours seen from above (boxes, cables, tools): ``size x size x 3`` patches of
    flat colour, 3-15 cm across, ``cell`` metres per texel."""
    k = int(rng.integers(4, 10))
    fields = np.stack([value_noise(rng, (size, size), max(rng.uniform(0.03, 0.15) / cell, 1.0), 2) for _ in range(k)])
    colours = np.stack([random_colour(rng) for _ in range(k)])
    return colours[fields.argmax(axis=0)].astype(np.float32)


def object_albedo(rng: np.random.Generator, xl: np.ndarray, yl: np.ndarray, scale: float) -> np.ndarray:
    """Colour of an object's surface at local coordinates (follows the object when it turns)."""
    main = random_colour(rng)
    pattern = rng.choice(["plain", "plain", "two_tone", "stripes", "label", "mottled", "dots"])
    out = np.broadcast_to(main, xl.shape + (3,)).astype(np.float32).copy()
    if pattern == "two_tone":
        split = rng.uniform(-0.5, 0.5) * scale
        out[xl > split] = random_colour(rng)
    elif pattern == "stripes":
        period = rng.uniform(0.005, 0.03)
        axis = xl if rng.random() < 0.5 else yl
        out[(np.floor(axis / period) % 2) == 1] = random_colour(rng)
    elif pattern == "label":
        half = rng.uniform(0.15, 0.45) * scale
        centre = rng.uniform(-0.3, 0.3) * scale
        band = np.abs(xl - centre) < half
        out[band] = random_colour(rng) * 0.5 + 0.5
        ink = band & ((np.floor(yl / 0.004) + np.floor(xl / 0.006)) % 3 == 0) & (rng.random() < 0.7)
        out[ink] *= 0.3
    elif pattern == "mottled":
        noise = value_noise(rng, xl.shape, max(xl.shape[0] / 8, 2.0))
        out *= (1 + 0.25 * noise)[..., None]
    elif pattern == "dots":
        period = rng.uniform(0.008, 0.02)
        gx, gy = (xl / period) % 1 - 0.5, (yl / period) % 1 - 0.5
        out[gx * gx + gy * gy < rng.uniform(0.02, 0.15)] = random_colour(rng)
    return np.clip(out, 0, 1)
