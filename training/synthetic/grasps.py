"""Ground-truth grasps from the geometry: antipodal jaw placements on an object's parts.

Work happens on the table grid (metres, seen from above). For a part's footprint mask, a line
through a sample point leaves the part at two boundary points; the pair is a grasp when both
boundary normals lie within a friction cone of the line (antipodal), the chord fits the gripper
and the jaws have room beside the contacts (no other part of the scene in the way).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class GripperSpec:
    """The gripper the labels are made for."""

    max_opening_m: float = 0.11       # jaws' stroke
    max_opening_px: float = 150.0     # at 640 px image width (the width map's scale, WIDTH_SCALE)
    jaw_px: tuple[float, float] = (18.0, 32.0)   # Cornell's jaw sizes (measured 21-37 px)
    friction_deg: float = 20.0        # half angle of the antipodal cone
    extra_scale: tuple[float, float] = (1.05, 1.2)       # opening = chord * this + extra_m
    extra_m: tuple[float, float] = (0.022, 0.04)         # Cornell: a 10 px pen gets a 25-28 px opening
    # Annotators grasp an elongated part away from its ends: no label within this fraction of the
    # part's length from either end (0: labels anywhere an antipodal chord fits).
    end_margin: float = 0.0


@dataclass(frozen=True)
class GridGrasp:
    """An antipodal grasp on the table grid: contacts in (row, column) cells, heights in metres."""

    p1: np.ndarray
    p2: np.ndarray
    top: float          # highest point of the object along the chord
    score: float


def antipodal_grasps(rng: np.random.Generator, part: np.ndarray, heights: np.ndarray, res: float,
                     spec: GripperSpec, jaw_half_m: float, max_chord_m: float, n_max: int,
                     n_samples: int = 160) -> list[GridGrasp]:
    """Up to ``n_max`` diverse antipodal grasps on the bool mask ``part`` (a window of the grid).

    ``heights`` is the whole scene's height field over the same window, so the jaws' clearance
    accounts for neighbouring objects.
    """
    if part.sum() < 4:
        return []
    size = part.shape
    dist = cv2.distanceTransform(np.pad(part, 1).astype(np.uint8), cv2.DIST_L2, 3)[1:-1, 1:-1]
    smooth = cv2.GaussianBlur(part.astype(np.float32), (0, 0), 1.2)
    grad_j = cv2.Sobel(smooth, cv2.CV_32F, 1, 0, ksize=3)
    grad_i = cv2.Sobel(smooth, cv2.CV_32F, 0, 1, ksize=3)

    cells = np.argwhere(part)
    weights = dist[part].astype(np.float64) ** 2  # favour the middle of the part
    picks = cells[rng.choice(len(cells), size=n_samples, p=weights / weights.sum())]
    centre = picks + rng.uniform(-0.5, 0.5, picks.shape)
    ang = rng.uniform(0.0, np.pi, n_samples)
    direction = np.stack([np.sin(ang), np.cos(ang)], axis=1)  # (d_row, d_col)

    max_cells = max_chord_m / res
    s = np.arange(0.5, max_cells + 1.0, 0.5)
    s1 = _exit_distance(part, centre, -direction, s)
    s2 = _exit_distance(part, centre, direction, s)
    ok = np.isfinite(s1) & np.isfinite(s2) & ((s1 + s2) <= max_cells) & ((s1 + s2) * res >= 0.003)
    s1, s2 = np.where(ok, s1, 0.0), np.where(ok, s2, 0.0)
    p1 = centre - direction * s1[:, None]
    p2 = centre + direction * s2[:, None]

    if spec.end_margin > 0:
        ok &= ~_near_part_end(cells, 0.5 * (p1 + p2), spec.end_margin)

    n1 = _normal_at(grad_i, grad_j, p1)
    n2 = _normal_at(grad_i, grad_j, p2)
    cos_cone = np.cos(np.radians(spec.friction_deg))
    a1 = np.sum(n1 * -direction, axis=1)
    a2 = np.sum(n2 * direction, axis=1)
    ok &= (a1 > cos_cone) & (a2 > cos_cone)

    result: list[GridGrasp] = []
    for k in np.argsort(-(np.minimum(a1, a2) + rng.uniform(0, 0.05, n_samples))):
        if not ok[k]:
            continue
        top = _max_along(heights, p1[k], p2[k])
        if top <= 0 or not _jaws_clear(heights, p1[k], p2[k], direction[k], top, res, jaw_half_m, size):
            continue
        mid = 0.5 * (p1[k] + p2[k])
        if any(_similar(mid, direction[k], g, res) for g in result):
            continue
        result.append(GridGrasp(p1[k], p2[k], top, float(min(a1[k], a2[k]))))
        if len(result) >= n_max:
            break
    return result


def _near_part_end(cells: np.ndarray, points: np.ndarray, margin: float, min_aspect: float = 1.5) -> np.ndarray:
    """Which ``points`` lie within ``margin`` x length of either end of an elongated part.

    The part's length runs along the main axis of its cells; a part whose axes differ by less than
    ``min_aspect`` (a sphere, a mug's rim) has no ends.
    """
    mean = cells.mean(axis=0)
    cov = np.cov((cells - mean).T) if len(cells) > 2 else np.eye(2)
    values, vectors = np.linalg.eigh(cov)
    if values[1] < min_aspect ** 2 * max(values[0], 1e-9):
        return np.zeros(len(points), bool)
    axis = vectors[:, 1]
    along = (cells - mean) @ axis
    lo, hi = along.min(), along.max()
    t = (points - mean) @ axis
    band = margin * (hi - lo)
    return (t < lo + band) | (t > hi - band)


def _exit_distance(mask, centre, direction, steps):
    """Distance along ``direction`` at which each line first leaves ``mask`` (inf if it never does)."""
    pos = centre[:, None, :] + direction[:, None, :] * steps[None, :, None]
    i = np.rint(pos[..., 0]).astype(np.intp)
    j = np.rint(pos[..., 1]).astype(np.intp)
    inside_grid = (i >= 0) & (i < mask.shape[0]) & (j >= 0) & (j < mask.shape[1])
    inside = inside_grid & mask[np.clip(i, 0, mask.shape[0] - 1), np.clip(j, 0, mask.shape[1] - 1)]
    out = ~inside
    first = np.argmax(out, axis=1)
    found = out.any(axis=1)
    return np.where(found, steps[first] - 0.25, np.inf)


def _normal_at(grad_i, grad_j, points):
    i = np.clip(np.rint(points[:, 0]).astype(np.intp), 0, grad_i.shape[0] - 1)
    j = np.clip(np.rint(points[:, 1]).astype(np.intp), 0, grad_i.shape[1] - 1)
    n = -np.stack([grad_i[i, j], grad_j[i, j]], axis=1)  # outward = down the mask's slope
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-9)


def _max_along(heights, p1, p2):
    n = int(np.ceil(np.linalg.norm(p2 - p1))) + 2
    pts = p1[None, :] + (p2 - p1)[None, :] * np.linspace(0, 1, n)[:, None]
    i = np.clip(np.rint(pts[:, 0]).astype(np.intp), 0, heights.shape[0] - 1)
    j = np.clip(np.rint(pts[:, 1]).astype(np.intp), 0, heights.shape[1] - 1)
    return float(heights[i, j].max())


def _jaws_clear(heights, p1, p2, direction, top, res, jaw_half_m, size):
    """Both jaws (a few mm thick) fit beside the contacts, low enough.

    Only the middle half of each jaw's width is checked: the jaw sizes of the labels are loose
    (Cornell's vary by half), and a jaw's corners may overhang a curved rim.
    """
    across = np.array([-direction[1], direction[0]])
    gap = np.arange(1.0, max(0.005 / res, 1.5) + 1)                # jaw thickness beside the contact
    lateral = np.linspace(-0.5 * jaw_half_m / res, 0.5 * jaw_half_m / res, 5)
    limit = top - min(0.4 * top, 0.006)
    for contact, sign in ((p1, -1.0), (p2, 1.0)):
        pts = contact[None, None, :] + sign * direction * gap[:, None, None] + across * lateral[None, :, None]
        i = np.rint(pts[..., 0]).astype(np.intp)
        j = np.rint(pts[..., 1]).astype(np.intp)
        if (i < 0).any() or (j < 0).any() or (i >= size[0]).any() or (j >= size[1]).any():
            return False
        if (heights[i, j] >= limit).any():
            return False
    return True


def _similar(mid, direction, other: GridGrasp, res):
    """Two grasps too alike to both keep: centres within 6 mm and axes within 25 degrees."""
    other_mid = 0.5 * (other.p1 + other.p2)
    other_dir = (other.p2 - other.p1) / max(np.linalg.norm(other.p2 - other.p1), 1e-9)
    near = np.linalg.norm(mid - other_mid) * res < 0.006
    parallel = abs(float(np.dot(direction, other_dir))) > np.cos(np.radians(25))
    return near and parallel
