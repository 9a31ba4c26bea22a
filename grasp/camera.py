"""From an image grasp to a 3-D gripper pose (docs/conventions.md, "Camera geometry"), for the service.

Frames: the camera's optical frame of ROS REP 103 (x right, y down, z forward, metres).
A grasp at pixel ``(u, v)`` = ``(grasp.x, grasp.y)`` with robust depth ``z`` is at
``x = (u - cx) z / fx``, ``y = (v - cy) z / fy``; its opening in metres is ``length * z / fx``.

Yaw: the gripper's rotation about the optical z axis, such that its opening axis is the frame's
+x axis turned by ``yaw``. Our image angle is counter-clockwise *as the image is seen* (y down);
a positive rotation about +z turns +x toward +y (down), i.e. clockwise as seen. Hence
``yaw = -grasp.angle`` (in ``(-pi/2, pi/2]``; the gripper is symmetric under a half turn).

Quaternions are ``(x, y, z, w)`` (the ROS order), unit length, with ``w >= 0``.

Lens distortion (``CameraModel``): the pixel is first undistorted to normalised coordinates
``(x', y')`` and the point is ``(x' z, y' z, z)``; without distortion that is the formula above.
Models, by the names the drivers use: ROS ``CameraInfo``'s ``plumb_bob`` and ``rational_polynomial``
(OpenCV's k1 k2 p1 p2 [k3 [k4 k5 k6]]) and ``equidistant`` (OpenCV's fisheye k1..k4); RealSense's
``brown_conrady`` (= plumb_bob), ``kannala_brandt4`` (= equidistant) and ``inverse_brown_conrady``
(its coefficients map distorted to undistorted coordinates directly, as librealsense deprojects).
"""
from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import cv2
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

    def point(self, u: float, v: float, z: float) -> tuple[float, float, float]:
        """The optical-frame point at depth ``z`` (metres) seen at pixel ``(u, v)``."""
        return (u - self.cx) * z / self.fx, (v - self.cy) * z / self.fy, z

    def scaled(self, sx: float, sy: float | None = None) -> "Intrinsics":
        """Intrinsics of the image resized by ``sx`` horizontally and ``sy`` (default ``sx``) vertically,
        as ``cv2.resize`` resizes it: pixel centres map as (u + 0.5) s - 0.5, the principal point with them."""
        sy = sx if sy is None else sy
        if not (sx > 0 and sy > 0):
            raise ValueError(f"scale factors must be > 0, got {sx}, {sy}")
        return Intrinsics(self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5)


# Distortion model -> how many coefficients it takes; names as ROS and librealsense write them.
DISTORTION_COEFFICIENTS = {
    "none": (0,),
    "plumb_bob": (4, 5),
    "rational_polynomial": (8,),
    "equidistant": (4,),
    "inverse_brown_conrady": (5,),
}
# RealSense's rs2_distortion names for the same models.
REALSENSE_MODELS = {"none": "none", "brown_conrady": "plumb_bob", "kannala_brandt4": "equidistant",
                    "inverse_brown_conrady": "inverse_brown_conrady"}
UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)  # OpenCV's default stops at 5


@dataclass(frozen=True)
class CameraModel:
    """Intrinsics with lens distortion, as a camera driver describes the images it publishes.

    ``width``/``height`` (0: not given) and ``frame_id`` are what a ROS ``CameraInfo`` carries.
    """

    intrinsics: Intrinsics
    distortion_model: str = "none"
    coefficients: tuple[float, ...] = ()
    width: int = 0
    height: int = 0
    frame_id: str = ""

    def __post_init__(self) -> None:
        model = str(self.distortion_model).strip().lower() or "none"
        if model not in DISTORTION_COEFFICIENTS:
            raise ValueError(f"unsupported distortion model {self.distortion_model!r}; "
                             f"supported: {', '.join(DISTORTION_COEFFICIENTS)}")
        coefficients = _finite_numbers(self.coefficients, "distortion coefficients")
        if not any(coefficients):
            model, coefficients = "none", ()  # drivers write five zeros for an undistorted image
        elif len(coefficients) not in DISTORTION_COEFFICIENTS[model]:
            raise ValueError(f"distortion model {model} takes {' or '.join(map(str, DISTORTION_COEFFICIENTS[model]))} "
                             f"coefficients, got {len(coefficients)}")
        object.__setattr__(self, "distortion_model", model)
        object.__setattr__(self, "coefficients", coefficients)
        for name in ("width", "height"):
            if int(getattr(self, name)) < 0:
                raise ValueError(f"camera {name} must be >= 0, got {getattr(self, name)}")
            object.__setattr__(self, name, int(getattr(self, name)))

    @property
    def distorted(self) -> bool:
        return self.distortion_model != "none"

    def matrix(self) -> np.ndarray:
        k = self.intrinsics
        return np.array([[k.fx, 0.0, k.cx], [0.0, k.fy, k.cy], [0.0, 0.0, 1.0]])

    def normalised(self, pixels) -> np.ndarray:
        """Undistorted normalised coordinates ``(x', y')`` (N x 2) of pixels ``(u, v)`` (N x 2)."""
        uv = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
        k = self.intrinsics
        plain = np.column_stack(((uv[:, 0] - k.cx) / k.fx, (uv[:, 1] - k.cy) / k.fy))
        if self.distortion_model == "none":
            return plain
        c = self.coefficients
        if self.distortion_model == "inverse_brown_conrady":
            x, y = plain[:, 0], plain[:, 1]
            r2 = x * x + y * y
            radial = 1 + c[0] * r2 + c[1] * r2 * r2 + c[4] * r2 * r2 * r2
            return np.column_stack((x * radial + 2 * c[2] * x * y + c[3] * (r2 + 2 * x * x),
                                    y * radial + 2 * c[3] * x * y + c[2] * (r2 + 2 * y * y)))
        points = uv.reshape(-1, 1, 2)
        if self.distortion_model == "equidistant":
            out = cv2.fisheye.undistortPoints(points, self.matrix(), np.array(c), criteria=UNDISTORT_CRITERIA)
        else:
            out = cv2.undistortPoints(points, self.matrix(), np.array(c), criteria=UNDISTORT_CRITERIA)
        return out.reshape(-1, 2).astype(np.float64)

    def point(self, u: float, v: float, z: float) -> tuple[float, float, float]:
        """The point in metres (optical frame) seen at pixel ``(u, v)`` at depth ``z``."""
        x, y = self.normalised([[u, v]])[0]
        return float(x * z), float(y * z), float(z)

    def check_image_size(self, width: int, height: int) -> None:
        """ValueError where the camera describes images of another size (it would misplace every grasp)."""
        if self.width and self.height and (self.width, self.height) != (width, height):
            raise ValueError(f"the camera info is for {self.width} x {self.height} images but the image is "
                             f"{width} x {height} (width x height)")

    @classmethod
    def from_camera_info(cls, info) -> "CameraModel":
        """From a ROS ``sensor_msgs/CameraInfo``: the message (ROS 2 fields ``k``, ``d``...), its dict,
        or a ``camera_info`` YAML/JSON file's mapping (``camera_matrix``, ``distortion_coefficients``...).

        The intrinsics are K's and the coefficients D's: those of the raw image, as the driver sends it.
        """
        matrix = _first(info, "k", "K", "camera_matrix")
        if matrix is None:
            raise ValueError("camera info has no camera matrix (k, K or camera_matrix)")
        k = _finite_numbers(_data(matrix), "camera matrix K")
        if len(k) != 9:
            raise ValueError(f"camera matrix K must have 9 numbers (row-major 3 x 3), got {len(k)}")
        if k[1] != 0 or k[3] != 0 or k[6:] != (0.0, 0.0, 1.0):
            raise ValueError(f"camera matrix K must be [fx 0 cx; 0 fy cy; 0 0 1], got {list(k)}")
        header = _first(info, "header")
        frame_id = _first(header, "frame_id") if header is not None else None
        coefficients = _first(info, "d", "D", "distortion_coefficients")
        return cls(
            Intrinsics(k[0], k[4], k[2], k[5]),
            distortion_model=_first(info, "distortion_model") or "none",
            coefficients=() if coefficients is None else _data(coefficients),
            width=_whole(_first(info, "width", "image_width") or 0, "width"),
            height=_whole(_first(info, "height", "image_height") or 0, "height"),
            frame_id=str(frame_id or _first(info, "frame_id") or ""),
        )

    @classmethod
    def from_realsense(cls, intrinsics) -> "CameraModel":
        """From pyrealsense2's ``rs.intrinsics`` (or a mapping of its fields: width, height, ppx, ppy,
        fx, fy, model, coeffs); ``model`` as ``rs.distortion`` or its name."""
        fields = {name: _first(intrinsics, name) for name in ("fx", "fy", "ppx", "ppy", "width", "height", "model",
                                                               "coeffs")}
        missing = [name for name in ("fx", "fy", "ppx", "ppy") if fields[name] is None]
        if missing:
            raise ValueError(f"RealSense intrinsics need fx, fy, ppx, ppy; missing {', '.join(missing)}")
        name = str(fields["model"] or "none").rsplit(".", 1)[-1].lower()  # "distortion.brown_conrady" -> its name
        coefficients = _finite_numbers(() if fields["coeffs"] is None else fields["coeffs"], "RealSense coeffs")
        if not any(coefficients):
            name = "none"  # whatever the model's name, zero coefficients are a pinhole
        if name not in REALSENSE_MODELS:
            raise ValueError(f"RealSense distortion model {fields['model']!r} cannot be undone per pixel; "
                             f"supported: {', '.join(REALSENSE_MODELS)}")
        if REALSENSE_MODELS[name] == "equidistant":
            coefficients = coefficients[:4]  # librealsense keeps five, the fifth unused
        return cls(Intrinsics(fields["fx"], fields["fy"], fields["ppx"], fields["ppy"]),
                   distortion_model=REALSENSE_MODELS[name], coefficients=coefficients,
                   width=_whole(fields["width"] or 0, "width"), height=_whole(fields["height"] or 0, "height"))

    @classmethod
    def from_mapping(cls, values: Mapping) -> "CameraModel":
        """A ROS camera info, RealSense intrinsics or plain ``fx``, ``fy``, ``cx``, ``cy``, told apart by their keys."""
        if not isinstance(values, Mapping):
            raise ValueError(f"camera description must be a mapping of fields, got {type(values).__name__}")
        if any(key in values for key in ("k", "K", "camera_matrix")):
            return cls.from_camera_info(values)
        if "ppx" in values or "coeffs" in values:
            return cls.from_realsense(values)
        if all(key in values for key in ("fx", "fy", "cx", "cy")):
            return cls(Intrinsics(values["fx"], values["fy"], values["cx"], values["cy"]))
        raise ValueError("camera description not recognised: expected a ROS camera info (camera_matrix or k), "
                         f"RealSense intrinsics (fx, fy, ppx, ppy) or fx, fy, cx, cy; got keys {sorted(values)}")

    @classmethod
    def from_file(cls, path: Path | str) -> "CameraModel":
        """A ``camera_info`` YAML (as camera_calibration writes it) or JSON file; ValueError naming what is wrong."""
        import yaml  # the installed package's dependency; the service never reads camera files

        path = Path(path)
        try:
            text = path.read_text()
        except (OSError, UnicodeDecodeError) as error:
            raise ValueError(f"cannot read camera file {path}: {error}") from None
        try:
            values = json.loads(text) if path.suffix.lower() == ".json" else yaml.safe_load(text)
        except (ValueError, yaml.YAMLError) as error:
            raise ValueError(f"camera file {path} is not valid {'JSON' if path.suffix.lower() == '.json' else 'YAML'}: "
                             f"{str(error).splitlines()[0]}") from None
        try:
            return cls.from_mapping(values)
        except (ValueError, TypeError) as error:
            raise ValueError(f"camera file {path}: {error}") from None


def _first(source, *names):
    """The first of ``names`` that ``source`` (a mapping or a message object) has, else None."""
    for name in names:
        value = source.get(name) if isinstance(source, Mapping) else getattr(source, name, None)
        if value is not None:
            return value
    return None


def _data(value):
    """``{rows, cols, data}`` (camera_info YAML) to its data; lists and arrays as they are."""
    return value.get("data", ()) if isinstance(value, Mapping) else value


def _finite_numbers(values, name: str) -> tuple[float, ...]:
    try:
        numbers = tuple(float(v) for v in np.asarray(values, dtype=object).ravel())
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be numbers, got {values!r}") from None
    if not all(math.isfinite(n) for n in numbers):
        raise ValueError(f"{name} must be finite, got {list(numbers)}")
    return numbers


def _whole(value, name: str) -> int:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"camera {name} must be a whole number of pixels, got {value!r}") from None
    if not number.is_integer():
        raise ValueError(f"camera {name} must be a whole number of pixels, got {value!r}")
    return int(number)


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
    position = k.point(grasp.x, grasp.y, z)
    yaw = -grasp.angle
    return CameraGrasp(position=position, yaw=yaw, quaternion=quaternion_from_yaw(yaw),
                       opening_m=grasp.length * z / k.fx, jaw_m=grasp.width * z / k.fx, depth_m=z)


@dataclass(frozen=True)
class TableGrasp:
    """A grasp taken from above the table: approach along the table's normal, opening in its plane."""

    quaternion: tuple[float, float, float, float]  # (x, y, z, w), optical frame: z the approach, x the opening
    opening_m: float                               # between the opening line's ends, on the table-parallel plane
    jaw_m: float                                   # the jaw line's extent across the opening, on that plane
    normal: tuple[float, float, float]             # the table's unit normal, pointing at the camera
    tilt_deg: float                                # between the optical axis and the normal


def _table_frame(position, normal) -> tuple[tuple[float, float, float], float]:
    """The unit normal turned to point at the camera, and ``normal . position`` (negative) for it."""
    values = [float(c) for c in np.asarray(normal, dtype=np.float64).ravel()]
    p = [float(c) for c in np.asarray(position, dtype=np.float64).ravel()]
    if len(values) != 3 or len(p) != 3 or not all(math.isfinite(c) for c in values + p):
        raise ValueError("normal and position must be 3 finite numbers each")
    norm = math.sqrt(sum(c * c for c in values))
    if norm < 1e-9:
        raise ValueError("normal has zero length")
    n = tuple(c / norm for c in values)
    offset = sum(a * b for a, b in zip(n, p))
    return (n, offset) if offset <= 0 else (tuple(-c for c in n), -offset)


def _on_plane(pixels, intrinsics: Intrinsics, n, offset: float) -> list[tuple[float, float, float]] | None:
    """Where the rays through ``pixels`` meet the plane ``n . X = offset``; None where one misses it."""
    k = intrinsics
    points = []
    for u, v in pixels:
        rx, ry = (u - k.cx) / k.fx, (v - k.cy) / k.fy
        towards = n[0] * rx + n[1] * ry + n[2]  # negative where the ray goes down to the plane
        if offset >= 0 or towards >= -1e-6 * math.sqrt(rx * rx + ry * ry + 1.0):
            return None
        t = offset / towards
        points.append((rx * t, ry * t, t))
    return points


def _line_ends(grasp: Grasp, half: float, angle: float) -> tuple[tuple[float, float], tuple[float, float]]:
    dx, dy = half * math.cos(angle), -half * math.sin(angle)  # image y points down
    return (grasp.x - dx, grasp.y - dy), (grasp.x + dx, grasp.y + dy)


def opening_on_table(grasp: Grasp, position, intrinsics: Intrinsics, normal) -> list[tuple[float, float, float]] | None:
    """The two ends of ``grasp_on_table``'s opening (optical frame, metres), or None as there."""
    n, offset = _table_frame(position, normal)
    return _on_plane(_line_ends(grasp, grasp.length / 2, grasp.angle), intrinsics, n, offset)


def table_opening(grasp: Grasp, position, intrinsics: Intrinsics, normal) -> float | None:
    """``grasp_on_table``'s opening alone (metres), for the checks that measure many candidates."""
    ends = opening_on_table(grasp, position, intrinsics, normal)
    return None if ends is None else math.dist(*ends)


def grasp_on_table(grasp: Grasp, position, intrinsics: Intrinsics, normal) -> TableGrasp | None:
    """The grasp as a gripper coming down onto the table (``normal``: the support plane's, optical frame).

    ``grasp_in_camera``'s pose turns about the optical axis, which is the approach only for a camera
    looking straight down; a tilted camera sees lengths along its tilt foreshortened. Here the rays
    through the ends of the opening line and of the jaw line meet the plane through ``position``
    (the grasp's centre) parallel to the table: their distances are the opening and the jaw, the
    opening's direction is the frame's x axis, and z points along -normal, down onto the table.
    ``None`` where such a ray misses that plane (it passes the camera's horizon).
    """
    if not grasp.is_valid:
        raise ValueError("grasp has NaN fields")
    n, offset = _table_frame(position, normal)
    opening_ends = _line_ends(grasp, grasp.length / 2, grasp.angle)
    jaw_ends = _line_ends(grasp, grasp.width / 2, grasp.angle - math.pi / 2)
    points = _on_plane((*opening_ends, *jaw_ends), intrinsics, n, offset)
    if points is None:
        return None
    opening = math.dist(points[0], points[1])
    if opening < 1e-12:
        return None
    x_axis = np.subtract(points[1], points[0]) / opening
    z_axis = -np.asarray(n)
    y_axis = np.cross(z_axis, x_axis)
    # The jaw line is square to the opening in the image, not on a tilted table: its extent along y.
    jaw = abs(float(np.subtract(points[3], points[2]) @ y_axis))
    return TableGrasp(quaternion=quaternion_from_matrix(np.column_stack([x_axis, y_axis, z_axis])),
                      opening_m=opening, jaw_m=jaw, normal=n, tilt_deg=math.degrees(math.acos(min(1.0, abs(n[2])))))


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
