"""One synthetic tabletop scene: sampling, rendering, sensor effects and ground-truth grasps.

``generate_scene(config, seed)`` is a pure function of its arguments: the same seed gives the
same arrays, byte for byte. Everything random comes from one ``numpy.random.Generator``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from grasp.rectangle import Grasp
from training.synthetic.grasps import GripperSpec, antipodal_grasps
from training.synthetic.objects import ObjectSpec, sample_object
from training.synthetic.render import Camera, Grid, fill_convex, normals_from_points, raymarch
from training.synthetic.sensor import camera_rgb, sensor_depth
from training.synthetic.textures import (COLOURED_TABLE, clutter_texture, floor_texture, object_albedo, table_texture,
                                         value_noise)

STYLES = ("cornell", "jacquard")
# Cornell's labels leave a wide margin around the object (a 10 px pen gets a 25-28 px opening);
# Jacquard's are tight (21 px on a ladder's bars) with jaw sizes of 13-77 px at 1024.
GRIPPERS = {
    "cornell": GripperSpec(),
    "jacquard": GripperSpec(jaw_px=(9.0, 32.0), extra_scale=(1.0, 1.12), extra_m=(0.002, 0.01)),
}
_MIN_GRASP_HEIGHT = 0.004  # metres; thinner parts are not grasped from above
_FAR = 4.0  # metres; rays that meet nothing (above the horizon) read as holes
_BACKDROP_STREAM = 1 << 20  # spawn key of the backdrops' own generator (beyond any child a caller spawns)


@dataclass(frozen=True)
class SceneConfig:
    """What varies between datasets; everything else is randomised per scene."""

    style: str = "cornell"          # camera, sensor and image size like Cornell's or Jacquard's
    objects_min: int = 1
    objects_max: int = 4
    single_object_prob: float = 0.5  # Cornell shows one object; keep many such scenes
    range_depth_prob: float = 0.5    # Cornell's d.tiff holds Euclidean range, a RealSense z-depth
    coloured_table_prob: float = 0.0  # a table of one saturated colour (coloured foam boards, mats)
    level_surround_prob: float = 0.0  # beyond the table's edge, clutter of many colours level with it
    large_box_prob: float = 0.0      # share of boxes that are packaged goods, up to 30 cm (sample_object)
    gripper: GripperSpec | None = None  # None: the style's own (see GRIPPERS)

    def __post_init__(self) -> None:
        if self.style not in STYLES:
            raise ValueError(f"style must be one of {', '.join(STYLES)}, got {self.style!r}")
        if not 1 <= self.objects_min <= self.objects_max:
            raise ValueError(f"need 1 <= objects_min <= objects_max, got {self.objects_min}, {self.objects_max}")
        if self.gripper is None:
            object.__setattr__(self, "gripper", GRIPPERS[self.style])
        if self.objects_max > 12:
            raise ValueError(f"objects_max must be at most 12, got {self.objects_max}")
        for name in ("coloured_table_prob", "level_surround_prob", "large_box_prob"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {value}")

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the images."""
        return (640, 480) if self.style == "cornell" else (1024, 1024)


@dataclass
class Scene:
    rgb: np.ndarray            # uint8 H x W x 3, RGB order
    depth: np.ndarray          # float32 metres as a sensor gives it; NaN = no reading
    depth_perfect: np.ndarray  # float32 metres, noiseless (same kind: range or z)
    table_depth: np.ndarray    # float32 metres of the bare table/background (no objects)
    labels: np.ndarray         # uint8, 0 = background, k = k-th object
    grasps: list[Grasp]
    grasp_labels: list[int]    # object label of each grasp
    kinds: list[str]           # kind of object k at index k - 1
    depth_kind: str            # "range" (Euclidean distance) or "z" (z-depth)
    camera: Camera


_ATTEMPTS = 8


def generate_scene(config: SceneConfig, seed) -> Scene:
    """Render one scene with at least one grasp; ``seed``: anything ``numpy.random.default_rng`` takes.

    A draw whose objects offer no visible grasp (all hidden, or too wide for the gripper) is
    redrawn from the same generator, so the result still depends on the seed alone.
    """
    rng = np.random.default_rng(seed)
    # The backdrop options draw from their own stream: with them on, the camera, the objects and
    # their grasps are those of the same seed without them.
    seq = rng.bit_generator.seed_seq
    backdrop_seq = np.random.SeedSequence(seq.entropy, spawn_key=(*seq.spawn_key, _BACKDROP_STREAM),
                                          pool_size=seq.pool_size)
    backdrop_rng = np.random.default_rng(backdrop_seq)
    for _ in range(_ATTEMPTS):
        scene = _render_scene(rng, config, backdrop_rng)
        if scene.grasps:
            return scene
    return scene


@dataclass(frozen=True)
class _Backdrop:
    """The optional backgrounds of a scene, and the generator that draws them."""

    rng: np.random.Generator
    coloured_table: bool = False
    level_surround: bool = False


def _render_scene(rng: np.random.Generator, config: SceneConfig, backdrop_rng: np.random.Generator) -> Scene:
    """One draw, in the order it consumes ``rng``: camera, objects, background, shading, depth, grasps."""
    backdrop = _Backdrop(backdrop_rng, bool(backdrop_rng.random() < config.coloured_table_prob),
                         bool(backdrop_rng.random() < config.level_surround_prob))
    width, height = config.size
    camera = _sample_camera(rng, config.style, width, height)
    dirs = camera.ray_directions()
    footprint = float(np.linalg.norm(camera.centre - _target(camera))) / camera.fx  # metres per pixel at the objects
    tabletop = _build_tabletop(rng, config, camera, footprint)
    view = _trace_view(rng, camera, dirs, tabletop, backdrop)
    rgb, colour, highlight = _shade(rng, camera, dirs, tabletop, view, footprint, backdrop)
    depth = _sense_depth(rng, config, camera, view, colour, highlight)
    grasps, grasp_labels = _grasps(rng, config, camera, tabletop.grid, tabletop.heights, tabletop.parts, view.labels,
                                   depth.perfect, depth.table)
    return Scene(
        rgb=rgb,
        depth=(depth.sensor * depth.factor).astype(np.float32),
        depth_perfect=(depth.perfect * depth.factor).astype(np.float32),
        table_depth=(depth.table * depth.factor).astype(np.float32),
        labels=view.labels,
        grasps=grasps,
        grasp_labels=grasp_labels,
        kinds=[s.kind for s in tabletop.objects],
        depth_kind=depth.kind,
        camera=camera,
    )


@dataclass
class _Tabletop:
    """The placed objects as a height field over a patch of the table around the camera's target."""

    target: np.ndarray       # world point where the optical axis meets the table
    grid: Grid
    heights: np.ndarray      # metres above the table per cell
    owner: np.ndarray        # uint8 object label per cell, 0 = table
    albedo: np.ndarray       # float32 RGB per cell
    shine: list[float]       # specular strength per label (index 0: the table, none)
    parts: list[list[tuple[slice, slice, np.ndarray]]]  # per object: grasp windows and part masks
    objects: list[ObjectSpec]

    @property
    def top(self) -> float:
        """Just above the tallest object: rays are marched from there down."""
        return float(self.heights.max()) + 1e-3


@dataclass
class _View:
    """What each pixel of the image sees."""

    t: np.ndarray            # distance along the ray to the first surface
    t_background: np.ndarray
    surface: np.ndarray      # background surface ids (table 0, floor 1, board 2, level clutter 3)
    tex_uv: tuple[np.ndarray, np.ndarray]
    labels: np.ndarray       # uint8 object label per pixel, 0 = background
    box: tuple[slice, slice]  # the image box of the grid: objects and their shadows fall inside it
    points: np.ndarray       # world points seen inside the box
    grid_rows: np.ndarray    # their fractional grid cells, for cv2.remap
    grid_cols: np.ndarray

    @property
    def box_is_empty(self) -> bool:
        rows, cols = self.box
        return not (rows.stop > rows.start and cols.stop > cols.start)


@dataclass
class _Depths:
    """Depth along each ray before the range/z choice is applied (``factor``); NaN = no reading."""

    sensor: np.ndarray
    perfect: np.ndarray
    table: np.ndarray
    kind: str                # "range" or "z"
    factor: np.ndarray | float


def _build_tabletop(rng, config: SceneConfig, camera: Camera, footprint: float) -> _Tabletop:
    """Sample the objects and rasterise them on a height grid; objects that would touch are left out."""
    specs, poses = _place_objects(rng, config, size_scale=1.3 if config.style == "jacquard" else 1.0)
    half = max(max(abs(p[0]) + s.radius, abs(p[1]) + s.radius) for s, p in zip(specs, poses)) + 0.03
    res = float(np.clip(0.6 * footprint, 3e-4, 2e-3))
    size = int(math.ceil(2 * half / res)) + 1
    target = _target(camera)
    grid = Grid(target[0] - half, target[1] - half, res, size)
    heights = np.zeros((size, size), np.float32)
    owner = np.zeros((size, size), np.uint8)
    albedo = np.zeros((size, size, 3), np.float32)
    shine_of = [0.0]
    parts_of: list[list[tuple[slice, slice, np.ndarray]]] = []
    kept: list[ObjectSpec] = []
    for spec, (px, py, yaw) in zip(specs, poses):
        r_cells = int(math.ceil(spec.radius / res)) + 2
        ci, cj = grid.cell(target[0] + px, target[1] + py)
        i0, i1 = max(int(ci) - r_cells, 0), min(int(ci) + r_cells + 1, size)
        j0, j1 = max(int(cj) - r_cells, 0), min(int(cj) + r_cells + 1, size)
        jj, ii = np.meshgrid(np.arange(j0, j1), np.arange(i0, i1))
        wx, wy = grid.world(ii, jj)
        dx, dy = wx - (target[0] + px), wy - (target[1] + py)
        c, s = math.cos(yaw), math.sin(yaw)
        xl, yl = c * dx + s * dy, -s * dx + c * dy
        sample = spec.evaluate(xl, yl)
        occupied = sample.height > 0
        window = (slice(i0, i1), slice(j0, j1))
        if not occupied.any():
            continue
        if (cv2.dilate((heights[window] > 0).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0)[occupied].any():
            continue  # would touch an object already placed
        label = len(kept) + 1
        kept.append(spec)
        heights[window] = np.where(occupied, sample.height, heights[window])
        owner[window] = np.where(occupied, label, owner[window])
        colours = object_albedo(rng, xl, yl, spec.radius)
        albedo[window] = np.where(occupied[..., None], colours, albedo[window])
        shine_of.append(float(rng.uniform(0.0, 1.0) ** 2))
        # Grasp windows reach past the object so that the jaws' clearance can be checked.
        pad = int(math.ceil(0.025 / res))
        gi0, gi1, gj0, gj1 = max(i0 - pad, 0), min(i1 + pad, size), max(j0 - pad, 0), min(j1 + pad, size)
        big = (slice(gi0, gi1), slice(gj0, gj1))
        padded = []
        for part in sample.parts:
            m = np.zeros((gi1 - gi0, gj1 - gj0), bool)
            m[i0 - gi0:i1 - gi0, j0 - gj0:j1 - gj0] = part
            padded.append((big[0], big[1], m))
        parts_of.append(padded)
    return _Tabletop(target, grid, heights, owner, albedo, shine_of, parts_of, kept)


def _trace_view(rng, camera: Camera, dirs, tabletop: _Tabletop, backdrop: _Backdrop) -> _View:
    """Intersect every ray with the background surfaces and the objects' height field."""
    grid, heights, owner = tabletop.grid, tabletop.heights, tabletop.owner
    height, width = dirs.shape[:2]
    top = tabletop.top
    t_bg, surface, tex_uv = _background(rng, camera, dirs, tabletop.target, backdrop)
    t_obj = np.full(t_bg.shape, np.inf)
    cand = np.zeros((height, width), np.uint8)
    occ_i, occ_j = np.nonzero(heights > 0)
    if len(occ_i):
        # Rays are marched only where an object's convex hull projects (a subsample of its cells).
        step = max(1, len(occ_i) // 4000)
        wx, wy = grid.world(occ_i[::step], occ_j[::step])
        for label in range(1, len(tabletop.objects) + 1):
            sel = owner[occ_i[::step], occ_j[::step]] == label
            if sel.sum() < 3:
                continue
            h = heights[occ_i[::step], occ_j[::step]][sel]
            pts = np.concatenate([np.stack([wx[sel], wy[sel], np.zeros_like(h)], 1),
                                  np.stack([wx[sel], wy[sel], h], 1)])
            uv, _ = camera.project(pts)
            fill_convex(cand, uv)
        cand = cv2.dilate(cand, np.ones((5, 5), np.uint8))
        rows, cols = np.nonzero(cand)
        if len(rows):
            t_obj[rows, cols] = raymarch(camera, dirs[rows, cols], heights, grid, top)
    is_obj = t_obj < t_bg
    t = np.where(is_obj, t_obj, t_bg)
    # Objects and their shadows only appear inside the image box of the grid (up to the tallest
    # object): per-pixel object work is confined to it.
    size, res = grid.size, grid.res
    corners = np.array([[grid.x0, grid.y0, 0], [grid.x0 + size * res, grid.y0, 0], [grid.x0, grid.y0 + size * res, 0],
                        [grid.x0 + size * res, grid.y0 + size * res, 0]], float)
    corners = np.concatenate([corners, corners + [0, 0, top]])
    uv, _ = camera.project(corners)
    c0, r0 = np.clip(np.floor(uv.min(axis=0)).astype(int) - 2, 0, [width, height])
    c1, r1 = np.clip(np.ceil(uv.max(axis=0)).astype(int) + 3, 0, [width, height])
    box = (slice(r0, r1), slice(c0, c1))
    points = (camera.centre + t[box][..., None] * dirs[box]).astype(np.float32)
    gib, gjb = (np.asarray(v, np.float32) for v in grid.cell(points[..., 0], points[..., 1]))
    labels = np.zeros((height, width), np.uint8)
    if r1 > r0 and c1 > c0:
        labels[box] = np.where(is_obj[box], cv2.remap(owner, gjb, gib, cv2.INTER_NEAREST, borderValue=0), 0)
    return _View(t, t_bg, surface, tex_uv, labels, box, points, gib, gjb)


def _shade(rng, camera: Camera, dirs, tabletop: _Tabletop, view: _View, footprint: float, backdrop: _Backdrop):
    """Lambert shading with soft shadows and a specular highlight on the objects, through the camera:
    ``(rgb, albedo per pixel, highlight per pixel)``."""
    height, width = view.labels.shape
    box, gib, gjb = view.box, view.grid_rows, view.grid_cols
    light = _light_direction(rng).astype(np.float32)
    ambient, strength = np.float32(rng.uniform(0.25, 0.6)), np.float32(rng.uniform(0.4, 0.9))
    # Background surfaces are flat: their Lambert term is one number per surface.
    lambert = np.where(view.surface == 2, max(-light[1], 0.0), light[2]).astype(np.float32)
    colour = _background_albedo(rng, view.surface, view.tex_uv, camera, footprint, backdrop)
    spec = np.zeros((height, width), np.float32)
    shade_at = np.zeros((height, width), np.float32)
    shadow = _shadow_map(tabletop.heights, tabletop.grid.res, light)
    if not view.box_is_empty:
        shade_at[box] = cv2.remap(shadow, gjb, gib, cv2.INTER_LINEAR, borderValue=0.0)
        obj = view.labels[box] > 0
        if obj.any():
            normals = normals_from_points(view.points)
            lambert[box] = np.where(obj, np.clip(normals @ light, 0.0, 1.0), lambert[box])
            obj_colour = cv2.remap(tabletop.albedo, gjb, gib, cv2.INTER_LINEAR, borderValue=0)
            colour[box] = np.where(obj[..., None], obj_colour, colour[box])
            view_dir = -dirs[box] / np.linalg.norm(dirs[box], axis=-1, keepdims=True)
            half_vec = view_dir + light
            half_vec /= np.linalg.norm(half_vec, axis=-1, keepdims=True)
            shine = np.asarray(tabletop.shine, np.float32)[view.labels[box]]
            spec[box] = shine * np.clip(np.sum(normals * half_vec, axis=-1), 0, 1) ** np.float32(rng.uniform(10, 60))
    tint = (1 + rng.normal(0, 0.05, 3)).astype(np.float32)
    brightness = np.float32(rng.uniform(0.6, 1.05) / (ambient + (1 - ambient) * light[2]))
    irradiance = (ambient + (1 - ambient) * lambert * (1 - strength * shade_at)) * brightness
    radiance = colour * irradiance[..., None] * tint + (spec * np.float32(rng.uniform(0.3, 0.9) * brightness))[..., None]
    return camera_rgb(rng, radiance), colour, spec


def _sense_depth(rng, config: SceneConfig, camera: Camera, view: _View, colour, highlight) -> _Depths:
    """The noiseless depth, the table's and the sensor's (noise and holes from brightness and shine)."""
    t, t_bg = view.t, view.t_background
    z_perfect = np.where(t < _FAR, t, np.nan)
    luma = colour @ np.array([0.299, 0.587, 0.114], np.float32)
    sensor = "kinect" if config.style == "cornell" else "stereo"
    z_sensor = sensor_depth(rng, np.nan_to_num(z_perfect, nan=_FAR), luma, highlight, sensor)
    z_sensor[~np.isfinite(z_perfect)] = np.nan
    z_table = np.where(t_bg < _FAR, t_bg, np.nan)
    use_range = config.style == "cornell" and rng.random() < config.range_depth_prob
    factor = camera.range_factor() if use_range else 1.0
    return _Depths(z_sensor, z_perfect, z_table, "range" if use_range else "z", factor)


# ============================================================================ sampling helpers
def _sample_camera(rng, style, width, height) -> Camera:
    u = rng.uniform
    if style == "cornell":
        f = u(540.0, 620.0) * width / 640
        distance = u(0.7, 1.25)  # Cornell's samples: 1.0-1.1 m at the image centre
        # Cornell's camera looks obliquely (about 50 degrees, measured on the samples); keep a
        # share of near top-down views for other setups.
        tilt = math.radians(u(42, 60) if rng.random() < 0.7 else u(0, 42))
    else:
        f = u(1700.0, 2600.0) * width / 1024
        distance = u(1.3, 1.7)
        tilt = math.radians(u(2, 16))
    cx, cy = width / 2 + rng.normal(0, 8), height / 2 + rng.normal(0, 8)
    roll = math.radians(rng.normal(0, 4))
    return Camera.looking_at(np.zeros(3), distance, tilt, 0.0, roll, f, f, cx, cy, width, height)


def _target(camera: Camera) -> np.ndarray:
    """Where the optical axis meets the table."""
    axis = camera.rotation[:, 2]
    return camera.centre - camera.centre[2] / axis[2] * axis


def _place_objects(rng, config: SceneConfig, size_scale: float):
    single = config.objects_min <= 1 and rng.random() < config.single_object_prob
    n = 1 if single else int(rng.integers(max(config.objects_min, 2 if config.objects_max >= 2 else 1), config.objects_max + 1))
    spread = 0.03 if n == 1 else 0.05 + 0.025 * n
    specs, poses = [], []
    for _ in range(n):
        spec = sample_object(rng, size_scale=size_scale * rng.uniform(1.0, 1.6), large_box_prob=config.large_box_prob)
        r = spread * math.sqrt(rng.random())
        a = rng.uniform(0, 2 * math.pi)
        specs.append(spec)
        poses.append((r * math.cos(a), r * math.sin(a), rng.uniform(0, 2 * math.pi)))
    return specs, poses


def _background(rng, camera: Camera, dirs, target, backdrop: _Backdrop):
    """z-depth of the table, the floor beyond it and an optional back board; surface ids 0/1/2.

    With ``backdrop.level_surround`` the table is smaller (its edge in view) and what lies beyond
    it is level with it (surface id 3, clutter in colour): an edge in the colour alone, as where a
    board lies on a bench beside other things, where the usual floor puts a step in the depth.

    Also returns texture coordinates (metres, relative to the target): the table and the floor
    in their plane, the board in its own.
    """
    u = rng.uniform
    cx, cy, cz = (np.float32(v) for v in camera.centre)
    dx, dy, dz = dirs[..., 0], dirs[..., 1], dirs[..., 2]
    down = np.minimum(dz, np.float32(-1e-6))          # rays at or above the horizon meet no plane
    t_table = -cz / down
    px, py = cx - np.float32(target[0]) + t_table * dx, cy - np.float32(target[1]) + t_table * dy
    # Table: a rectangle around the target, turned a little; beyond its edges, the floor.
    rot = u(-0.3, 0.3)
    c, sn = np.float32(math.cos(rot)), np.float32(math.sin(rot))
    qx, qy = c * px + sn * py, c * py - sn * px
    left, right, near, far = u(0.3, 1.2), u(0.3, 1.2), u(0.25, 1.0), u(0.5, 2.0)
    drop = u(0.3, 0.8)
    if backdrop.level_surround:  # a smaller table, its edge in view, and beyond it a drop of 0-1 cm
        left, right, near, far = (v * backdrop.rng.uniform(0.3, 0.7) for v in (left, right, near, far))
        drop = backdrop.rng.uniform(0.0, 0.01)
    on_table = (qx > -left) & (qx < right) & (qy > -near) & (qy < far) & (dz < 0)
    t_floor = (np.float32(-drop) - cz) / down
    t = np.where(on_table, t_table, t_floor)
    surface = np.where(on_table, 0, 3 if backdrop.level_surround else 1).astype(np.uint8)
    if rng.random() < 0.35:  # a white board standing behind the table (Cornell has one)
        y_board = np.float32(target[1] + u(0.25, 0.9))
        with np.errstate(divide="ignore", invalid="ignore"):
            t_board = (y_board - cy) / dy
        zb = cz + t_board * dz
        hit = (dy > 1e-6) & (zb > -1.0) & (zb < u(0.2, 0.7)) & (t_board < t)
        surface[hit] = 2
        t = np.where(hit, t_board, t)
    t = np.where((dz < 0) | (surface == 2), t, np.float32(_FAR)).astype(np.float32)
    tex_u = cx - np.float32(target[0]) + t * dx
    tex_v = np.where(surface == 2, cz + t * dz, cy - np.float32(target[1]) + t * dy)
    return t, surface, (tex_u, tex_v)


def _background_albedo(rng, surface, tex_uv, camera: Camera, footprint, backdrop: _Backdrop):
    """Per-pixel colour of table, floor, board and level clutter."""
    h, w = surface.shape
    cell = max(2.5 * footprint, 1e-3)
    span = 2.4
    n = int(min(span / cell, 448))
    cell = span / n
    table, _ = table_texture(rng, n, cell)  # drawn even when replaced: the scene's own stream stays the same
    if backdrop.coloured_table:
        table, _ = table_texture(backdrop.rng, n, cell, COLOURED_TABLE)
    floor = floor_texture(rng, max(n // 4, 64), 4 * cell)
    mx32 = ((tex_uv[0] + np.float32(span / 2)) / np.float32(cell)).astype(np.float32)
    my32 = ((tex_uv[1] + np.float32(span / 2)) / np.float32(cell)).astype(np.float32)
    out = cv2.remap(table, mx32, my32, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT101)
    floor_img = cv2.remap(floor, mx32 / 4, my32 / 4, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT101)
    out = np.where((surface == 1)[..., None], floor_img, out)
    if (surface == 3).any():
        clutter = clutter_texture(backdrop.rng, max(n // 4, 64), 4 * cell)
        clutter_img = cv2.remap(clutter, mx32 / 4, my32 / 4, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REFLECT101)
        out = np.where((surface == 3)[..., None], clutter_img, out)
    if (surface == 2).any():
        board = np.clip(rng.uniform(0.8, 1.0) * (1 + 0.03 * value_noise(rng, (h, w), 40.0)), 0, 1)
        out = np.where((surface == 2)[..., None], board[..., None] * np.ones(3, np.float32), out)
    # Fine grain in image space, finer than the texture's texels.
    grain = 1 + np.float32(rng.uniform(0.0, 0.04)) * rng.standard_normal((h, w, 1), dtype=np.float32)
    return (out * grain).astype(np.float32)


def _light_direction(rng) -> np.ndarray:
    elevation = math.radians(rng.uniform(35, 88))
    azimuth = rng.uniform(0, 2 * math.pi)
    return np.array([math.cos(elevation) * math.cos(azimuth), math.cos(elevation) * math.sin(azimuth), math.sin(elevation)])


def _shadow_map(heights, res, light, factor: int = 3) -> np.ndarray:
    """Soft shadow (0 lit .. 1 shadowed) on the height field, cast by the light ``light``."""
    n = heights.shape[0] // factor * factor
    if n < factor:
        return np.zeros_like(heights)
    coarse = heights[:n, :n].reshape(n // factor, factor, n // factor, factor).max(axis=(1, 3))
    cres = res * factor
    horiz = math.hypot(light[0], light[1])
    if horiz < 1e-3 or coarse.max() <= 0:
        return np.zeros_like(heights)
    slope = light[2] / horiz                    # rise of the light ray per metre along the ground
    dj, di = light[0] / horiz, light[1] / horiz
    reach = coarse.max() / slope
    shadow = np.zeros_like(coarse)
    for s in np.arange(1.0, reach / cres + 1.0):
        m = np.float32([[1, 0, -dj * s], [0, 1, -di * s]])
        shifted = cv2.warpAffine(coarse, m, coarse.shape[::-1], flags=cv2.INTER_NEAREST, borderValue=0)
        shadow = np.maximum(shadow, (shifted - s * cres * slope > coarse + 1e-3).astype(np.float32))
    shadow = cv2.GaussianBlur(shadow, (0, 0), 1.0)
    full = cv2.resize(shadow, (n, n), interpolation=cv2.INTER_LINEAR)
    out = np.zeros_like(heights)
    out[:n, :n] = full
    return out


def _grasps(rng, config: SceneConfig, camera: Camera, grid: Grid, heights, parts_of, labels, z_perfect, z_table):
    spec = config.gripper
    width, height = config.size
    scale = width / 640
    max_px = spec.max_opening_px * scale
    extra_scale = rng.uniform(*spec.extra_scale)
    extra_m = rng.uniform(*spec.extra_m)
    grasps, owners = [], []
    for label, parts in enumerate(parts_of, start=1):
        # Dense labels, as many as fit apart (Cornell's real ones span the object): with only a
        # few, unlabelled good grasps teach the Q head that they are bad (measured: most top-1
        # misses on sparse scenes were sound grasps between or beside the labels).
        n_total = int(rng.integers(10, 25) if config.style == "cornell" else rng.integers(12, 36))
        per_part = max(1, math.ceil(n_total / len(parts)))
        for rows, cols, part in parts:
            jaw_px = rng.uniform(*spec.jaw_px) * scale
            ci, cj = (rows.start + rows.stop) / 2, (cols.start + cols.stop) / 2
            wx, wy = grid.world(ci, cj)
            _, zc = camera.project(np.array([[wx, wy, 0.0]]))
            px_m = zc[0] / camera.fx                      # metres per pixel at the object
            limit_m = min(spec.max_opening_m, max_px * px_m)
            max_chord = (limit_m - extra_m) / extra_scale
            if max_chord <= 0.003:
                continue
            found = antipodal_grasps(rng, part, heights[rows, cols], grid.res, spec, 0.5 * jaw_px * px_m, max_chord, per_part,
                                     n_samples=400)
            for g in found:
                if g.top < _MIN_GRASP_HEIGHT:
                    continue  # a blade lying flat: no room for the jaws under it
                p = np.stack([g.p1, g.p2]) + np.array([rows.start, cols.start])
                wx, wy = grid.world(p[:, 0], p[:, 1])
                uv, _ = camera.project(np.stack([wx, wy, np.full(2, g.top)], 1))
                centre = uv.mean(axis=0)
                u, v = int(round(centre[0])), int(round(centre[1]))
                if not (8 <= u < width - 8 and 8 <= v < height - 8) or labels[v, u] != label:
                    continue  # off the image, or hidden behind another object
                if not z_perfect[v, u] < z_table[v, u] - 0.002:
                    continue
                chord_px = float(np.linalg.norm(uv[1] - uv[0]))
                chord_m = float(np.linalg.norm(g.p2 - g.p1)) * grid.res
                opening = chord_px * (chord_m * extra_scale + extra_m) / chord_m
                if opening > max_px:
                    continue
                d = uv[1] - uv[0]
                grasps.append(Grasp(centre[0], centre[1], math.atan2(-d[1], d[0]), opening, jaw_px))
                owners.append(label)
    return grasps, owners
