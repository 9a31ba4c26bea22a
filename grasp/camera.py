"""From an image grasp to a 3-D gripper pose (SPEC "Camera geometry"), for the service.

Frames: the camera's optical frame of ROS REP 103 (x right, y down, z forward, metres).
A grasp at pixel ``(u, v)`` = ``(grasp.x, grasp.y)`` with robust depth ``z`` is at
``x = (u - cx) z / fx``, ``y = (v - cy) z / fy``; its opening in metres is ``length * z / fx``.

Yaw: the gripper's rotation about the optical z axis, such that its opening axis is the frame's
+x axis turned by ``yaw``. Our image angle is counter-clockwise *as the image is seen* (y down);
a positive rotation about +z turns +x toward +y (down), i.e. clockwise as seen. Hence
``yaw = -grasp.angle`` (in ``(-pi/2, pi/2]``; the gripper is symmetric under a half turn).

Quaternions are ``(x, y, z, w)`` (the ROS order), unit length, with ``w >= 0``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from grasp.rectangle import Grasp

DEFAULT_DEPTH_RADIUS = 5  # pixels around the grasp centre whose valid depths give the median
RIGID_TOLERANCE = 1e-4    # how far R^T R may be from the identity in a 4 x 4 transform


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels of the image as sent."""

    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy"):
            value = getattr(self, name)
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise ValueError(f"intrinsics {name} must be a number, got {value!r}") from None
            if not math.isfinite(value):
                raise ValueError(f"intrinsics {name} must be finite, got {value}")
            object.__setattr__(self, name, value)
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"focal lengths must be > 0, got fx={self.fx}, fy={self.fy}")

    def scaled(self, sx: float, sy: float | None = None) -> "Intrinsics":
        """Intrinsics of the image resized by ``sx`` horizontally and ``sy`` (default ``sx``) vertically."""
        sy = sx if sy is None else sy
        if not (sx > 0 and sy > 0):
            raise ValueError(f"scale factors must be > 0, got {sx}, {sy}")
        return Intrinsics(self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy)


@dataclass(frozen=True)
class CameraGrasp:
    """A grasp in the camera's optical frame."""

    position: tuple[float, float, float]           # metres, optical frame
    yaw: float                                     # radians about the optical z axis
    quaternion: tuple[float, float, float, float]  # (x, y, z, w) of that yaw
    opening_m: float                               # gripper opening, metres
    jaw_m: float                                   # jaw size, metres
    depth_m: float                                 # the robust depth used (= position z)


def robust_depth(depth_m, x: float, y: float, radius: int = DEFAULT_DEPTH_RADIUS) -> float | None:
    """Median of the valid (finite, > 0) depths within ``radius`` pixels of ``(x, y)``; ``None`` if none."""
    d = np.asarray(depth_m)
    if d.ndim != 2:
        raise ValueError(f"depth must be a 2-D H x W array, got shape {d.shape}")
    if radius < 0:
        raise ValueError(f"radius must be >= 0, got {radius}")
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ValueError(f"pixel must be finite, got ({x}, {y})")
    col, row = int(round(x)), int(round(y))
    h, w = d.shape
    r0, r1 = max(row - radius, 0), min(row + radius + 1, h)
    c0, c1 = max(col - radius, 0), min(col + radius + 1, w)
    if r0 >= r1 or c0 >= c1:
        return None  # outside the image
    window = d[r0:r1, c0:c1].astype(np.float64)
    yy, xx = np.mgrid[r0:r1, c0:c1]
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(window) & (window > 0) & ((yy - row) ** 2 + (xx - col) ** 2 <= radius ** 2)
    if not valid.any():
        return None
    return float(np.median(window[valid]))


def quaternion_from_yaw(yaw: float) -> tuple[float, float, float, float]:
    """``(x, y, z, w)`` of a rotation by ``yaw`` about +z."""
    q = (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
    return q if q[3] >= 0 else tuple(-v for v in q)


def grasp_in_camera(grasp: Grasp, depth_m, intrinsics: Intrinsics,
                    radius: int = DEFAULT_DEPTH_RADIUS) -> CameraGrasp | None:
    """The grasp's pose in the optical frame; ``None`` when no valid depth is near its centre.

    ``depth_m`` is the depth image in metres (H x W) or a depth in metres already chosen.
    """
    if not grasp.is_valid:
        raise ValueError("grasp has NaN fields")
    if np.ndim(depth_m) == 0:
        z = float(depth_m)
        if not (math.isfinite(z) and z > 0):
            return None
    else:
        z = robust_depth(depth_m, grasp.x, grasp.y, radius)
        if z is None:
            return None
    k = intrinsics
    position = ((grasp.x - k.cx) * z / k.fx, (grasp.y - k.cy) * z / k.fy, z)
    yaw = -grasp.angle
    return CameraGrasp(position=position, yaw=yaw, quaternion=quaternion_from_yaw(yaw),
                       opening_m=grasp.length * z / k.fx, jaw_m=grasp.width * z / k.fx, depth_m=z)


def check_rigid_transform(transform) -> np.ndarray:
    """The 4 x 4 float64 array, or ``ValueError`` saying why it is not a rigid transform."""
    t = np.asarray(transform, dtype=np.float64)
    if t.shape != (4, 4):
        raise ValueError(f"T_base_camera must be 4 x 4, got shape {t.shape}")
    if not np.isfinite(t).all():
        raise ValueError("T_base_camera has non-finite entries")
    if not np.allclose(t[3], [0, 0, 0, 1], atol=1e-9):
        raise ValueError(f"T_base_camera's last row must be 0 0 0 1, got {t[3].tolist()}")
    r = t[:3, :3]
    error = np.abs(r.T @ r - np.eye(3)).max()
    if error > RIGID_TOLERANCE:
        raise ValueError(f"T_base_camera's rotation is not orthonormal (R^T R differs from I by {error:.2g})")
    if np.linalg.det(r) < 0:
        raise ValueError("T_base_camera's rotation is a reflection (determinant -1)")
    return t


def quaternion_from_matrix(r) -> tuple[float, float, float, float]:
    """``(x, y, z, w)`` of a 3 x 3 rotation matrix (Shepperd's method, ``w >= 0``)."""
    m = np.asarray(r, dtype=np.float64)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = ((m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s)
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = (0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s)
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = ((m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = ((m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s)
    return _normalised(q)


def quaternion_multiply(a, b) -> tuple[float, float, float, float]:
    """Hamilton product ``a * b`` of ``(x, y, z, w)`` quaternions (rotation b first, then a)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def _normalised(q) -> tuple[float, float, float, float]:
    v = np.asarray(q, dtype=np.float64)
    if v.shape != (4,) or not np.isfinite(v).all():
        raise ValueError(f"quaternion must be 4 finite numbers (x, y, z, w), got {q!r}")
    n = float(np.linalg.norm(v))
    if n < 1e-9:
        raise ValueError("quaternion has zero length")
    v = v / n
    if v[3] < 0:
        v = -v
    return tuple(float(c) for c in v)


def camera_pose_to_base(position, quaternion, T_base_camera) -> tuple[tuple[float, float, float],
                                                                      tuple[float, float, float, float]]:
    """A pose in the camera's optical frame expressed in the robot base frame.

    ``T_base_camera`` (4 x 4) maps camera coordinates to base coordinates: ``p_base = T @ [p, 1]``.
    Returns ``(position, quaternion)``, the quaternion ``(x, y, z, w)``.
    """
    t = check_rigid_transform(T_base_camera)
    p = np.asarray(position, dtype=np.float64)
    if p.shape != (3,) or not np.isfinite(p).all():
        raise ValueError(f"position must be 3 finite numbers, got {position!r}")
    base_position = t[:3, :3] @ p + t[:3, 3]
    rotation = quaternion_from_matrix(t[:3, :3])
    base_quaternion = _normalised(quaternion_multiply(rotation, _normalised(quaternion)))
    return tuple(float(c) for c in base_position), base_quaternion
