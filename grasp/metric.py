"""The rectangle metric (docs/conventions.md, "Evaluation").

A predicted grasp matches a ground-truth rectangle when their angles differ (modulo pi) by less
than 30 degrees and the IoU of the exact rotated rectangles is above 0.25. Ground-truth rectangles
with NaN corners are skipped.

The IoU clips one rectangle by the other (Sutherland-Hodgman, float64). Both are convex, so the
clip is exact; unlike ``cv2.intersectConvexConvex`` (float32, odd results for identical or
edge-sharing polygons) ``iou(g, g)`` is 1 to rounding.
"""
from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

from grasp.constants import ANGLE_THRESHOLD_DEG, IOU_THRESHOLD
from grasp.rectangle import Grasp, wrap_angle


def polygon_area(points: np.ndarray) -> float:
    """Signed area (shoelace), positive for counter-clockwise in a y-up frame."""
    if len(points) < 3:
        return 0.0
    x, y = points[:, 0], points[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def _clip_convex(subject: np.ndarray, clip: np.ndarray) -> np.ndarray:
    """Part of convex polygon ``subject`` inside convex polygon ``clip`` (positively oriented)."""
    output = subject
    n = len(clip)
    for i in range(n):
        if len(output) == 0:
            break
        a, b = clip[i], clip[(i + 1) % n]
        edge = b - a
        # > 0 inside (left of the edge), for the positively oriented clip polygon.
        side = edge[0] * (output[:, 1] - a[1]) - edge[1] * (output[:, 0] - a[0])
        kept = []
        m = len(output)
        for j in range(m):
            p, q = output[j], output[(j + 1) % m]
            sp, sq = side[j], side[(j + 1) % m]
            if sp >= 0:
                kept.append(p)
            if (sp >= 0) != (sq >= 0):
                t = sp / (sp - sq)
                kept.append(p + t * (q - p))
        output = np.array(kept) if kept else np.empty((0, 2))
    return output


def intersection_area(a: Grasp, b: Grasp) -> float:
    """Area of the intersection of two grasp rectangles (pixels squared)."""
    pa, pb = a.corners(), b.corners()
    if polygon_area(pa) < 0:
        pa = pa[::-1]
    if polygon_area(pb) < 0:
        pb = pb[::-1]
    return abs(polygon_area(_clip_convex(pa, pb)))


def iou(a: Grasp, b: Grasp) -> float:
    """Intersection over union of the exact rotated rectangles; 0 for a NaN or empty rectangle."""
    if not (a.is_valid and b.is_valid):
        return 0.0
    area_a, area_b = a.length * a.width, b.length * b.width
    if area_a <= 0 or area_b <= 0:
        return 0.0
    inter = min(intersection_area(a, b), area_a, area_b)
    return inter / (area_a + area_b - inter)


def angle_difference(a, b) -> float:
    """Absolute difference of two grasp angles modulo pi, in ``[0, pi/2]`` (Grasps or radians)."""
    angle_a = a.angle if isinstance(a, Grasp) else float(a)
    angle_b = b.angle if isinstance(b, Grasp) else float(b)
    return abs(wrap_angle(angle_a - angle_b))


def is_match(pred: Grasp, gt: Grasp, iou_threshold: float = IOU_THRESHOLD,
             angle_threshold_deg: float = ANGLE_THRESHOLD_DEG) -> bool:
    """True when ``pred`` is within the angle threshold of ``gt`` and their IoU is above the threshold."""
    if not (pred.is_valid and gt.is_valid):
        return False
    if angle_difference(pred, gt) >= math.radians(angle_threshold_deg):
        return False
    return iou(pred, gt) > iou_threshold


def grasp_success(pred: Grasp | None, gts: Iterable[Grasp], iou_threshold: float = IOU_THRESHOLD,
                  angle_threshold_deg: float = ANGLE_THRESHOLD_DEG) -> bool:
    """True when ``pred`` matches at least one valid ground truth (``None``: no prediction, False)."""
    if pred is None:
        return False
    return any(is_match(pred, gt, iou_threshold, angle_threshold_deg) for gt in gts if gt.is_valid)
