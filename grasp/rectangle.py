"""The grasp rectangle (docs/conventions.md, "Grasp rectangle").

A grasp is ``(x, y, angle, length, width, quality)`` in pixels of the image it refers to:

* ``x`` = column, ``y`` = row of the centre;
* ``angle`` = direction of the opening axis in radians, in ``[-pi/2, pi/2)``, counter-clockwise
  as the image is seen (``atan2(-dy, dx)``: image y points down);
* ``length`` = the gripper opening (distance between the jaws), ``width`` = the jaw size.

Corners are ``(4, 2)`` arrays of ``[x, y]``; the edge corner 0 -> corner 1 is the opening axis
(the Cornell ``cpos`` convention). A grasp turned by pi is the same grasp, hence the angle range.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

HALF_PI = math.pi / 2


def wrap_angle(angle):
    """Wrap an angle (float or numpy array, radians) into ``[-pi/2, pi/2)``; NaN stays NaN."""
    wrapped = np.mod(np.asarray(angle, dtype=np.float64) + HALF_PI, math.pi) - HALF_PI
    # np.mod can return exactly pi for inputs a hair below a multiple of pi.
    wrapped = np.where(wrapped >= HALF_PI, wrapped - math.pi, wrapped)
    return float(wrapped) if wrapped.ndim == 0 else wrapped


@dataclass(frozen=True)
class Grasp:
    """One planar grasp; ``angle`` is wrapped into ``[-pi/2, pi/2)`` on construction.

    NaN fields are allowed (a Cornell rectangle with a NaN corner gives one): check ``is_valid``.
    """

    x: float
    y: float
    angle: float
    length: float
    width: float
    quality: float = 1.0

    def __post_init__(self) -> None:
        for name in ("x", "y", "angle", "length", "width", "quality"):
            value = getattr(self, name)
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise ValueError(f"Grasp.{name} must be a number, got {value!r}") from None
            object.__setattr__(self, name, value)
        if self.length < 0 or self.width < 0:
            raise ValueError(f"Grasp length and width must be >= 0, got {self.length}, {self.width}")
        object.__setattr__(self, "angle", wrap_angle(self.angle))

    # ----------------------------------------------------------------- constructors
    @classmethod
    def from_corners(cls, corners, quality: float = 1.0) -> "Grasp":
        """Build from a ``(4, 2)`` array of ``[x, y]`` corners, corner 0 -> 1 being the opening axis.

        Opposite edges are averaged, so slightly non-rectangular annotations (Cornell's) give the
        best-fitting rectangle. A NaN corner gives a grasp whose fields are NaN (``is_valid`` False).
        """
        pts = np.asarray(corners, dtype=np.float64)
        if pts.shape != (4, 2):
            raise ValueError(f"corners must have shape (4, 2), got {pts.shape}")
        if np.isnan(pts).any():
            return cls(math.nan, math.nan, math.nan, math.nan, math.nan, quality)
        centre = pts.mean(axis=0)
        # Opening axis: corner0->corner1 and the opposite edge corner3->corner2 point the same way.
        opening = (pts[1] - pts[0]) + (pts[2] - pts[3])
        length = 0.5 * (np.linalg.norm(pts[1] - pts[0]) + np.linalg.norm(pts[2] - pts[3]))
        width = 0.5 * (np.linalg.norm(pts[2] - pts[1]) + np.linalg.norm(pts[3] - pts[0]))
        angle = math.atan2(-opening[1], opening[0])
        return cls(centre[0], centre[1], angle, length, width, quality)

    # ----------------------------------------------------------------- properties
    @property
    def is_valid(self) -> bool:
        """False where any geometric field is NaN or infinite."""
        return all(math.isfinite(v) for v in (self.x, self.y, self.angle, self.length, self.width))

    @property
    def has_nan(self) -> bool:
        return any(math.isnan(v) for v in (self.x, self.y, self.angle, self.length, self.width))

    @property
    def centre(self) -> tuple[float, float]:
        return (self.x, self.y)

    def corners(self) -> np.ndarray:
        """``(4, 2)`` float64 ``[x, y]`` corners; corner 0 -> corner 1 is the opening axis."""
        along = np.array([math.cos(self.angle), -math.sin(self.angle)])  # image coords, y down
        across = np.array([-along[1], along[0]])
        half_l = 0.5 * self.length * along
        half_w = 0.5 * self.width * across
        c = np.array([self.x, self.y])
        return np.stack([c - half_l - half_w, c + half_l - half_w, c + half_l + half_w, c - half_l + half_w])

    # ----------------------------------------------------------------- transforms
    def transformed(self, affine) -> "Grasp":
        """Apply a 2 x 3 affine (``[x', y'] = A[:, :2] @ [x, y] + A[:, 2]``, as ``cv2.warpAffine``).

        Works through the corners, so flips, rotations, scales and translations are all right.
        """
        a = np.asarray(affine, dtype=np.float64)
        if a.shape != (2, 3):
            raise ValueError(f"affine must have shape (2, 3), got {a.shape}")
        pts = self.corners() @ a[:, :2].T + a[:, 2]
        return Grasp.from_corners(pts, quality=self.quality)

    def scaled(self, factor: float) -> "Grasp":
        """The grasp in an image resized by ``factor`` (both axes; angle unchanged)."""
        if not factor > 0:
            raise ValueError(f"scale factor must be > 0, got {factor}")
        return replace(self, x=self.x * factor, y=self.y * factor,
                       length=self.length * factor, width=self.width * factor)

    def translated(self, dx: float, dy: float) -> "Grasp":
        return replace(self, x=self.x + dx, y=self.y + dy)

    def with_quality(self, quality: float) -> "Grasp":
        return replace(self, quality=quality)

    def to_dict(self) -> dict[str, float]:
        return {"x": self.x, "y": self.y, "angle": self.angle, "length": self.length,
                "width": self.width, "quality": self.quality}
