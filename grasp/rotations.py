"""Test-time rotations: the network run on its input turned by quarter turns, the maps averaged.

The network is trained on views rotated by at most 30 degrees, and some of its Q peaks depend on
the view's orientation (a lighting direction, a shadow side): turned by a quarter turn it finds
other peaks. Averaging the maps of the input turned by 0, 90, 180 and 270 degrees keeps the peaks
that every orientation agrees on (measured in docs/experiments.md, "Test-time rotations").

``turned(tensor, k)`` turns a ``C x H x W`` input by ``k`` quarter turns (counter-clockwise as
displayed, ``np.rot90``); ``unturned(maps, k)`` turns the maps of that input back: the pixels by
``-k`` quarter turns and the angle by ``-k * 90`` degrees, which for the doubled angle's cos/sin is
a sign ``(-1)^k``. ``average`` is the pixelwise mean of maps of the same shape, with the mean
length of the views' ``(cos2, sin2)`` vectors: against it the averaged vector's length is the views'
agreement on the angle (``grasp.maps.angle_agreement``), 1 where all point the same way. ``decode``
ranks the peaks by mean Q times it: the peaks that every orientation agrees on include their angle.
"""
from __future__ import annotations

from typing import Sequence

import cv2
import numpy as np

from grasp.maps import MAP_NAMES, GraspMaps

#: The choices a caller has: the input alone, or all four quarter turns.
ROTATION_CHOICES = (1, 4)
#: ``rotations="auto"`` turns inputs whose sides are at most this many network pixels, the scale of
#: the training views (224): measured, the turns gain on such ROIs (a window around an object, the
#: default centred square) and lose on whole camera frames, where they also cost 4x a large input.
AUTO_ROTATIONS_MAX_SIDE = 256


def auto_rotations(network_shape: tuple[int, int]) -> int:
    """What ``rotations="auto"`` runs for a network input of ``(height, width)`` pixels: 4 or 1."""
    return 4 if max(network_shape) <= AUTO_ROTATIONS_MAX_SIDE else 1


def turns_for(rotations: int) -> tuple[int, ...]:
    """The quarter turns (0-3) that ``rotations`` stands for."""
    if rotations not in ROTATION_CHOICES:
        raise ValueError(f"rotations must be one of {', '.join(map(str, ROTATION_CHOICES))}, got {rotations!r}")
    return tuple(range(rotations))


def turned(tensor: np.ndarray, k: int) -> np.ndarray:
    """A ``C x H x W`` array turned by ``k`` quarter turns (``C x W x H`` for odd ``k``), contiguous."""
    return np.ascontiguousarray(np.rot90(tensor, k, axes=(-2, -1)))


def unturned(maps: GraspMaps, k: int) -> GraspMaps:
    """The maps of an input turned by ``k`` quarter turns, in the unturned input's pixels and angles."""
    sign = np.float32(-1.0 if k % 2 else 1.0)  # 2 * (angle - k * 90 deg) = 2 * angle - k * 180 deg
    back = [np.rot90(getattr(maps, name), -k) for name in MAP_NAMES]
    return GraspMaps(back[0], back[1] * sign, back[2] * sign, back[3])


def average(maps: Sequence[GraspMaps]) -> GraspMaps:
    if not maps:
        raise ValueError("average needs at least one set of maps")
    if len(maps) == 1:
        return maps[0]
    return GraspMaps(*(np.mean([getattr(m, name) for m in maps], axis=0) for name in MAP_NAMES),
                     view_lengths=sum(cv2.magnitude(m.cos2, m.sin2) for m in maps) / np.float32(len(maps)))
