"""Geometry for the tests: a vector turned by a quaternion, and a tilted table with boxes ray-cast into depth."""
import numpy as np


def rotate(quaternion, vector) -> np.ndarray:
    """``vector`` turned by the unit quaternion ``(x, y, z, w)``, through its rotation matrix."""
    x, y, z, w = quaternion
    m = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    return m @ np.asarray(vector, dtype=float)


class TiltedTable:
    """A table seen by a pinhole camera ``distance`` metres above it, tilted ``tilt_deg`` about the
    camera's x axis (the image's rows run along the tilt; larger rows are nearer), with upright boxes
    standing on it, ray-cast into a z-depth image (their sides are seen too).

    Table coordinates ``(a, b, h)``: ``a`` along the camera's x axis, ``b`` along the tilt (towards
    the camera's feet: larger rows), ``h`` up along the normal, from where the optical axis meets it."""

    def __init__(self, intrinsics, shape, tilt_deg: float, distance: float = 0.6):
        t = np.radians(tilt_deg)
        self.k, self.shape = intrinsics, shape
        self.up = -np.array([0.0, np.sin(t), np.cos(t)])   # the normal, towards the camera
        self.origin = np.array([0.0, 0.0, distance / np.cos(t)])
        self.axes = np.stack([[1.0, 0.0, 0.0], [0.0, np.cos(t), -np.sin(t)], self.up])  # a, b, h
        rows, cols = np.mgrid[:shape[0], :shape[1]]
        self.rays = np.stack([(cols - intrinsics.cx) / intrinsics.fx, (rows - intrinsics.cy) / intrinsics.fy,
                              np.ones(shape)], axis=-1)
        self.boxes: list[tuple[float, float, float, float, float]] = []

    def add_box(self, a0: float, a1: float, b0: float, b1: float, height: float) -> "TiltedTable":
        self.boxes.append((a0, a1, b0, b1, height))
        return self

    def camera_point(self, a: float, b: float, h: float) -> np.ndarray:
        return self.origin + np.array([a, b, h]) @ self.axes

    def pixel(self, a: float, b: float, h: float) -> tuple[float, float, float]:
        """``(u, v, z)`` of a table point."""
        x, y, z = self.camera_point(a, b, h)
        return self.k.fx * x / z + self.k.cx, self.k.fy * y / z + self.k.cy, z

    def depth(self) -> np.ndarray:
        # A point at ray depth s has table coordinates s * (axes @ ray) - axes @ origin: linear in s.
        slope = self.rays @ self.axes.T
        start = -(self.axes @ self.origin)
        z = -start[2] / slope[..., 2]                              # the table, h = 0
        with np.errstate(divide="ignore", invalid="ignore"):
            for a0, a1, b0, b1, height in self.boxes:
                lo = (np.array([a0, b0, 0.0]) - start) / slope
                hi = (np.array([a1, b1, height]) - start) / slope
                entry = np.minimum(lo, hi).max(axis=-1)
                exit_ = np.maximum(lo, hi).min(axis=-1)
                hit = (entry <= exit_) & (entry > 0)
                z = np.where(hit & (entry < z), entry, z)
        return z.astype(np.float32)
