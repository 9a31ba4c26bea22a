"""Pinhole camera over a table: plane intersections and ray-marching of the objects' height field.

World frame: the table top is the plane z = 0, z up. A pixel's ray is ``C + t * D`` with ``D``
scaled so that its camera-z component is 1: ``t`` is then the pixel's z-depth directly.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

_CHUNK = 16384  # rays ray-marched at once (bounds the memory of the sample arrays)


@dataclass(frozen=True)
class Camera:
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    rotation: np.ndarray   # 3 x 3, columns = camera x, y, z axes in world coordinates
    centre: np.ndarray     # camera centre in world coordinates

    @staticmethod
    def looking_at(target, distance, tilt, azimuth, roll, fx, fy, cx, cy, width, height) -> "Camera":
        """Camera ``distance`` metres from ``target`` along its optical axis, tilted ``tilt`` radians
        from looking straight down; the far side of the table is at the top of the image."""
        ct, st = np.cos(tilt), np.sin(tilt)
        x_c = np.array([1.0, 0.0, 0.0])
        y_c = np.array([0.0, -ct, -st])
        z_c = np.array([0.0, st, -ct])
        rot = np.stack([x_c, y_c, z_c], axis=1)
        ca, sa = np.cos(azimuth), np.sin(azimuth)
        rz = np.array([[ca, -sa, 0.0], [sa, ca, 0.0], [0.0, 0.0, 1.0]])
        cr, sr = np.cos(roll), np.sin(roll)
        roll_m = np.array([[cr, -sr, 0.0], [sr, cr, 0.0], [0.0, 0.0, 1.0]])  # about the optical axis
        rot = rz @ rot @ roll_m
        centre = np.asarray(target, float) - distance * rot[:, 2]
        return Camera(fx, fy, cx, cy, width, height, rot, centre)

    def ray_directions(self) -> np.ndarray:
        """``H x W x 3`` world directions with unit camera-z component."""
        u = (np.arange(self.width) + 0.0 - self.cx) / self.fx
        v = (np.arange(self.height) + 0.0 - self.cy) / self.fy
        uu, vv = np.meshgrid(u, v)
        cam = np.stack([uu, vv, np.ones_like(uu)], axis=-1)
        return (cam @ self.rotation.T).astype(np.float32)

    def range_factor(self) -> np.ndarray:
        """Per pixel ``|ray| / z``: Euclidean range = z-depth * this."""
        u = (np.arange(self.width) - self.cx) / self.fx
        v = (np.arange(self.height) - self.cy) / self.fy
        uu, vv = np.meshgrid(u, v)
        return np.sqrt(1.0 + uu * uu + vv * vv)

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points ``N x 3`` -> (pixel ``N x 2`` [u, v], z-depth ``N``)."""
        cam = (np.asarray(points, float) - self.centre) @ self.rotation
        z = cam[:, 2]
        uv = np.stack([cam[:, 0] / z * self.fx + self.cx, cam[:, 1] / z * self.fy + self.cy], axis=1)
        return uv, z


@dataclass(frozen=True)
class Grid:
    """A square patch of the table sampled every ``res`` metres; cell (i, j) is at
    world ``x = x0 + j * res``, ``y = y0 + i * res``."""

    x0: float
    y0: float
    res: float
    size: int

    def world(self, i, j):
        return self.x0 + np.asarray(j) * self.res, self.y0 + np.asarray(i) * self.res

    def cell(self, x, y):
        """Fractional (row, column) of world points."""
        return (np.asarray(y) - self.y0) / self.res, (np.asarray(x) - self.x0) / self.res


def raymarch(camera: Camera, dirs: np.ndarray, heights: np.ndarray, grid: Grid, top: float,
             step_cells: float = 1.0) -> np.ndarray:
    """z-depth where rays ``dirs`` (``N x 3``) first hit the height field (inf where they miss).

    Rays are sampled every ``step_cells`` grid cells between the height ``top`` and the table,
    then the first hit is refined by bisection (walls of a cell or more are not stepped over).
    """
    out = np.full(len(dirs), np.inf)
    if len(dirs) == 0:
        return out
    # One zero cell around the grid: clipped indices then read "no object" instead of an edge.
    padded = np.pad(heights.astype(np.float32), 1)
    flat = padded.ravel()
    n = padded.shape[1]
    c = np.asarray(camera.centre, np.float64)
    for start in range(0, len(dirs), _CHUNK):
        d = np.asarray(dirs[start:start + _CHUNK], np.float64)
        dz = np.minimum(d[:, 2], -1e-9)
        t_top = np.maximum((top - c[2]) / dz, 1e-3)
        t_bot = -c[2] / dz
        # Each ray in grid units: (row, column, height) = a + t * b.
        a = np.tile([(c[1] - grid.y0) / grid.res + 1, (c[0] - grid.x0) / grid.res + 1, c[2]], (len(d), 1))
        b = np.stack([d[:, 1] / grid.res, d[:, 0] / grid.res, d[:, 2]], 1)
        horizontal = (t_bot - t_top) * np.hypot(b[:, 0], b[:, 1])
        steps = int(np.clip(np.ceil(horizontal.max() / step_cells), 1, 4000)) + 1
        frac = np.linspace(0.0, 1.0, steps + 1, dtype=np.float32)
        t = (t_top[:, None] + (t_bot - t_top)[:, None] * frac[None, :]).astype(np.float32)
        a32, b32 = a.astype(np.float32), b.astype(np.float32)
        hit = _below(a32, b32, t, flat, n, padded.shape[0])
        any_hit = hit.any(axis=1)
        first = np.argmax(hit, axis=1)
        rows = np.arange(len(d))
        lo = t[rows, np.maximum(first - 1, 0)]
        hi = t[rows, first]
        for _ in range(5):
            mid = 0.5 * (lo + hi)
            below = _below(a32, b32, mid[:, None], flat, n, padded.shape[0])[:, 0]
            hi = np.where(below, mid, hi)
            lo = np.where(below, lo, mid)
        out[start:start + len(d)] = np.where(any_hit, hi, np.inf)
    return out


def _below(a, b, t, flat, n_cols, n_rows) -> np.ndarray:
    """Whether ray samples ``a + t b`` lie at or under the (padded, flattened) height field."""
    i = (a[:, 0:1] + t * b[:, 0:1] + 0.5).astype(np.intp)
    j = (a[:, 1:2] + t * b[:, 1:2] + 0.5).astype(np.intp)
    np.clip(i, 0, n_rows - 1, out=i)
    np.clip(j, 0, n_cols - 1, out=j)
    i *= n_cols
    i += j
    h = flat[i]
    return (a[:, 2:3] + t * b[:, 2:3] <= h) & (h > 0)


def normals_from_points(points: np.ndarray) -> np.ndarray:
    """Unit normals ``H x W x 3`` of a organised point map, facing the camera side (z up)."""
    du = np.zeros_like(points)
    dv = np.zeros_like(points)
    du[:, 1:-1] = points[:, 2:] - points[:, :-2]
    dv[1:-1] = points[2:] - points[:-2]
    n = np.cross(du, dv)
    n[..., 2] = np.where(np.abs(n[..., 2]) < 1e-12, 1e-12, n[..., 2])
    n *= np.sign(n[..., 2:3])  # orient up; surfaces seen from above face +z
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    return n / np.maximum(norm, 1e-12)


def fill_convex(mask: np.ndarray, points_uv: np.ndarray) -> None:
    """Paint the convex hull of pixel points into ``mask`` (uint8) in place."""
    if len(points_uv) < 3:
        return
    pts = np.round(points_uv).astype(np.int32)
    pts[:, 0] = np.clip(pts[:, 0], -10000, 10000)
    pts[:, 1] = np.clip(pts[:, 1], -10000, 10000)
    hull = cv2.convexHull(pts)
    cv2.fillConvexPoly(mask, hull, 1)
