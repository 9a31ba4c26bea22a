"""The region of interest around the objects on the support surface, found in the depth alone.

A whole camera frame shows more than the objects: the table's edges, shelves, the robot's own base.
The network's strongest peaks often sit on those (strong edges it never saw in its training views,
which are centred on the objects), so the service can crop to the objects first (``roi=auto``):

1. fit the support plane to the whole frame (``grasp.checks.fit_support``), and work on the frame
   reduced to at most ``REGION_WORK_SIDE`` pixels on its longer side (nearest neighbour), so that
   time and memory stay those of a VGA frame whatever the camera;
2. mark the valid pixels standing at least ``REGION_MIN_HEIGHT`` above it, and open the mask
   (a ``REGION_OPENING``-pixel square) to drop sensor speckle;
3. keep the connected blobs of at least ``REGION_MIN_AREA`` of the frame that do not touch the
   frame's border: objects on a table lie inside the view, while the fixtures, the room and
   clutter beyond the table run off it;
4. take the box around the blobs kept, widened by ``REGION_MARGIN`` of its side (room for the
   fingers and the context the network sees in training), squared, at least ``REGION_MIN_SIDE``
   pixels (or, given the focal length, a side in metres: the service asks for a training view's
   side), and shifted to lie inside the frame.

``None`` where no plane or no blob is found (the caller then uses the whole frame). The plane is
fitted in the form ``1 / z = a u + b v + c``, exact for z-depth cameras; on range images (Cornell's
distance from the camera) it bends over a whole frame and the heights, hence the box, are unreliable.
"""
from __future__ import annotations

import cv2
import numpy as np

from grasp.checks import SupportPlane, fit_support
from grasp.inputs import hole_mask

# Above the checks' on_object height (5 mm): a box is drawn around pixels, so a little sensor noise
# on the table must not count as an object.
REGION_MIN_HEIGHT = 0.01     # metres above the support plane
REGION_OPENING = 5           # pixels, side of the opening's square (speckle smaller than this is dropped)
REGION_MIN_AREA = 5e-4       # of the frame's pixels, for a blob to count as an object (154 at 640 x 480)
REGION_MARGIN = 0.5          # the box grows by this share of its side (a quarter on each side)
REGION_MIN_SIDE = 96         # pixels of the image as sent: a small object keeps some table around it
REGION_WORK_SIDE = 640       # pixels, the longer side of the frame the mask is made on (at most)


def object_mask(depth: np.ndarray, plane: SupportPlane) -> np.ndarray:
    """Valid pixels standing at least ``REGION_MIN_HEIGHT`` above ``plane``, speckle removed (uint8 0/1)."""
    rows, cols = np.indices(depth.shape, dtype=np.float32)
    with np.errstate(invalid="ignore"):
        above = (plane.height(cols, rows, depth) >= REGION_MIN_HEIGHT) & ~hole_mask(depth)
    kernel = np.ones((REGION_OPENING, REGION_OPENING), np.uint8)
    return cv2.morphologyEx(above.astype(np.uint8), cv2.MORPH_OPEN, kernel)


def object_region(depth, fx: float | None = None,
                  min_side_m: float | None = None) -> tuple[int, int, int, int] | None:
    """``(x, y, w, h)`` around the objects standing on the support (see the module docstring), or None.

    With the focal length ``fx`` (pixels) and ``min_side_m`` the box is at least ``min_side_m`` across
    at the median depth of the box around the objects, instead of ``REGION_MIN_SIDE`` pixels: the
    same share of the table whatever the camera's resolution and distance."""
    d = np.asarray(depth, dtype=np.float32)
    if d.ndim != 2:
        raise ValueError(f"depth must be a 2-D H x W array, got shape {d.shape}")
    height, width = d.shape
    factor = min(1.0, REGION_WORK_SIDE / max(height, width))
    small = d if factor == 1.0 else cv2.resize(d, (max(1, round(width * factor)), max(1, round(height * factor))),
                                               interpolation=cv2.INTER_NEAREST)
    plane = fit_support(small)
    if plane is None:
        return None
    rows, cols = small.shape
    _, _, stats, _ = cv2.connectedComponentsWithStats(object_mask(small, plane), connectivity=8)
    boxes = [(x, y, x + w, y + h) for x, y, w, h, area in stats[1:]
             if area >= REGION_MIN_AREA * rows * cols
             and x > 0 and y > 0 and x + w < cols and y + h < rows]
    if not boxes:
        return None
    corners = np.array(boxes) / np.array([cols / width, rows / height] * 2)  # back to the image's pixels
    left, top = corners[:, :2].min(axis=0)
    right, bottom = corners[:, 2:].max(axis=0)
    min_side = float(REGION_MIN_SIDE)
    if fx is not None and min_side_m is not None:
        around = d[int(top):int(np.ceil(bottom)), int(left):int(np.ceil(right))]
        min_side = min_side_m * fx / float(np.median(around[~hole_mask(around)]))
    side = max(right - left, bottom - top) * (1 + REGION_MARGIN)
    side_x = int(round(min(max(side, min_side), width)))
    side_y = int(round(min(max(side, min_side), height)))
    x = int(np.clip(round((left + right - side_x) / 2), 0, width - side_x))
    y = int(np.clip(round((top + bottom - side_y) / 2), 0, height - side_y))
    return x, y, side_x, side_y
