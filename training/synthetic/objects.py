"""Object shapes as height fields over the table, with the parts a gripper can close on.

Every shape is an analytic function of the object's local coordinates (metres, x along the
object's main axis) that gives the height of its top surface above the table (0 = no object).
A heightfield cannot hold overhangs; seen from a camera above the table that loses little, and it
lets the renderer ray-march one 2-D array (see render.py). Each shape also returns its
*grasp parts*: footprint masks (a mug's rim, its handle, a tool's shaft...) on which grasps.py
looks for antipodal jaw placements.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

KINDS = ("box", "cylinder", "lying_cylinder", "sphere", "mug", "pen", "tool", "bowl", "l_shape", "polygon")
# How often each kind is drawn; flat boxes, pens and tools are common in Cornell.
KIND_WEIGHTS = np.array([0.16, 0.08, 0.09, 0.05, 0.10, 0.12, 0.10, 0.07, 0.08, 0.15])


@dataclass
class ShapeSample:
    """A shape evaluated on a window of the table grid."""

    height: np.ndarray                         # float32, metres above the table
    parts: list[np.ndarray] = field(default_factory=list)  # bool masks, same shape


@dataclass(frozen=True)
class ObjectSpec:
    """Random parameters of one object; ``evaluate`` turns them into a height field."""

    kind: str
    params: dict
    radius: float          # bounding radius in the table plane (metres), for placement

    def evaluate(self, xl: np.ndarray, yl: np.ndarray) -> ShapeSample:
        return _EVALUATORS[self.kind](xl, yl, **self.params)


# ----------------------------------------------------------------------------- helpers
def _rounded_rect_sdf(x, y, half_a, half_b, r):
    """Signed distance to a rounded rectangle (negative inside)."""
    qx = np.abs(x) - half_a + r
    qy = np.abs(y) - half_b + r
    outside = np.hypot(np.maximum(qx, 0), np.maximum(qy, 0))
    inside = np.minimum(np.maximum(qx, qy), 0)
    return outside + inside - r


def _bevel(sdf, height, bevel):
    """Height of a flat-topped solid whose top edge is a quarter circle of radius ``bevel``."""
    b = min(bevel, height)
    d = np.clip(-sdf, 0.0, b)  # distance inside the outline, capped at the bevel radius
    top = height - b + np.sqrt(np.maximum(b * b - (b - d) ** 2, 0.0))
    return np.where(sdf < 0, top, 0.0)


def _capsule_height(x, y, half_len, r):
    """Top surface of a capsule lying on the table along x."""
    dx = np.maximum(np.abs(x) - half_len, 0.0)
    rho2 = dx * dx + y * y
    inside = rho2 < r * r
    return np.where(inside, r + np.sqrt(np.maximum(r * r - rho2, 0.0)), 0.0), inside


# ----------------------------------------------------------------------------- shapes
def _box(xl, yl, half_a, half_b, h, corner, bevel):
    sdf = _rounded_rect_sdf(xl, yl, half_a, half_b, corner)
    height = _bevel(sdf, h, bevel)
    return ShapeSample(height.astype(np.float32), [sdf < 0])


def _cylinder(xl, yl, r, h, bevel):
    sdf = np.hypot(xl, yl) - r
    return ShapeSample(_bevel(sdf, h, bevel).astype(np.float32), [sdf < 0])


def _lying_cylinder(xl, yl, half_len, r):
    inside = (np.abs(xl) < half_len) & (np.abs(yl) < r)
    height = np.where(inside, r + np.sqrt(np.maximum(r * r - yl * yl, 0.0)), 0.0)
    return ShapeSample(height.astype(np.float32), [inside])


def _sphere(xl, yl, r):
    rho2 = xl * xl + yl * yl
    inside = rho2 < r * r
    height = np.where(inside, r + np.sqrt(np.maximum(r * r - rho2, 0.0)), 0.0)
    return ShapeSample(height.astype(np.float32), [inside])


def _mug(xl, yl, r, wall, h, floor, handle, handle_reach, handle_thick):
    rho = np.hypot(xl, yl)
    body = rho < r
    rim = body & (rho > r - wall)
    height = np.where(rim, h, np.where(body, floor, 0.0))
    parts = [rim, body]
    if handle:
        # Seen from above a loop handle is a bar sticking out radially; its top is an arc.
        bar = (xl > r - wall) & (xl < r + handle_reach) & (np.abs(yl) < handle_thick / 2)
        t = np.clip((xl - r) / max(handle_reach, 1e-6), 0.0, 1.0)
        handle_top = h * (0.55 + 0.35 * np.sqrt(np.maximum(1.0 - (2 * t - 1) ** 2, 0.0)))
        height = np.where(bar & ~body, handle_top, height)
        parts.append(bar & ~body)
    return ShapeSample(height.astype(np.float32), parts)


def _pen(xl, yl, half_len, r, cap_len, cap_r):
    height, inside = _capsule_height(xl, yl, half_len, r)
    if cap_len > 0:  # a clip / cap a little thicker at one end
        cap_h, cap_in = _capsule_height(xl - (half_len - cap_len / 2), yl, cap_len / 2, cap_r)
        height = np.maximum(height, cap_h)
        inside = inside | cap_in
    return ShapeSample(height.astype(np.float32), [inside])


def _tool(xl, yl, handle_half, handle_r, shaft_half, shaft_w, shaft_h, flat):
    # Handle centred at negative x, shaft (round rod or flat blade) continuing along +x.
    hx = xl + shaft_half
    handle_h, handle_in = _capsule_height(hx, yl, handle_half, handle_r)
    sx = xl - handle_half
    if flat:
        shaft_in = (np.abs(sx) < shaft_half) & (np.abs(yl) < shaft_w / 2)
        shaft_top = np.where(shaft_in, shaft_h, 0.0)
    else:
        shaft_top, shaft_in = _capsule_height(sx, yl, shaft_half, shaft_w / 2)
    height = np.maximum(handle_h, shaft_top)
    return ShapeSample(height.astype(np.float32), [handle_in, shaft_in & ~handle_in])


def _bowl(xl, yl, r, wall, h, floor):
    rho = np.hypot(xl, yl)
    body = rho < r
    rim = body & (rho > r - wall)
    inner_r = max(r - wall, 1e-6)
    # Spherical inside: steep just under the rim, flat at the bottom.
    inner = h - (h - floor) * np.sqrt(np.maximum(1.0 - (rho / inner_r) ** 2, 0.0))
    height = np.where(rim, h, np.where(body, np.minimum(inner, h), 0.0))
    return ShapeSample(height.astype(np.float32), [rim])


def _l_shape(xl, yl, len_a, len_b, w_a, w_b, h):
    # Arm A along x from the corner, arm B along y; the corner sits at the origin shifted back.
    ox, oy = xl + len_a / 2, yl + len_b / 2
    arm_a = (ox > 0) & (ox < len_a) & (oy > 0) & (oy < w_a)
    arm_b = (ox > 0) & (ox < w_b) & (oy > 0) & (oy < len_b)
    body = arm_a | arm_b
    return ShapeSample(np.where(body, h, 0.0).astype(np.float32), [arm_a, arm_b])


def _polygon(xl, yl, vertices, h):
    # Inside test of a star-shaped polygon by its radius in each direction (vectorised).
    angles = np.arctan2(yl, xl)
    rho = np.hypot(xl, yl)
    va = np.arctan2(vertices[:, 1], vertices[:, 0])
    order = np.argsort(va)
    va, vr = va[order], np.hypot(vertices[order, 0], vertices[order, 1])
    va_ext = np.concatenate([va[-1:] - 2 * np.pi, va, va[:1] + 2 * np.pi])
    vr_ext = np.concatenate([vr[-1:], vr, vr[:1]])
    # Straight edges between vertices: interpolate 1/r linearly in angle is close enough for
    # a random outline (it bows edges a little, which only adds variety).
    inv_r = np.interp(angles, va_ext, 1.0 / vr_ext)
    inside = rho * inv_r < 1.0
    return ShapeSample(np.where(inside, h, 0.0).astype(np.float32), [inside])


_EVALUATORS = {
    "box": _box, "cylinder": _cylinder, "lying_cylinder": _lying_cylinder, "sphere": _sphere,
    "mug": _mug, "pen": _pen, "tool": _tool, "bowl": _bowl, "l_shape": _l_shape, "polygon": _polygon,
}


# ----------------------------------------------------------------------------- sampling
def sample_object(rng: np.random.Generator, kind: str | None = None, size_scale: float = 1.0,
                  large_box_prob: float = 0.0) -> ObjectSpec:
    """Random object of ``kind`` (drawn by KIND_WEIGHTS when None); sizes in metres.

    ``large_box_prob``: the share of boxes drawn as packaged goods (a cereal or popcorn box) instead
    of the small flat boxes. With 0 nothing extra is drawn from ``rng``, so scenes stay as they were.
    """
    if kind is None:
        kind = str(rng.choice(KINDS, p=KIND_WEIGHTS / KIND_WEIGHTS.sum()))
    u = rng.uniform
    s = size_scale
    if kind == "box":
        if large_box_prob > 0 and rng.random() < large_box_prob:
            # Three sides as packaged goods have them, any one of them up: standing, on its side or flat.
            sides = [u(0.12, 0.30) * s, u(0.07, 0.20) * s, u(0.03, 0.08) * s]
            h = sides.pop(int(rng.integers(3)))
            a, b = sorted(sides, reverse=True)
            corner_max, bevel_max = 0.1, 0.004
        else:
            a, b = sorted([u(0.02, 0.20) * s, u(0.015, 0.09) * s], reverse=True)
            h = _log_uniform(rng, 0.006, 0.08)
            corner_max, bevel_max = 0.45, 0.006
        p = dict(half_a=a / 2, half_b=b / 2, h=h, corner=u(0.0, corner_max) * b / 2, bevel=u(0.001, bevel_max))
        radius = np.hypot(a, b) / 2
    elif kind == "cylinder":
        r = u(0.012, 0.045) * s
        p = dict(r=r, h=_log_uniform(rng, 0.02, 0.13), bevel=u(0.001, 0.004))
        radius = r
    elif kind == "lying_cylinder":
        r, length = u(0.008, 0.04) * s, u(0.05, 0.22) * s
        p = dict(half_len=length / 2, r=r)
        radius = np.hypot(length / 2, r)
    elif kind == "sphere":
        r = u(0.015, 0.045) * s
        p = dict(r=r)
        radius = r
    elif kind == "mug":
        r = u(0.025, 0.05) * s
        p = dict(r=r, wall=u(0.003, 0.008), h=u(0.05, 0.12), floor=u(0.005, 0.02), handle=bool(rng.random() < 0.8),
                 handle_reach=u(0.015, 0.035) * s, handle_thick=u(0.007, 0.016))
        radius = r + p["handle_reach"]
    elif kind == "pen":
        r, length = u(0.004, 0.009), u(0.08, 0.19) * s
        cap = u(0.02, 0.05) if rng.random() < 0.5 else 0.0
        p = dict(half_len=length / 2, r=r, cap_len=cap, cap_r=r * u(1.0, 1.4))
        radius = length / 2 + r
    elif kind == "tool":
        hh, hr = u(0.03, 0.06) * s, u(0.008, 0.017)
        sh, flat = u(0.03, 0.08) * s, bool(rng.random() < 0.5)
        p = dict(handle_half=hh, handle_r=hr, shaft_half=sh, flat=flat,
                 shaft_w=u(0.01, 0.03) if flat else u(0.004, 0.01), shaft_h=u(0.0015, 0.004))
        radius = hh + sh + hr
    elif kind == "bowl":
        r = u(0.04, 0.09) * s
        p = dict(r=r, wall=u(0.003, 0.01), h=u(0.03, 0.07), floor=u(0.004, 0.012))
        radius = r
    elif kind == "l_shape":
        p = dict(len_a=u(0.05, 0.16) * s, len_b=u(0.04, 0.12) * s, w_a=u(0.012, 0.04) * s, w_b=u(0.012, 0.04) * s,
                 h=_log_uniform(rng, 0.008, 0.05))
        radius = np.hypot(p["len_a"], p["len_b"]) / 2 + 0.01
    elif kind == "polygon":
        k = int(rng.integers(3, 10))
        base = u(0.02, 0.07) * s
        ang = np.sort(rng.uniform(0, 2 * np.pi, k)) if rng.random() < 0.5 else np.linspace(0, 2 * np.pi, k, endpoint=False)
        rad = base * rng.uniform(0.5, 1.0, k)
        if rng.random() < 0.3:  # star-like outline with concave notches
            rad[::2] *= u(0.45, 0.8)
        verts = np.stack([rad * np.cos(ang), rad * np.sin(ang) * u(0.4, 1.0)], axis=1)
        p = dict(vertices=verts, h=_log_uniform(rng, 0.008, 0.07))
        radius = float(np.hypot(verts[:, 0], verts[:, 1]).max())
    else:
        raise ValueError(f"unknown object kind {kind!r}; choose one of {', '.join(KINDS)}")
    return ObjectSpec(kind, p, float(radius))


def _log_uniform(rng: np.random.Generator, low: float, high: float) -> float:
    """Heights spread evenly in ratio: as many 6-20 mm flat things as 20-70 mm tall ones."""
    return float(np.exp(rng.uniform(np.log(low), np.log(high))))
