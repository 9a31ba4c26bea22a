"""Output maps: training targets and decoding (docs/conventions.md, "Output maps").

``GraspMaps`` holds four float32 ``H x W`` maps: ``q`` in [0, 1], ``cos2`` / ``sin2`` =
cos / sin of twice the grasp angle, and ``width`` = opening in pixels / ``WIDTH_SCALE``.

* ``draw_targets`` rasterises ground-truth grasps: each rectangle's middle third along the opening
  axis (length/3 x full jaw size) gets Q = 1, its angle and its opening; later rectangles overwrite
  earlier ones where they overlap. ``q_target="gaussian"`` draws Q over the same pixels as a
  Gaussian bump peaking at 1 on the rectangle's centre (0.61 at the middle third's ends and at the
  jaws' edges; the Gaussian grasp representation of Cao et al., 2022), and where rectangles overlap
  the one with the higher Q there gives all four maps.
* ``smooth`` blurs the network outputs (sigma 2 on Q, sigma 2 on cos/sin *before* atan2, sigma 1
  on width) and returns ``(q, angle, length_px)``.
* ``decode`` returns the grasps at the local maxima of the smoothed Q, at least ``min_distance``
  pixels apart, above ``threshold``, best first; ``[]`` when no pixel is above the threshold.
  Each maximum is moved to the centroid of its summit (sub-pixel; see ``find_peaks``), so a
  returned grasp's smoothed Q is always within ``PEAK_TOLERANCE`` of its peak's.
  A decoded grasp's jaw size (``width``) is ``length / 2``.
  Maps averaged over several views of the input (grasp.rotations) also hold the views' mean
  angle-vector length, and so how well the views agree on the angle (``angle_agreement``).
  ``decode`` then finds the ``AGREEMENT_POOL`` best peaks by Q and ranks them by Q times their
  agreement, which is the quality it returns.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Sequence

import cv2
import numpy as np

from grasp.constants import DECODE_MIN_DISTANCE, DECODE_THRESHOLD, WIDTH_SCALE
from grasp.rectangle import Grasp

MAP_NAMES = ("q", "cos2", "sin2", "width")
#: Q values within this of a peak's value form its summit (see find_peaks).
PEAK_TOLERANCE = 0.1
#: Peaks (by Q) that ``decode`` ranks by Q x angle agreement where the maps are averaged over views.
AGREEMENT_POOL = 10
# Gaussian smoothing (pixels) of Q, of cos/sin (before atan2) and of the width map.
Q_SIGMA, ANGLE_SIGMA, WIDTH_SIGMA = 2.0, 2.0, 1.0


@dataclass(frozen=True)
class GraspMaps:
    """The four grasp maps, float32 ``H x W`` each (converted on construction).

    ``view_lengths`` (same shape) is set only on maps averaged over several views
    (grasp.rotations.average): the mean length of the views' own ``(cos2, sin2)`` vectors, against
    which the averaged vector's length says how well they agree on the angle (``angle_agreement``).
    """

    q: np.ndarray
    cos2: np.ndarray
    sin2: np.ndarray
    width: np.ndarray
    view_lengths: np.ndarray | None = None

    def __post_init__(self) -> None:
        shape = None
        for name in MAP_NAMES + (("view_lengths",) if self.view_lengths is not None else ()):
            arr = np.asarray(getattr(self, name))
            if arr.ndim != 2:
                raise ValueError(f"GraspMaps.{name} must be 2-D (H x W), got shape {arr.shape}")
            if shape is not None and arr.shape != shape:
                raise ValueError(f"GraspMaps.{name} has shape {arr.shape}, expected {shape} like q")
            shape = arr.shape
            object.__setattr__(self, name, np.ascontiguousarray(arr, dtype=np.float32))

    @property
    def shape(self) -> tuple[int, int]:
        return self.q.shape

    @classmethod
    def from_array(cls, array) -> "GraspMaps":
        """From a ``4 x H x W`` (or ``1 x 4 x H x W`` / four ``1 x 1 x H x W``) array, order q, cos2, sin2, width."""
        if isinstance(array, (list, tuple)):
            parts = [np.asarray(a) for a in array]
            if len(parts) != 4:
                raise ValueError(f"expected 4 maps (q, cos2, sin2, width), got {len(parts)}")
            return cls(*(p.reshape(p.shape[-2:]) if p.ndim > 2 and np.prod(p.shape[:-2]) == 1 else p
                         for p in parts))
        arr = np.asarray(array)
        if arr.ndim == 4 and arr.shape[0] == 1:
            arr = arr[0]
        if arr.ndim != 3 or arr.shape[0] != 4:
            raise ValueError(f"expected a 4 x H x W array of maps, got shape {arr.shape}")
        return cls(arr[0], arr[1], arr[2], arr[3])

    def cropped(self, rows: int, cols: int) -> "GraspMaps":
        """The top-left ``rows x cols`` of every map (``view_lengths`` too)."""
        return GraspMaps(*(None if m is None else m[:rows, :cols]
                           for m in (self.q, self.cos2, self.sin2, self.width, self.view_lengths)))

    def to_array(self) -> np.ndarray:
        """``4 x H x W`` float32, order q, cos2, sin2, width."""
        return np.stack([self.q, self.cos2, self.sin2, self.width])


class SmoothedMaps(NamedTuple):
    q: np.ndarray          # smoothed quality, float32 H x W
    angle: np.ndarray      # radians in [-pi/2, pi/2], float32 H x W
    length_px: np.ndarray  # opening in pixels, float32 H x W


def _check_shape(shape) -> tuple[int, int]:
    try:
        h, w = (int(s) for s in shape)
    except (TypeError, ValueError):
        raise ValueError(f"shape must be (H, W), got {shape!r}") from None
    if h <= 0 or w <= 0:
        raise ValueError(f"shape must be positive, got {(h, w)}")
    return h, w


Q_TARGETS = ("middle_third", "gaussian")
DEFAULT_Q_TARGET = Q_TARGETS[0]  # the paper's: Q = 1 over each middle third


def _middle_third(g: Grasp, h: int, w: int, q_target: str):
    """Pixels (centres at integer coordinates) inside the middle third of ``g``, within its bounding
    box, and their target Q: ``(rows, cols, inside, q)`` or None."""
    reach = 0.5 * np.hypot(g.length / 3.0, g.width) + 1.0
    r0, r1 = max(int(np.floor(g.y - reach)), 0), min(int(np.ceil(g.y + reach)) + 1, h)
    c0, c1 = max(int(np.floor(g.x - reach)), 0), min(int(np.ceil(g.x + reach)) + 1, w)
    if r0 >= r1 or c0 >= c1:
        return None  # entirely outside the image
    dy = np.arange(r0, r1, dtype=np.float64)[:, None] - g.y
    dx = np.arange(c0, c1, dtype=np.float64)[None, :] - g.x
    cos_a, sin_a = np.cos(g.angle), np.sin(g.angle)
    along = dx * cos_a - dy * sin_a    # image direction (cos a, -sin a)
    across = dx * sin_a + dy * cos_a   # perpendicular (sin a, cos a)
    inside = (np.abs(along) <= g.length / 6.0) & (np.abs(across) <= g.width / 2.0)
    if not inside.any():
        # Rectangles thinner than a pixel still mark the pixel at their centre.
        r, c = int(round(g.y)), int(round(g.x))
        if not (r0 <= r < r1 and c0 <= c < c1):
            return None
        inside[r - r0, c - c0] = True
    if q_target == "gaussian":
        # One sigma at the middle third's ends along the opening and at the jaws' edges across it.
        q = np.exp(-0.5 * ((along / max(g.length / 6.0, 0.5)) ** 2 + (across / max(g.width / 2.0, 0.5)) ** 2))
    else:
        q = np.ones(inside.shape)
    return slice(r0, r1), slice(c0, c1), inside, q.astype(np.float32)


def draw_targets(grasps: Sequence[Grasp], shape, q_target: str = DEFAULT_Q_TARGET) -> GraspMaps:
    """Training targets for ``grasps`` on an image of ``shape`` ``(H, W)``.

    A pixel belongs to a rectangle's middle third when its centre lies inside it (exact test in
    the rectangle's frame). Invalid (NaN) grasps are skipped. ``q_target`` (``Q_TARGETS``) is the
    Q profile over those pixels; where rectangles overlap, a later one overwrites an earlier one
    where its Q is at least as high.
    """
    if q_target not in Q_TARGETS:
        raise ValueError(f"q_target must be one of {Q_TARGETS}, got {q_target!r}")
    h, w = _check_shape(shape)
    maps = [np.zeros((h, w), np.float32) for _ in MAP_NAMES]
    for g in grasps:
        if not g.is_valid or g.length <= 0 or g.width <= 0:
            continue
        region = _middle_third(g, h, w, q_target)
        if region is None:
            continue
        rows, cols, inside, q = region
        take = inside & (q >= maps[0][rows, cols])
        values = (q, np.cos(2 * g.angle), np.sin(2 * g.angle), min(g.length / WIDTH_SCALE, 1.0))
        for target, value in zip(maps, values):
            window = target[rows, cols]
            window[take] = value[take] if isinstance(value, np.ndarray) else value
    return GraspMaps(*maps)


def _kernel_radius(sigma: float) -> int:
    # The kernel OpenCV itself picks for float images (4 sigma each side), stated so that a blur
    # at one pixel knows how far it reaches.
    return int(math.ceil(4 * sigma))


def _blur(image: np.ndarray, sigma: float) -> np.ndarray:
    size = 2 * _kernel_radius(sigma) + 1
    return cv2.GaussianBlur(image, (size, size), sigmaX=sigma, sigmaY=sigma, borderType=cv2.BORDER_REFLECT)


def _blurred_at(image: np.ndarray, sigma: float, row: int, col: int) -> np.float32:
    """``_blur(image, sigma)[row, col]`` from the window the kernel reaches: a window cut by the
    image's border reflects there just as the whole image does."""
    reach = _kernel_radius(sigma)
    h, w = image.shape
    r0, c0 = max(row - reach, 0), max(col - reach, 0)
    window = np.ascontiguousarray(image[r0:min(row + reach + 1, h), c0:min(col + reach + 1, w)])
    return _blur(window, sigma)[row - r0, col - c0]


def smooth_quality(q: np.ndarray) -> np.ndarray:
    """The smoothed Q map (what ``smooth`` returns as ``q``)."""
    return _blur(q, Q_SIGMA)


def _angle(cos2, sin2):
    return (np.float32(0.5) * np.arctan2(sin2, cos2)).astype(np.float32)


def _agreement(length, view_length):
    """The averaged angle vector's length over the views' mean length, in [0, 1] (0 where the views
    have no length); arrays or scalars."""
    positive = view_length > 0
    return np.where(positive, np.minimum(length / np.where(positive, view_length, 1.0), 1.0), 0.0)


def angle_agreement(maps: GraspMaps) -> np.ndarray | None:
    """Per pixel, how well the averaged views agree on the angle: 1 where all give the same, 0 where
    they cancel (a 0 and a 90 degree grasp); None for one view's maps. Both lengths are smoothed as
    the angle is (what ``decode`` computes at its peaks alone)."""
    if maps.view_lengths is None:
        return None
    length = np.hypot(_blur(maps.cos2, ANGLE_SIGMA), _blur(maps.sin2, ANGLE_SIGMA))
    return _agreement(length, _blur(maps.view_lengths, ANGLE_SIGMA)).astype(np.float32)


def smooth(maps: GraspMaps) -> SmoothedMaps:
    """Smoothed ``(q, angle, length_px)`` as docs/conventions.md defines them; cos/sin are blurred before atan2."""
    angle = _angle(_blur(maps.cos2, ANGLE_SIGMA), _blur(maps.sin2, ANGLE_SIGMA))
    length_px = (_blur(maps.width, WIDTH_SIGMA) * WIDTH_SCALE).astype(np.float32)
    return SmoothedMaps(smooth_quality(maps.q), angle, length_px)


def _summit(q: np.ndarray, r: int, c: int, reach: int) -> tuple[float, float, np.ndarray, tuple[int, int]]:
    """Centroid ``(row, col)`` of the near-maximum region around the peak ``(r, c)``.

    Returns the centroid, the region's mask and the mask's top-left offset in ``q``.
    """
    h, w = q.shape
    r0, r1, c0, c1 = max(r - reach, 0), min(r + reach + 1, h), max(c - reach, 0), min(c + reach + 1, w)
    # A flood fill from the peak visits the summit alone (labelling every component costs more).
    filled = np.zeros((r1 - r0 + 2, c1 - c0 + 2), np.uint8)
    floor = float(q[r, c] - np.float32(PEAK_TOLERANCE))
    _, _, _, (x, y, width, height) = cv2.floodFill(
        np.ascontiguousarray(q[r0:r1, c0:c1]), filled, (c - c0, r - r0), 0, loDiff=float(q[r, c]) - floor,
        upDiff=math.inf, flags=8 | cv2.FLOODFILL_FIXED_RANGE | cv2.FLOODFILL_MASK_ONLY | (1 << 8))
    region = filled[1:-1, 1:-1].view(bool)
    moments = cv2.moments(region[y:y + height, x:x + width].view(np.uint8), binaryImage=True)
    return (moments["m01"] / moments["m00"] + r0 + y, moments["m10"] / moments["m00"] + c0 + x, region, (r0, c0))


def find_peaks(q: np.ndarray, top_k: int, min_distance: int, threshold: float) -> list[tuple[float, float]]:
    """``(row, col)`` (sub-pixel) of up to ``top_k`` peaks of ``q`` above ``threshold``, best first,
    at least ``min_distance`` apart.

    Candidates are the maxima of their ``(2 * min_distance + 1)^2`` neighbourhood. Each peak is
    then moved to the middle of its summit, the connected region within ``PEAK_TOLERANCE`` of the
    peak value: the flat top of a long blob (a target's middle third, smoothed) otherwise peaks
    wherever rasterisation left it a little higher, up to many pixels from its centre.
    The centroid is kept only where it lies on the summit (else the peak pixel is).
    """
    size = 2 * min_distance + 1
    neighbourhood_max = cv2.dilate(q, cv2.getStructuringElement(cv2.MORPH_RECT, (size, size)),
                                   borderType=cv2.BORDER_CONSTANT, borderValue=-np.inf)
    candidates = cv2.findNonZero(((q >= neighbourhood_max) & (q > threshold)).view(np.uint8))
    if candidates is None:
        return []
    cols, rows = candidates.reshape(-1, 2).T
    order = np.argsort(-q[rows, cols], kind="stable")
    rows, cols = rows[order], cols[order]
    alive = np.ones(len(rows), bool)
    peaks: list[tuple[float, float]] = []
    reach = 4 * min_distance
    for i in range(len(rows)):
        if len(peaks) == top_k:
            break
        if not alive[i]:
            continue
        r, c = int(rows[i]), int(cols[i])
        cr, cc, region, (r0, c0) = _summit(q, r, c, reach)
        pr, pc = int(round(cr)), int(round(cc))
        if not region[pr - r0, pc - c0]:
            cr, cc = r, c  # a curved summit whose centroid falls off it: keep the peak itself
        # Later candidates on the same summit or near this peak are the same grasp.
        in_region = np.zeros(len(rows), bool)
        inside = (rows >= r0) & (rows < r0 + region.shape[0]) & (cols >= c0) & (cols < c0 + region.shape[1])
        in_region[inside] = region[rows[inside] - r0, cols[inside] - c0]
        alive &= ~in_region & ((rows - r) ** 2 + (cols - c) ** 2 >= min_distance ** 2)
        if all((cr - a) ** 2 + (cc - b) ** 2 >= min_distance ** 2 for a, b in peaks):
            peaks.append((float(cr), float(cc)))
    return peaks


def decode(maps: GraspMaps, top_k: int = 1, min_distance: int = DECODE_MIN_DISTANCE,
           threshold: float = DECODE_THRESHOLD) -> list[Grasp]:
    """Grasps at the local maxima of the smoothed Q, best first by the peak's Q (a grasp's ``quality``,
    read at its summit's centre, may be up to ``PEAK_TOLERANCE`` lower: docs/conventions.md);
    ``[]`` when none is above ``threshold``.

    Only Q is smoothed whole; the angle and the opening are the smoothed maps' values at the peaks,
    computed there alone (the same numbers as ``smooth``'s, for a fraction of the work).
    Where the maps are averaged over views (``view_lengths``), a grasp's quality is its smoothed Q
    times ``angle_agreement`` at its centre, and the best ``top_k`` by that of the ``AGREEMENT_POOL``
    best peaks by Q come back:
    averaged over turned views, a peak whose angle the views dispute is a less sure grasp
    (measured in docs/experiments.md, "Test-time rotations")."""
    if not isinstance(maps, GraspMaps):
        raise ValueError(f"decode expects GraspMaps, got {type(maps).__name__}")
    if int(top_k) < 1:
        raise ValueError(f"top_k must be >= 1, got {top_k}")
    if int(min_distance) < 1:
        raise ValueError(f"min_distance must be >= 1, got {min_distance}")
    if not 0.0 <= float(threshold) < 1.0:
        raise ValueError(f"threshold must be in [0, 1), got {threshold}")
    q = smooth_quality(maps.q)
    views = maps.view_lengths
    pool = int(top_k) if views is None else max(int(top_k), AGREEMENT_POOL)
    grasps = []
    for row, col in find_peaks(q, pool, int(min_distance), float(threshold)):
        r, c = int(round(row)), int(round(col))
        cos2, sin2 = _blurred_at(maps.cos2, ANGLE_SIGMA, r, c), _blurred_at(maps.sin2, ANGLE_SIGMA, r, c)
        angle = _angle(cos2, sin2)
        opening = max(float(np.float32(_blurred_at(maps.width, WIDTH_SIGMA, r, c) * WIDTH_SCALE)), 0.0)
        quality = float(q[r, c])
        if views is not None:
            quality *= float(_agreement(math.hypot(cos2, sin2), float(_blurred_at(views, ANGLE_SIGMA, r, c))))
        grasps.append(Grasp(col, row, float(angle), opening, opening / 2.0, quality))
    if views is not None:
        grasps = sorted(grasps, key=lambda g: -g.quality)[:int(top_k)]
    return grasps
