"""Training augmentation (paper 4.5): rotation +-30 deg, a random crop keeping 85 %, horizontal flip p=0.5.

Everything is one 2 x 3 affine applied once (``cv2.warpAffine``) to RGB and depth, and through
``Grasp.transformed`` to the rectangles, so pixels and labels cannot drift apart.

A *view* maps source pixels to the network's ``out_shape`` (``base``: a crop or a resize, see
``training.data.torch_dataset``); ``random_affine`` composes the augmentation in the output frame,
about the output centre, on top of it. Pixel centres are at integer coordinates.
No augmentation at test time: use the base affine alone.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import cv2
import numpy as np

from grasp.rectangle import Grasp


@dataclass(frozen=True)
class AugmentConfig:
    max_rotation_deg: float = 30.0
    crop_fraction: float = 0.85     # side of the random crop, as a fraction of the view
    flip_probability: float = 0.5

    def __post_init__(self) -> None:
        if not 0.0 <= self.max_rotation_deg <= 180.0:
            raise ValueError(f"max_rotation_deg must be in [0, 180], got {self.max_rotation_deg}")
        if not 0.0 < self.crop_fraction <= 1.0:
            raise ValueError(f"crop_fraction must be in (0, 1], got {self.crop_fraction}")
        if not 0.0 <= self.flip_probability <= 1.0:
            raise ValueError(f"flip_probability must be in [0, 1], got {self.flip_probability}")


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
    shift_x = rng.uniform(-0.5, 0.5) * (1.0 - f) * w
    shift_y = rng.uniform(-0.5, 0.5) * (1.0 - f) * h
    zoom = np.array([[1 / f, 0.0, cx - (cx + shift_x) / f], [0.0, 1 / f, cy - (cy + shift_y) / f]])
    parts = [rotation, zoom]
    if rng.random() < config.flip_probability:
        parts.append(np.array([[-1.0, 0.0, w - 1.0], [0.0, 1.0, 0.0]]))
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

