"""Training augmentation (paper 4.5): rotation +-30 deg, a random crop keeping 85 %, horizontal flip p=0.5;
and, beyond the paper, a random tilt of the depth (``depth_tilt_m``) and a random colour cast
(``colour_jitter``), a colour dropout (``colour_dropout``) and windows anywhere in the image
(``random_window``).

Everything is one 2 x 3 affine applied once (``cv2.warpAffine``) to RGB and depth, and through
``Grasp.transformed`` to the rectangles, so pixels and labels cannot drift apart.

A *view* maps source pixels to the network's ``out_shape`` (``base``: a crop or a resize, see
``training.data.torch_dataset``); ``random_affine`` composes the augmentation in the output frame,
about the output centre, on top of it. Pixel centres are at integer coordinates.
No augmentation at test time: use the base affine alone.

The depth tilt adds a random plane to the depth (metres, holes left as holes): the network input
is ``d - mean(d)``, so a table seen obliquely reaches it as a ramp, and a network that learnt one
camera's ramps reads another's as objects (measured on real Cornell crops: removing the fitted
plane from the input alone raised the shipped model's top-1 from 0.65 to 0.88). The colour cast
(white balance, exposure, saturation) stands in for cameras and tables that synthetic textures do
not cover: the network leans on colour far more than on depth (without colour the shipped model's
top-1 on real Cornell falls to 0.20). The colour dropout shows some views with flat grey colour, so
the network must also find grasps in the depth alone, where synthetic and real scenes agree more
than in their colours. A view centred on the grasps never shows the image's periphery (table and
board edges, the floor beyond them), where a robot's camera, which the service runs over the whole
frame, puts strong peaks; ``random_window`` shows some views elsewhere, with the grasps they hold
(often none), so those places are learnt as places without grasps. ``colour_patches`` paints
flat-coloured shapes on the colour image alone, the depth and the grasps unchanged: real tables
have colour edges with no step in the depth (a board's edge level with the clutter beside it),
where the network put its peaks.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Sequence

import cv2
import numpy as np

from grasp.rectangle import Grasp


@dataclass(frozen=True)
class AugmentConfig:
    max_rotation_deg: float = 30.0
    crop_fraction: float = 0.85     # side of the random crop, as a fraction of the view
    scale_jitter: float = 0.0       # the crop's side times 1 +- this (log-uniform): objects at other scales
    flip_probability: float = 0.5
    depth_tilt_m: float = 0.0       # largest change of the added plane across the view, per axis
    colour_jitter: float = 0.0      # relative range of the random channel gains, exposure and saturation
    colour_dropout: float = 0.0     # probability that a view's colour is replaced by flat grey (depth only)
    random_window: float = 0.0      # probability that a view is a window anywhere in the image, not on the grasps
    colour_patches: float = 0.0     # probability that flat-coloured shapes are painted on a view's colour only
    max_shift: float = 0.0          # the view's content moved by up to +- this share of its side, per axis

    def __post_init__(self) -> None:
        for item in dataclasses.fields(self):  # a TOML string or bool would pass the ranges below
            value = getattr(self, item.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"{item.name} must be a number, got {value!r}")
        if not 0.0 <= self.max_rotation_deg <= 180.0:
            raise ValueError(f"max_rotation_deg must be in [0, 180], got {self.max_rotation_deg}")
        if not 0.0 < self.crop_fraction <= 1.0:
            raise ValueError(f"crop_fraction must be in (0, 1], got {self.crop_fraction}")
        if not 0.0 <= self.scale_jitter < 1.0:
            raise ValueError(f"scale_jitter must be in [0, 1), got {self.scale_jitter}")
        if not 0.0 <= self.flip_probability <= 1.0:
            raise ValueError(f"flip_probability must be in [0, 1], got {self.flip_probability}")
        if not 0.0 <= self.depth_tilt_m <= 1.0:
            raise ValueError(f"depth_tilt_m must be in [0, 1] metres, got {self.depth_tilt_m}")
        if not 0.0 <= self.colour_jitter < 1.0:
            raise ValueError(f"colour_jitter must be in [0, 1), got {self.colour_jitter}")
        if not 0.0 <= self.colour_dropout <= 1.0:
            raise ValueError(f"colour_dropout must be in [0, 1], got {self.colour_dropout}")
        if not 0.0 <= self.random_window <= 1.0:
            raise ValueError(f"random_window must be in [0, 1], got {self.random_window}")
        if not 0.0 <= self.colour_patches <= 1.0:
            raise ValueError(f"colour_patches must be in [0, 1], got {self.colour_patches}")
        if not 0.0 <= self.max_shift <= 0.5:
            raise ValueError(f"max_shift must be in [0, 0.5] of the view's side, got {self.max_shift}")


def _homogeneous(affine) -> np.ndarray:
    m = np.eye(3)
    m[:2] = np.asarray(affine, dtype=np.float64)
    return m


def compose(*affines) -> np.ndarray:
    """The affine applying ``affines[0]`` first, then ``affines[1]``, ... (2 x 3 each)."""
    total = np.eye(3)
    for a in affines:
        total = _homogeneous(a) @ total
    return total[:2]


def random_affine(rng: np.random.Generator, out_shape: Sequence[int], config: AugmentConfig = AugmentConfig()) -> np.ndarray:
    """A random augmentation, 2 x 3, acting on output coordinates of an ``out_shape`` (rows, cols) view."""
    h, w = int(out_shape[0]), int(out_shape[1])
    cx, cy = (w - 1) / 2.0, (h - 1) / 2.0
    angle = rng.uniform(-config.max_rotation_deg, config.max_rotation_deg)
    # cv2's positive angle is counter-clockwise as seen, like our grasp angle.
    rotation = cv2.getRotationMatrix2D((cx, cy), angle, 1.0)
    # Crop a window of crop_fraction of the view at a random place, and zoom it back to the view.
    f = config.crop_fraction
    if config.scale_jitter > 0:  # drawn only when asked, so the other draws repeat without it
        f *= np.exp(rng.uniform(-1.0, 1.0) * np.log1p(config.scale_jitter))
    shift_x = rng.uniform(-0.5, 0.5) * (1.0 - f) * w
    shift_y = rng.uniform(-0.5, 0.5) * (1.0 - f) * h
    zoom = np.array([[1 / f, 0.0, cx - (cx + shift_x) / f], [0.0, 1 / f, cy - (cy + shift_y) / f]])
    parts = [rotation, zoom]
    if rng.random() < config.flip_probability:
        parts.append(np.array([[-1.0, 0.0, w - 1.0], [0.0, 1.0, 0.0]]))
    if config.max_shift > 0:  # drawn last and only when asked, so the other draws repeat without it
        move_x, move_y = rng.uniform(-config.max_shift, config.max_shift, size=2) * (w, h)
        parts.append(np.array([[1.0, 0.0, move_x], [0.0, 1.0, move_y]]))
    return compose(*parts)


def warp_sample(rgb: np.ndarray, depth: np.ndarray, grasps: Sequence[Grasp], affine,
                out_shape: Sequence[int]) -> tuple[np.ndarray, np.ndarray, list[Grasp]]:
    """``rgb``, ``depth`` and ``grasps`` through ``affine`` (source -> output) into ``out_shape``.

    RGB is interpolated bilinearly; depth takes the nearest pixel so holes are not smeared into
    false depths; the border is reflected. Grasps whose centre leaves the view are dropped.
    """
    h, w = int(out_shape[0]), int(out_shape[1])
    a = np.asarray(affine, dtype=np.float64)
    out_rgb = cv2.warpAffine(rgb, a, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)
    out_depth = cv2.warpAffine(depth.astype(np.float32), a, (w, h), flags=cv2.INTER_NEAREST,
                               borderMode=cv2.BORDER_REFLECT_101)
    moved = [g.transformed(a) for g in grasps if g.is_valid]
    inside = [g for g in moved if -0.5 <= g.x < w - 0.5 and -0.5 <= g.y < h - 0.5]
    return out_rgb, out_depth, inside



def random_depth_tilt(rng: np.random.Generator, depth: np.ndarray, max_change_m: float) -> np.ndarray:
    """``depth`` plus a plane whose change across the view is uniform in +-``max_change_m`` along
    each axis; holes (0, NaN, inf) stay holes. ``max_change_m = 0`` returns ``depth`` unchanged."""
    if max_change_m <= 0:
        return depth
    h, w = depth.shape
    gx, gy = rng.uniform(-max_change_m, max_change_m, 2)
    ramp = (gx * (np.arange(w, dtype=np.float32) / max(w - 1, 1) - 0.5))[None, :] \
        + (gy * (np.arange(h, dtype=np.float32) / max(h - 1, 1) - 0.5))[:, None]
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(depth) & (depth > 0)
    # A plane that would push a pixel to or behind the camera is no camera's view: clamp it.
    return np.where(valid, np.maximum(depth + ramp, 1e-3), depth).astype(np.float32)


def random_colour(rng: np.random.Generator, rgb: np.ndarray, strength: float) -> np.ndarray:
    """``rgb`` (uint8) under a random white balance (a gain per channel), exposure (one gain) and
    saturation (blend with its grey), each drawn from ``1 +- strength``; ``strength = 0``: unchanged."""
    if strength <= 0:
        return rgb
    gains = rng.uniform(1 - strength, 1 + strength, 3) * rng.uniform(1 - strength, 1 + strength)
    saturation = rng.uniform(1 - strength, 1 + strength)
    out = rgb.astype(np.float32) * gains.astype(np.float32)
    grey = out.mean(axis=2, keepdims=True)
    out = grey + np.float32(saturation) * (out - grey)
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)


def random_colour_dropout(rng: np.random.Generator, rgb: np.ndarray, probability: float) -> np.ndarray:
    """``rgb`` replaced, with ``probability``, by flat grey of its mean brightness (the network input
    subtracts each channel's mean, so its colour channels become 0); ``probability = 0``: unchanged,
    and nothing is drawn, so the other augmentations repeat without it."""
    if probability <= 0 or rng.random() >= probability:
        return rgb
    return np.full_like(rgb, int(round(float(rgb.mean()))))


PATCHES_MAX = 4


def random_colour_patches(rng: np.random.Generator, rgb: np.ndarray, probability: float) -> np.ndarray:
    """``rgb`` with, at ``probability``, 1 to ``PATCHES_MAX`` rotated rectangles of random flat colours
    (each side 10-50 % of the view's) painted on it; ``probability = 0``: unchanged, nothing drawn."""
    if probability <= 0 or rng.random() >= probability:
        return rgb
    h, w = rgb.shape[:2]
    out = rgb.copy()
    for _ in range(int(rng.integers(1, PATCHES_MAX + 1))):
        centre = (float(rng.uniform(0, w)), float(rng.uniform(0, h)))
        sides = (float(rng.uniform(0.1, 0.5) * w), float(rng.uniform(0.1, 0.5) * h))
        corners = cv2.boxPoints((centre, sides, float(rng.uniform(0, 180)))).astype(np.int32)
        cv2.fillConvexPoly(out, corners, tuple(int(c) for c in rng.integers(0, 256, 3)))
    return out
