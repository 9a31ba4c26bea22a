"""The Jacquard dataset, and Jacquard-format folders (the synthetic scenes use the same layout).

Per scene ``<scene>`` (any folder below the root; the folder holding it is the object id):

* ``<scene>_RGB.png`` (1024 x 1024), ``<scene>_perfect_depth.tiff`` / ``<scene>_stereo_depth.tiff``
  (float32 metres, LZW; stereo marks holes with -1), ``<scene>_grasps.txt``: lines
  ``x;y;theta_degrees;opening;jaw_size`` with ``angle = -radians(theta)`` in our convention.

``size`` resizes every scene to ``size x size`` (default: keep the native size); the rectangles are
transformed with it. Depth is resized hole-aware: a pixel averages the valid depths it covers and
stays a hole only where all were holes.
"""
from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from grasp.imageio import read_depth, read_rgb
from grasp.inputs import hole_mask
from grasp.rectangle import Grasp
from training.data.base import Sample, check_index

DEPTH_KINDS = ("perfect", "stereo")
_RGB_SUFFIX = "_RGB.png"


def read_jacquard_grasps(path) -> list[Grasp]:
    """Grasps of a ``_grasps.txt`` file (``x;y;theta_deg;opening;jaw``); NaN lines are skipped."""
    p = Path(path)
    grasps = []
    for number, line in enumerate(p.read_text().splitlines(), 1):
        text = line.strip()
        if not text:
            continue
        fields = text.split(";")
        if len(fields) != 5:
            raise ValueError(f"{p}:{number}: expected 'x;y;theta;opening;jaw', got {text!r}")
        try:
            x, y, theta, opening, jaw = (float(v) for v in fields)
        except ValueError:
            raise ValueError(f"{p}:{number}: not numbers: {text!r}") from None
        if not all(math.isfinite(v) for v in (x, y, theta, opening, jaw)):
            continue
        if opening < 0 or jaw < 0:
            raise ValueError(f"{p}:{number}: negative opening or jaw size: {text!r}")
        grasps.append(Grasp(x, y, -math.radians(theta), opening, jaw))
    return grasps


def resize_affine(src_shape, dst_shape) -> np.ndarray:
    """2 x 3 affine taking pixel coordinates (centres at integers) of ``src_shape`` to ``dst_shape``."""
    sy, sx = dst_shape[0] / src_shape[0], dst_shape[1] / src_shape[1]
    return np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5]])


def resize_depth(depth: np.ndarray, shape) -> np.ndarray:
    """Area-resize depth to ``shape`` (rows, cols) averaging only valid pixels; holes become 0."""
    holes = hole_mask(depth)
    valid = (~holes).astype(np.float32)
    size = (int(shape[1]), int(shape[0]))
    total = cv2.resize(np.where(holes, 0.0, depth).astype(np.float32), size, interpolation=cv2.INTER_AREA)
    weight = cv2.resize(valid, size, interpolation=cv2.INTER_AREA)
    out = np.zeros_like(total)
    np.divide(total, weight, out=out, where=weight > 1e-6)
    return out


class JacquardDataset:
    """Jacquard scenes under ``root`` (see the module docstring); implements ``GraspDataset``."""

    def __init__(self, root, depth: str = "perfect", size: int | None = None):
        self.root = Path(root)
        if not self.root.is_dir():
            raise ValueError(f"Jacquard root is not a folder: {self.root}")
        if depth not in DEPTH_KINDS:
            raise ValueError(f"depth must be one of {DEPTH_KINDS}, got {depth!r}")
        if size is not None and int(size) < 1:
            raise ValueError(f"size must be a positive number of pixels, got {size}")
        self.depth_kind = depth
        self.size = None if size is None else int(size)
        rgb_paths = sorted(self.root.rglob("*" + _RGB_SUFFIX))
        if not rgb_paths:
            raise ValueError(f"no Jacquard scenes (*{_RGB_SUFFIX}) under {self.root}")
        self._scenes: list[tuple[Path, Path, Path]] = []
        for rgb in rgb_paths:
            stem = rgb.name[: -len(_RGB_SUFFIX)]
            depth_path = rgb.with_name(f"{stem}_{depth}_depth.tiff")
            grasps_path = rgb.with_name(f"{stem}_grasps.txt")
            for needed in (depth_path, grasps_path):
                if not needed.is_file():
                    raise ValueError(f"scene {rgb.parent.name}/{stem}: {needed.name} is missing")
            self._scenes.append((rgb, depth_path, grasps_path))

    def __len__(self) -> int:
        return len(self._scenes)

    @property
    def names(self) -> list[str]:
        return [rgb.name[: -len(_RGB_SUFFIX)] for rgb, _, _ in self._scenes]

    @property
    def object_ids(self) -> list[str]:
        return [rgb.parent.name for rgb, _, _ in self._scenes]

    def __getitem__(self, index: int) -> Sample:
        i = check_index(index, len(self))
        rgb_path, depth_path, grasps_path = self._scenes[i]
        rgb, depth = read_rgb(rgb_path), read_depth(depth_path)
        name = self.names[i]
        if depth.shape != rgb.shape[:2]:
            raise ValueError(f"{name}: depth is {depth.shape[1]}x{depth.shape[0]}, rgb {rgb.shape[1]}x{rgb.shape[0]}")
        grasps = read_jacquard_grasps(grasps_path)
        if self.size is not None and rgb.shape[:2] != (self.size, self.size):
            shape = (self.size, self.size)
            affine = resize_affine(rgb.shape[:2], shape)
            rgb = cv2.resize(rgb, (self.size, self.size), interpolation=cv2.INTER_AREA)
            depth = resize_depth(depth, shape)
            grasps = [g.transformed(affine) for g in grasps]
        return Sample(rgb, depth, grasps, name, rgb_path.parent.name)
