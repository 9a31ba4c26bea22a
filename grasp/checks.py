"""Physical checks of candidate grasps against the depth image and a gripper model (numpy + OpenCV).

The support surface (the table) is a plane fitted robustly (RANSAC, then re-weighted least squares
on its inliers) to a random subsample of the valid depth pixels of a region; where a parallel plane
well above it is large enough too (a table top over the floor), that one. For a pinhole camera a
plane ``n . X = 1`` has inverse depth *affine in the pixel coordinates*:
``1 / z = a u + b v + c`` with ``(a fx, b fy, a cx + b cy + c) = n``. The fit is done in that form,
so it is the exact 3-D plane of the camera frame whether or not the intrinsics are known; with them,
``SupportPlane.in_camera`` gives the plane's normal and distance in metres. (For range images,
Cornell's distance-from-the-camera depth, the form is an approximation that holds over a window
of moderate field of view.)

Heights are measured in the direction the fingers come down (``Elevation``): along the optical
axis for the camera-frame pose (``approach="camera"``, a rotation about the optical z axis: ``height =
plane depth - depth``, metres), along the table's normal for the pose from above the table
(``approach="table"``, with the intrinsics: the distance from the support plane). On a tilted camera
the two differ by more than a finger's depth across one grasp: the table's own depth changes along
the tilt, so depths compared between the centre and a finger mix in the table's slope.

The checks of one grasp (``True`` / ``False``; ``None`` = not checked):

* ``support``: a support plane was found in the region;
* ``on_object``: the centre stands at least ``OBJECT_MIN_HEIGHT`` above the support and neither
  finger hangs beyond the support's edge (``EDGE_DROP`` below it: the centre is then the table's
  own rim) (``None`` without a support plane);
* ``opening``: the opening in metres is in ``(0, max_opening]`` (``None`` without intrinsics:
  pixels cannot be turned into metres); ``rank_grasps`` first narrows wider grasps to
  ``max_opening`` (``fitted_to_gripper``), so there it fails only where the centre has no depth.
  For the ``approach`` of the camera-frame pose (``"camera"``, a rotation about the optical axis)
  the opening is ``length * z / fx``; for the pose from above the table (``"table"``) it is
  measured in the plane through the object's top parallel to the support
  (``grasp.camera.grasp_on_table``, ``table_opening``), about ``1 / cos(tilt)`` times longer for an opening
  along the camera's tilt, more where the rays graze the table (``length * z / fx`` where there is
  no support plane);
* ``fingers_clear``: at both ends of the opening axis, over a finger footprint (``finger_thickness``
  along the axis, ``finger_width`` across it), the surface is low enough for the fingertips to go
  down to ``finger_depth`` below the object's top at the centre (or to just above the support where
  the object is lower than that): the fingers land neither on the object itself nor on another one.
  For the camera approach the footprint is where the finger meets the object's top in the image. For
  the table approach (with intrinsics and a plane) the finger's whole path is followed instead
  (``finger_paths``, ``_path_is_clear``): a box from the top down to the fingertip's target, beside
  the opening's ends on the table, and every pixel whose ray crosses it says whether the surface it
  sees lies in the box (blocked) or beyond it (free space): on a tilted camera the pixels where a
  finger meets the top see, below it, the side of the object it goes down beside.
  Holes are unknown: the valid pixels of a footprint decide, and a footprint with no valid pixel
  fails (nothing shows the finger can go down there). Without intrinsics the footprint is the
  network's jaw size across and the gripper's thickness-to-width proportion along;
* ``in_image``: the whole rectangle, fingers included, lies inside the bounds (the image or the
  region of interest the network saw), so no part of it sits on padding or beyond the border.

Without valid depth within ``grasp.camera.DEFAULT_DEPTH_RADIUS`` pixels of the centre, the checks
that need the object's top (on_object, opening, fingers_clear) fail.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace

import numpy as np

from grasp.camera import Intrinsics, opening_on_table, robust_depth, table_opening
from grasp.inputs import hole_mask
from grasp.rectangle import Grasp

# Gripper dimensions: (default, upper bound) in metres; every one must be > 0 and finite.
GRIPPER_LIMITS = {
    "max_opening": (0.085, 0.5),      # a Robotiq 2F-85-class parallel gripper
    "finger_width": (0.022, 0.2),     # jaw extent across the opening axis
    "finger_thickness": (0.01, 0.1),  # along the opening axis
    "finger_depth": (0.02, 0.2),      # how far below the object's top the fingertips must reach
}

PLANE_POINTS = 2000          # valid pixels (a random subsample) the support plane is fitted on
PLANE_DRAWS = 4 * PLANE_POINTS  # random pixel positions drawn to find them (holes are skipped)
PLANE_ITERATIONS = 256       # RANSAC hypotheses
PLANE_TOLERANCE = 0.008      # metres of depth: an inlier of the support plane (sensor noise and flatness)
PLANE_MIN_FRACTION = 0.15    # the plane must explain at least this share of the sampled pixels
PLANE_MIN_POINTS = 30
PLANE_SEED = 0               # fixed: the same image gives the same plane
# A table top seen with the floor around it: graspable objects stand lower than this on their support.
RAISED_MIN_RISE = 0.3        # metres along the optical axis
RAISED_PARALLEL = 0.1        # the inverse-depth ratio of two parallel planes may spread this much (5-95 %)
PLANE_CHUNK = 32             # hypotheses scored at once (a 32 x PLANE_POINTS temporary, 0.5 MB)
OBJECT_MIN_HEIGHT = 0.005    # metres above the support for the centre to count as on an object
EDGE_DROP = 0.03             # metres below the support: a finger there is beyond the support's edge
TABLE_MARGIN = 0.002         # the fingertips stop this far above the support
FINGER_TOLERANCE = 0.004     # metres of depth noise allowed under a fingertip
BLOCKED_FRACTION = 0.1       # a footprint is blocked when more of its valid pixels than this stand too high
MAX_FOOTPRINT_PX = 1e6       # a finger footprint side, pixels, at most
# Of the pixels whose rays cross a finger's path, at least this share must show it blocked or free: a
# path hidden behind something nearer (a lid seen at a grazing angle) is unknown, as holes are.
PATH_MIN_EVIDENCE = 0.5
MAX_PATH_PIXELS = 1e6        # pixels a finger's path may cover in the image (absurd intrinsics: refused)
APPROACHES = ("camera", "table")  # the pose the opening is checked for: about the optical axis, or onto the table


@dataclass(frozen=True)
class Gripper:
    """A parallel-jaw gripper, metres (see ``GRIPPER_LIMITS`` for the defaults and the bounds)."""

    max_opening: float = GRIPPER_LIMITS["max_opening"][0]
    finger_width: float = GRIPPER_LIMITS["finger_width"][0]
    finger_thickness: float = GRIPPER_LIMITS["finger_thickness"][0]
    finger_depth: float = GRIPPER_LIMITS["finger_depth"][0]

    def __post_init__(self) -> None:
        for field in fields(self):
            object.__setattr__(self, field.name, check_dimension(field.name, getattr(self, field.name)))


def check_dimension(name: str, value) -> float:
    """``value`` as a float, or a ValueError saying which bound of ``GRIPPER_LIMITS[name]`` it breaks."""
    bound = GRIPPER_LIMITS[name][1]
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"gripper {name} must be a number of metres, got {value!r}") from None
    if not math.isfinite(number) or not 0 < number <= bound:
        raise ValueError(f"gripper {name} must be in (0, {bound}] metres, got {value!r}")
    return number


# ----------------------------------------------------------------- the support plane
@dataclass(frozen=True)
class SupportPlane:
    """``1 / z = a u + b v + c`` over pixels ``(u, v)`` = (column, row) of the image."""

    a: float
    b: float
    c: float
    inlier_fraction: float

    def depth_at(self, u, v) -> np.ndarray:
        """The plane's depth (metres) at pixels ``(u, v)``; ``inf`` where the plane is behind the camera."""
        inverse = self.a * np.asarray(u, np.float64) + self.b * np.asarray(v, np.float64) + self.c
        with np.errstate(divide="ignore"):
            return np.where(inverse > 0, 1.0 / np.maximum(inverse, 1e-12), np.inf)

    def height(self, u, v, z) -> np.ndarray:
        """How far the surface at depth ``z`` stands above the plane along the optical axis (metres)."""
        return self.depth_at(u, v) - np.asarray(z, np.float64)

    def in_camera(self, intrinsics: Intrinsics) -> tuple[np.ndarray, float]:
        """The unit normal pointing at the camera and the camera's distance from the plane (metres)."""
        k = intrinsics
        n = np.array([self.a * k.fx, self.b * k.fy, self.a * k.cx + self.b * k.cy + self.c])
        largest = float(np.abs(n).max())  # scaled first: absurd focal lengths must not overflow the square
        norm = float(np.linalg.norm(n / largest))
        return -n / largest / norm, 1.0 / (largest * norm)


@dataclass(frozen=True)
class Elevation:
    """How high surface points stand, metres, in the direction the fingers come down: ``-z`` along the
    optical axis, or, given the table's unit normal (towards the camera) and the camera's distance from
    the table (``SupportPlane.in_camera``), the distance from the table (``intrinsics`` needed then).
    ``support`` is the support's own elevation (``-inf`` without a plane: nothing stops the fingers)."""

    plane: SupportPlane | None
    intrinsics: Intrinsics | None = None
    normal: tuple[float, float, float] | None = None
    distance: float = 0.0

    def of(self, u, v, z) -> np.ndarray:
        z = np.asarray(z, np.float64)
        if self.normal is None:
            return -z
        x, y, z = self.intrinsics.point(np.asarray(u, np.float64), np.asarray(v, np.float64), z)
        nx, ny, nz = self.normal
        return nx * x + ny * y + nz * z + self.distance

    def support(self, u, v) -> np.ndarray:
        shape = np.broadcast(np.asarray(u), np.asarray(v)).shape
        if self.plane is None:
            return np.full(shape, -np.inf)
        if self.normal is None:
            return -self.plane.depth_at(u, v)
        return np.zeros(shape)

    def above_support(self, u, v, z) -> np.ndarray:
        return self.of(u, v, z) - self.support(u, v)


def elevation_for(plane: SupportPlane | None, intrinsics: Intrinsics | None, approach: str) -> Elevation:
    """The elevation the checks measure for ``approach`` (along the table's normal only where the
    table approach has a plane and intrinsics)."""
    if check_approach(approach) == "table" and plane is not None and intrinsics is not None:
        normal, distance = plane.in_camera(intrinsics)
        return Elevation(plane, intrinsics, tuple(float(c) for c in normal), distance)
    return Elevation(plane)


def _valid_samples(depth: np.ndarray, bounds: tuple[int, int, int, int], rng) -> np.ndarray:
    """``(N, 3)`` of ``u, v, z`` for up to ``PLANE_POINTS`` random valid pixels inside ``bounds``.

    Random positions rather than a list of every valid pixel: a request's memory stays small
    whatever the image size (fewer points where most of the region is holes)."""
    x, y, w, h = bounds
    count = min(w * h, PLANE_DRAWS)
    rows = rng.integers(y, y + h, size=count)
    cols = rng.integers(x, x + w, size=count)
    z = depth[rows, cols].astype(np.float64)
    valid = ~hole_mask(z)
    rows, cols, z = rows[valid][:PLANE_POINTS], cols[valid][:PLANE_POINTS], z[valid][:PLANE_POINTS]
    return np.stack([cols, rows, z], axis=1).astype(np.float64)


def _solve3(matrix: np.ndarray, rhs: np.ndarray) -> np.ndarray | None:
    """``matrix @ x = rhs`` for one 3 x 3 system by Cramer's rule (no LAPACK: see ``fit_support``)."""
    c0, c1, c2 = matrix[:, 0], matrix[:, 1], matrix[:, 2]
    det = float((c0 * np.cross(c1, c2)).sum())
    if not math.isfinite(det) or abs(det) < 1e-300:
        return None
    x = np.array([(rhs * np.cross(c1, c2)).sum(), (c0 * np.cross(rhs, c2)).sum(), (c0 * np.cross(c1, rhs)).sum()])
    x /= det
    return x if np.isfinite(x).all() else None


def _inverse_depth_fit(points: np.ndarray) -> np.ndarray | None:
    """Least-squares ``(a, b, c)`` of ``1 / z = a u + b v + c``, weighted by ``z^2`` so that the
    residual is in metres of depth; pixel coordinates centred for the conditioning."""
    u0, v0 = points[:, 0].mean(), points[:, 1].mean()
    weight = points[:, 2] ** 2
    columns = (points[:, 0] - u0, points[:, 1] - v0, np.ones(len(points)))
    target = 1.0 / points[:, 2]
    with np.errstate(over="ignore", invalid="ignore"):
        normal = np.array([[(weight ** 2 * p * q).sum() for q in columns] for p in columns])
        rhs = np.array([(weight ** 2 * p * target).sum() for p in columns])
    solution = _solve3(normal, rhs)
    if solution is None:
        return None
    a, b, c = solution
    return np.array([a, b, c - a * u0 - b * v0])


def _plane_through(points: np.ndarray) -> np.ndarray:
    """``(K, 3)`` models through ``(K, 3, 3)`` point triples (u, v, 1/z), NaN where collinear."""
    u, v, w = points[:, :, 0], points[:, :, 1], 1.0 / points[:, :, 2]
    du1, dv1, dw1 = u[:, 1] - u[:, 0], v[:, 1] - v[:, 0], w[:, 1] - w[:, 0]
    du2, dv2, dw2 = u[:, 2] - u[:, 0], v[:, 2] - v[:, 0], w[:, 2] - w[:, 0]
    nu, nv, nw = dv1 * dw2 - dw1 * dv2, dw1 * du2 - du1 * dw2, du1 * dv2 - dv1 * du2
    with np.errstate(divide="ignore", invalid="ignore"):
        a, b = np.where(np.abs(nw) > 1e-6, -nu / nw, np.nan), np.where(np.abs(nw) > 1e-6, -nv / nw, np.nan)
    return np.stack([a, b, w[:, 0] - a * u[:, 0] - b * v[:, 0]], axis=1)


def _inverse_depth(models: np.ndarray, points: np.ndarray) -> np.ndarray:
    """The inverse depth at the points of one model ``(3,)`` -> ``(N,)``, or of ``(K, 3)`` models ->
    ``(K, N)`` (elementwise broadcasting, no matrix product)."""
    return models[..., 0, None] * points[:, 0] + models[..., 1, None] * points[:, 1] + models[..., 2, None]


def _inverse_depth_window(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The inverse depths within ``PLANE_TOLERANCE`` of each depth ``z``: ``|z - 1/w| < t`` is
    ``1/(z + t) < w < 1/(z - t)``, so models are compared with no division per model and point."""
    with np.errstate(divide="ignore"):
        high = np.where(z > PLANE_TOLERANCE, 1.0 / np.maximum(z - PLANE_TOLERANCE, 1e-12), np.inf)
    return 1.0 / (z + PLANE_TOLERANCE), high


def _inliers(models: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Points within ``PLANE_TOLERANCE`` of the depth of one model ``(3,)``, or of each of ``(K, 3)``."""
    low, high = _inverse_depth_window(points[:, 2])
    inverse = _inverse_depth(models, points)
    return (inverse > low) & (inverse < high)


def _inlier_counts(models: np.ndarray, points: np.ndarray) -> np.ndarray:
    """The inliers of each of the ``(K, 3)`` models, ``PLANE_CHUNK`` models at a time (a bounded
    temporary)."""
    return np.concatenate([np.count_nonzero(_inliers(models[start:start + PLANE_CHUNK], points), axis=1)
                           for start in range(0, len(models), PLANE_CHUNK)])


def _ransac_plane(points: np.ndarray, rng) -> np.ndarray | None:
    """The 3-point hypothesis most of ``points`` agree with, refined by two rounds of least squares
    on its inliers; None where there is none."""
    if len(points) < PLANE_MIN_POINTS:
        return None
    models = _plane_through(points[rng.integers(0, len(points), size=(PLANE_ITERATIONS, 3))])
    models = models[np.isfinite(models).all(axis=1)]
    if len(models) == 0:
        return None
    model = models[int(np.argmax(_inlier_counts(models, points)))]
    for _ in range(2):
        inliers = _inliers(model, points)
        if inliers.sum() < PLANE_MIN_POINTS:
            return None
        model = _inverse_depth_fit(points[inliers])
        if model is None:
            return None
    return model


def _parallel(model: np.ndarray, other: np.ndarray, points: np.ndarray) -> bool:
    """Whether two planes are parallel, from pixels alone: for planes ``n . X = d1`` and
    ``n . X = d2`` the inverse depths keep the ratio ``d1 / d2`` at every pixel; a wall or a
    slanted board makes it vary across the points."""
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = _inverse_depth(model, points) / _inverse_depth(other, points)
    ratio = ratio[np.isfinite(ratio)]
    if len(ratio) == 0:
        return False
    low, middle, high = np.percentile(ratio, [5, 50, 95])
    return middle > 0 and (high - low) / middle <= RAISED_PARALLEL


def _raised_plane(model: np.ndarray, points: np.ndarray, rng) -> np.ndarray | None:
    """A plane parallel to ``model`` and at least ``RAISED_MIN_RISE`` in front of it that also
    explains ``PLANE_MIN_FRACTION`` of the points: a table top over the floor it stands on."""
    inverse = _inverse_depth(model, points)
    with np.errstate(divide="ignore", invalid="ignore"):
        rise = np.where(inverse > 0, 1.0 / inverse - points[:, 2], np.inf)  # beyond the plane's horizon: in front
    high = points[rise >= RAISED_MIN_RISE]
    if len(high) < PLANE_MIN_FRACTION * len(points):
        return None
    raised = _ransac_plane(high, rng)
    if raised is None:
        return None
    on_raised = _inliers(raised, points)
    if on_raised.mean() < PLANE_MIN_FRACTION or not _parallel(raised, model, points[on_raised]):
        return None
    return raised


def fit_support(depth, bounds: tuple[int, int, int, int] | None = None) -> SupportPlane | None:
    """The support plane of the valid depth inside ``bounds`` (x, y, w, h; default the whole image).

    RANSAC on 3-point hypotheses keeps the one most pixels agree with (within ``PLANE_TOLERANCE``),
    then two rounds of least squares on its inliers. ``None`` when too few valid pixels or no plane
    explains ``PLANE_MIN_FRACTION`` of them: objects and clutter may cover a minority of the region,
    not most of it. Where the frame shows the floor around a table, the floor can be the larger
    plane; a parallel plane at least ``RAISED_MIN_RISE`` nearer the camera that is as large as a
    support must be (the table top the objects stand on) is taken instead.
    No BLAS/LAPACK: each worker thread that calls a matrix product gets its own
    buffers, and the service's memory would grow with its threads; the hypotheses are scored
    ``PLANE_CHUNK`` at a time by elementwise broadcasting instead.
    """
    d = np.asarray(depth)
    if d.ndim != 2:
        raise ValueError(f"depth must be a 2-D H x W array, got shape {d.shape}")
    bounds = bounds or (0, 0, d.shape[1], d.shape[0])
    rng = np.random.default_rng(PLANE_SEED)
    points = _valid_samples(d, bounds, rng)
    model = _ransac_plane(points, rng)
    if model is None:
        return None
    raised = _raised_plane(model, points, rng)
    model = model if raised is None else raised
    fraction = float(_inliers(model, points).mean())
    if fraction < PLANE_MIN_FRACTION:
        return None
    return SupportPlane(float(model[0]), float(model[1]), float(model[2]), fraction)


# ----------------------------------------------------------------- one grasp
@dataclass(frozen=True)
class GraspChecks:
    """Each check True / False, or None where it was not checked (see the module docstring)."""

    support: bool | None
    on_object: bool | None
    opening: bool | None
    fingers_clear: bool | None
    in_image: bool | None

    @property
    def passed(self) -> bool:
        """No check failed (those not checked do not count)."""
        return all(value is not False for value in asdict(self).values())

    def as_dict(self) -> dict[str, bool | None]:
        return asdict(self)


@dataclass(frozen=True)
class CheckedGrasp:
    grasp: Grasp
    checks: GraspChecks


@dataclass(frozen=True)
class Fingers:
    """The finger footprints of one grasp, in pixels: centres, thickness (along) and width (across)."""

    centres: tuple[tuple[float, float], tuple[float, float]]
    thickness: float
    width: float


def finger_footprints(grasp: Grasp, gripper: Gripper, pixels_per_metre: float | None) -> Fingers:
    """Where the two fingers land: just outside the ends of the opening axis.

    With ``pixels_per_metre`` (at the object) the gripper's own finger size; without, the network's
    jaw size across and the gripper's thickness-to-width proportion along.
    """
    if pixels_per_metre is None:
        width = grasp.width
        thickness = grasp.width * gripper.finger_thickness / gripper.finger_width
    else:
        width = gripper.finger_width * pixels_per_metre
        thickness = gripper.finger_thickness * pixels_per_metre
    # At least a pixel; at most far beyond any image (absurd intrinsics must not overflow the arithmetic).
    width, thickness = (min(max(v, 1.0), MAX_FOOTPRINT_PX) for v in (width, thickness))
    reach = grasp.length / 2 + thickness / 2
    dx, dy = reach * math.cos(grasp.angle), -reach * math.sin(grasp.angle)
    return Fingers(((grasp.x - dx, grasp.y - dy), (grasp.x + dx, grasp.y + dy)), thickness, width)


def _footprint_pixels(centre: tuple[float, float], angle: float, thickness: float, width: float,
                      shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns of the image pixels whose centres lie in the rotated footprint (at least the
    pixel under its centre where that is in the image)."""
    h, w = shape
    x, y = centre
    reach = int(math.ceil(math.hypot(thickness, width) / 2)) + 1
    r0, r1 = max(int(round(y)) - reach, 0), min(int(round(y)) + reach + 1, h)
    c0, c1 = max(int(round(x)) - reach, 0), min(int(round(x)) + reach + 1, w)
    if r0 >= r1 or c0 >= c1:
        return np.empty(0, int), np.empty(0, int)
    rows, cols = np.mgrid[r0:r1, c0:c1]
    along = (cols - x) * math.cos(angle) - (rows - y) * math.sin(angle)
    across = (cols - x) * math.sin(angle) + (rows - y) * math.cos(angle)
    inside = (np.abs(along) <= thickness / 2) & (np.abs(across) <= width / 2)
    r, c = int(round(y)), int(round(x))
    if not inside.any() and r0 <= r < r1 and c0 <= c < c1:
        inside[r - r0, c - c0] = True
    return rows[inside], cols[inside]


def _valid_depths(depth: np.ndarray, rows, cols) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows, columns and depths (float64) of the valid pixels among ``rows, cols``: a footprint read
    once for every test of it."""
    z = depth[rows, cols].astype(np.float64)
    valid = ~hole_mask(z)
    return rows[valid], cols[valid], z[valid]


def _finger_can_descend(rows, cols, z, top: float, gripper: Gripper, elevation: Elevation) -> bool:
    """True when at most ``BLOCKED_FRACTION`` of the footprint's valid pixels (``_valid_depths``) stand
    above the elevation the fingertip must reach: ``finger_depth`` below the top (``top``'s elevation),
    or just above the support if that is higher. False without a valid pixel."""
    if len(z) == 0:
        return False
    target = np.maximum(top - gripper.finger_depth, elevation.support(cols, rows) + TABLE_MARGIN)
    blocked = elevation.of(cols, rows, z) > target + FINGER_TOLERANCE
    return float(blocked.mean()) <= BLOCKED_FRACTION


@dataclass(frozen=True)
class FingerPath:
    """Where a finger coming down along the table's normal travels: a box in the optical frame, from
    the object's top (``centre`` lies there, on the box's top face) down to the fingertip's target,
    ``depth`` lower along ``-up``; ``half`` = half its thickness (along the opening) and half its width."""

    centre: np.ndarray
    along: np.ndarray
    across: np.ndarray
    up: np.ndarray
    half: tuple[float, float]
    depth: float


def finger_paths(grasp: Grasp, top: float, gripper: Gripper, elevation: Elevation) -> list[FingerPath] | None:
    """Both fingers' paths for the table approach (``elevation`` along the table's normal), beside the
    ends of the opening in the plane through the object's top parallel to the table; None where a ray
    through the opening's ends misses that plane."""
    k = elevation.intrinsics
    top_point = np.array(k.point(grasp.x, grasp.y, top))
    ends = opening_on_table(grasp, top_point, k, elevation.normal)
    if ends is None:
        return None
    first, second = np.asarray(ends)
    along = (second - first) / max(float(np.linalg.norm(second - first)), 1e-12)
    up = np.asarray(elevation.normal)
    across = np.cross(up, along)
    top_elevation = float(elevation.of(grasp.x, grasp.y, top))
    # Down to finger_depth below the top, or to just above the table (a top lower than that, on no
    # object, has no path: no evidence, not clear).
    depth = top_elevation - max(top_elevation - gripper.finger_depth, TABLE_MARGIN)
    half = (gripper.finger_thickness / 2, gripper.finger_width / 2)
    return [FingerPath(end + sign * half[0] * along, along, across, up, half, depth)
            for end, sign in ((first, -1.0), (second, 1.0))]


# A path's 8 corners in its own axes, in units of its half thickness, half width and -depth.
_BOX_CORNERS = np.array([(i, j, h) for i in (-1, 1) for j in (-1, 1) for h in (1, 0)], float)


def _path_is_clear(depth: np.ndarray, path: FingerPath, intrinsics: Intrinsics) -> bool:
    """Does the depth show the finger's path free? Each pixel whose ray crosses the path's box gives
    evidence: the surface it sees lies beyond the box (the ray passed through free space), inside it
    above the fingertip's target (blocked), at the target (reached), or nearer than the box and off
    its column (an occluder: no evidence), as for holes. True when at most ``BLOCKED_FRACTION`` of
    the evidence is blocked; False with evidence from fewer than ``PATH_MIN_EVIDENCE`` of the rays.
    The image of a path is not the finger's footprint at the top: on a tilted camera a finger going
    down is seen further along the tilt."""
    k = intrinsics
    (a, b), low = path.half, -path.depth
    axes = np.stack([path.along, path.across, path.up])
    corners = path.centre + (_BOX_CORNERS * (a, b, low)) @ axes
    if (corners[:, 2] <= 1e-9).any():
        return False
    u = k.fx * corners[:, 0] / corners[:, 2] + k.cx
    v = k.fy * corners[:, 1] / corners[:, 2] + k.cy
    height, width = depth.shape
    c0, c1 = max(int(np.floor(u.min())), 0), min(int(np.ceil(u.max())) + 1, width)
    r0, r1 = max(int(np.floor(v.min())), 0), min(int(np.ceil(v.max())) + 1, height)
    if c0 >= c1 or r0 >= r1 or (c1 - c0) * (r1 - r0) > MAX_PATH_PIXELS:
        return False
    z = depth[r0:r1, c0:c1].astype(np.float64).ravel()
    rx = (np.arange(c0, c1) - k.cx) / k.fx
    ry = (np.arange(r0, r1) - k.cy) / k.fy
    # A point at depth s on a pixel's ray has box coordinates s * slope - start: linear in s.
    slope = (rx[None, :, None] * axes[:, 0] + ry[:, None, None] * axes[:, 1] + axes[:, 2]).reshape(-1, 3)
    slope = np.where(np.abs(slope) < 1e-12, 1e-12, slope)  # a ray parallel to a face: it stays in or out
    start = axes @ path.centre
    near, far = (np.array([-a, -b, low]) + start) / slope, (np.array([a, b, 0.0]) + start) / slope
    entry = np.minimum(near, far).max(axis=1)
    leave = np.maximum(near, far).min(axis=1)
    crosses = (entry <= leave) & (leave > 0) & ~hole_mask(z)
    seen = z[:, None] * slope - start                         # the seen surface in box coordinates
    over_column = (np.abs(seen[:, 0]) <= a) & (np.abs(seen[:, 1]) <= b)
    above_target = seen[:, 2] > low + FINGER_TOLERANCE
    blocked = int((crosses & (z <= leave) & over_column & above_target).sum())
    free = int((crosses & ((z > leave) | (over_column & ~above_target & (z >= entry)))).sum())
    evidence = blocked + free
    return evidence > 0 and evidence >= PATH_MIN_EVIDENCE * crosses.sum() and blocked / evidence <= BLOCKED_FRACTION


def _beyond_support(rows, cols, z, elevation: Elevation) -> bool:
    """True when most of the footprint's valid pixels (``_valid_depths``) lie more than ``EDGE_DROP``
    below the support: the finger hangs over the support's edge (the floor or a wall behind a table),
    so what the centre stands on is the support's own rim, not an object on it."""
    return len(z) > 0 and float(np.median(elevation.above_support(cols, rows, z))) < -EDGE_DROP


def _inside(grasp: Grasp, fingers: Fingers, bounds: tuple[int, int, int, int]) -> bool:
    """The rectangle lengthened by both fingers (and as wide as the wider of jaw and finger) lies in
    ``bounds``, pixel edges included."""
    outline = Grasp(grasp.x, grasp.y, grasp.angle, grasp.length + 2 * fingers.thickness,
                    max(grasp.width, fingers.width))
    corners = outline.corners()
    x, y, w, h = bounds
    return bool(((corners[:, 0] >= x - 0.5) & (corners[:, 0] <= x + w - 0.5)
                 & (corners[:, 1] >= y - 0.5) & (corners[:, 1] <= y + h - 0.5)).all())


def check_approach(approach: str) -> str:
    if approach not in APPROACHES:
        raise ValueError(f"approach must be one of {', '.join(APPROACHES)}, not {approach!r}")
    return approach


def opening_metres(grasp: Grasp, top: float, intrinsics: Intrinsics, table_normal=None) -> float:
    """The grasp's opening at the object's top (depth ``top`` at its centre): ``length * top / fx``,
    or, given the table's normal (optical frame, ``SupportPlane.in_camera``), in the plane there
    parallel to the table (where the grasp's rays miss that plane, ``length * top / fx`` too)."""
    if table_normal is not None:
        opening = table_opening(grasp, intrinsics.point(grasp.x, grasp.y, top), intrinsics, table_normal)
        if opening is not None:
            return opening
    return grasp.length * top / intrinsics.fx


def check_grasp(grasp: Grasp, depth, gripper: Gripper, plane: SupportPlane | None,
                intrinsics: Intrinsics | None = None,
                bounds: tuple[int, int, int, int] | None = None, approach: str = "camera") -> GraspChecks:
    """The checks of one grasp (pixels of ``depth``, metres) against ``plane`` from ``fit_support``."""
    return _checks(grasp, np.asarray(depth), gripper, plane, intrinsics, bounds,
                   elevation_for(plane, intrinsics, approach))


def _checks(grasp: Grasp, d: np.ndarray, gripper: Gripper, plane: SupportPlane | None,
            intrinsics: Intrinsics | None, bounds: tuple[int, int, int, int] | None,
            elevation: Elevation) -> GraspChecks:
    """``check_grasp`` with the approach's elevation given (``rank_grasps`` finds it once for all)."""
    bounds = bounds or (0, 0, d.shape[1], d.shape[0])
    top = robust_depth(d, grasp.x, grasp.y)
    scale = None if intrinsics is None or top is None else 0.5 * (intrinsics.fx + intrinsics.fy) / top
    fingers = finger_footprints(grasp, gripper, scale)
    in_image = _inside(grasp, fingers, bounds)
    if top is None:
        return GraspChecks(plane is not None, False, None if intrinsics is None else False, False, in_image)
    footprints = [_valid_depths(d, *_footprint_pixels(centre, grasp.angle, fingers.thickness, fingers.width, d.shape))
                  for centre in fingers.centres]
    on_object = None if plane is None else bool(
        elevation.above_support(grasp.x, grasp.y, top) >= OBJECT_MIN_HEIGHT
        and not any(_beyond_support(*footprint, elevation) for footprint in footprints))
    opening = None
    if intrinsics is not None:
        opening = bool(0 < opening_metres(grasp, top, intrinsics, elevation.normal) <= gripper.max_opening)
    paths = None if elevation.normal is None else finger_paths(grasp, top, gripper, elevation)
    if paths is not None:
        clear = all(_path_is_clear(d, path, intrinsics) for path in paths)
    else:
        top_elevation = float(elevation.of(grasp.x, grasp.y, top))
        clear = all(_finger_can_descend(*footprint, top_elevation, gripper, elevation) for footprint in footprints)
    return GraspChecks(plane is not None, on_object, opening, clear, in_image)


# ----------------------------------------------------------------- ranking
def fitted_to_gripper(grasp: Grasp, depth, gripper: Gripper, intrinsics: Intrinsics | None,
                      table_normal=None) -> Grasp:
    """``grasp`` narrowed to the gripper's ``max_opening`` where it opens wider (with intrinsics and
    depth at its centre; else as it is), its jaw in proportion; the opening as ``opening_metres``
    measures it (on the table's plane where its normal is given).

    The network's openings run wide of the objects (about 1.2 x the labelled ones on Cornell), and
    an opening the gripper lacks is no reason to drop a grasp: the gripper opens as far as it can
    and the fingers test, at that opening, says whether the object fits between the fingers."""
    if intrinsics is None:
        return grasp
    top = robust_depth(np.asarray(depth), grasp.x, grasp.y)
    if top is None:
        return grasp
    opening = opening_metres(grasp, top, intrinsics, table_normal)
    if opening <= gripper.max_opening:
        return grasp
    # Just inside, as the check compares <=. On the table's plane the opening is not proportional to
    # the length in pixels (perspective): proportional steps converge on it, in at most four over
    # 17,546 random wide grasps at tilts of 0-88 degrees; one that did not would fail the check.
    target = gripper.max_opening * (1 - 1e-7)
    for _ in range(10):
        factor = target / opening
        grasp = replace(grasp, length=grasp.length * factor, width=grasp.width * factor)
        opening = opening_metres(grasp, top, intrinsics, table_normal)
        if abs(opening - target) <= 1e-7 * target:
            break
    return grasp


FIT_SUPPORT = "fit"  # rank_grasps's default plane: fitted inside the bounds


def rank_grasps(grasps, depth, gripper: Gripper, intrinsics: Intrinsics | None = None,
                bounds: tuple[int, int, int, int] | None = None,
                plane: SupportPlane | None | str = FIT_SUPPORT, approach: str = "camera") -> list[CheckedGrasp]:
    """``grasps`` fitted to the gripper (``fitted_to_gripper``) and re-ranked: those passing every
    check first, then the rest, each group by quality. ``approach``: the pose whose opening is
    checked (``APPROACHES``, the module docstring).

    The support plane is fitted inside ``bounds`` unless one is given (None: fitted, and none found).
    """
    d = np.asarray(depth)
    if plane == FIT_SUPPORT:
        plane = fit_support(d, bounds)
    elevation = elevation_for(plane, intrinsics, approach)
    fitted = [fitted_to_gripper(g, d, gripper, intrinsics, elevation.normal) for g in grasps]
    checked = [CheckedGrasp(g, _checks(g, d, gripper, plane, intrinsics, bounds, elevation)) for g in fitted]
    # Stable sort: equal qualities keep the network's order.
    return sorted(checked, key=lambda c: (not c.checks.passed, -c.grasp.quality))
