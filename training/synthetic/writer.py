"""Writing scenes in Cornell's and Jacquard's file layouts, and the contact sheet.

Cornell (``training/data/cornell.py`` reads it): image number ``k = 100 + index`` goes to folder
``{k // 100:02d}`` as ``pcd{k:04d}r.png`` (RGB 640 x 480), ``pcd{k:04d}d.tiff`` (float32 metres,
holes = 0, as the sensor gives none), ``pcd{k:04d}cpos.txt`` (4 lines ``x y`` per rectangle,
corner 0 -> 1 = opening axis) and an empty ``pcd{k:04d}cneg.txt``; ``z.txt`` in the root maps
``image_number object_id kinds`` (every scene is its own object: object-wise folds on synthetic
data equal image-wise ones).

Jacquard (``training/data/jacquard.py``): scene ``name`` goes to ``name/0_name_*``: ``RGB.png``
(1024 x 1024), ``perfect_depth.tiff``, ``stereo_depth.tiff`` (float32 metres, holes = -1.0 as in
the real files), ``mask.png`` (255 on objects), ``grasps.txt`` (``x;y;theta;opening;jaw``, theta in
degrees with ``angle = -theta``).
"""
from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from grasp.imageio import write_depth_tiff, write_rgb
from grasp.overlay import draw_grasps
from grasp.rectangle import Grasp
from training.synthetic.scene import Scene

CORNELL_FIRST_NUMBER = 100


def cornell_number(index: int) -> int:
    return CORNELL_FIRST_NUMBER + index


def cornell_paths(root, index: int) -> dict[str, Path]:
    number = cornell_number(index)
    folder = Path(root) / f"{number // 100:02d}"
    stem = f"pcd{number:04d}"
    return {kind: folder / f"{stem}{suffix}" for kind, suffix in
            (("rgb", "r.png"), ("depth", "d.tiff"), ("cpos", "cpos.txt"), ("cneg", "cneg.txt"))}


def write_cornell(root, index: int, scene: Scene) -> dict[str, Path]:
    """Write scene ``index`` into a Cornell-layout folder tree under ``root``; returns its paths."""
    paths = cornell_paths(root, index)
    paths["rgb"].parent.mkdir(parents=True, exist_ok=True)
    write_rgb(paths["rgb"], scene.rgb)
    write_depth_tiff(paths["depth"], np.nan_to_num(scene.depth, nan=0.0, posinf=0.0, neginf=0.0))
    paths["cpos"].write_text(cornell_rectangles(scene.grasps))
    paths["cneg"].write_text("")
    return paths


def cornell_rectangles(grasps: list[Grasp]) -> str:
    lines = []
    for g in grasps:
        lines.extend(f"{x:.2f} {y:.2f}" for x, y in g.corners())
    return "".join(line + "\n" for line in lines)


def cornell_z_line(index: int, scene: Scene) -> str:
    """The ``z.txt`` line of a scene: image number, object id, object kinds."""
    number = cornell_number(index)
    return f"{number} {number} {'+'.join(scene.kinds) or 'none'}\n"


def jacquard_name(seed: int, index: int) -> str:
    """Folder name of a scene: no underscore (Jacquard's file names split on it)."""
    return f"syn{seed}x{index:06d}"


def jacquard_paths(root, name: str) -> dict[str, Path]:
    folder = Path(root) / name
    return {kind: folder / f"0_{name}_{suffix}" for kind, suffix in
            (("rgb", "RGB.png"), ("perfect", "perfect_depth.tiff"), ("stereo", "stereo_depth.tiff"),
             ("mask", "mask.png"), ("grasps", "grasps.txt"))}


def write_jacquard(root, name: str, scene: Scene) -> dict[str, Path]:
    """Write one scene into a Jacquard-layout folder ``root/name``; returns its paths."""
    paths = jacquard_paths(root, name)
    paths["rgb"].parent.mkdir(parents=True, exist_ok=True)
    write_rgb(paths["rgb"], scene.rgb)
    write_depth_tiff(paths["perfect"], np.nan_to_num(scene.depth_perfect, nan=4.0))
    write_depth_tiff(paths["stereo"], np.nan_to_num(scene.depth, nan=-1.0, posinf=-1.0, neginf=-1.0))
    cv2.imwrite(str(paths["mask"]), np.where(scene.labels > 0, 255, 0).astype(np.uint8))
    paths["grasps"].write_text("".join(
        f"{g.x:.5f};{g.y:.5f};{-math.degrees(g.angle):.4f};{g.length:.3f};{g.width:.3f}\n" for g in scene.grasps))
    return paths


# ----------------------------------------------------------------------------- contact sheet
def depth_colour(depth: np.ndarray) -> np.ndarray:
    """Depth as a colour image (near = warm), holes black, stretched between its 2nd and 98th percentiles."""
    valid = np.isfinite(depth) & (depth > 0)
    out = np.zeros(depth.shape + (3,), np.uint8)
    if valid.any():
        lo, hi = np.percentile(depth[valid], [2, 98])
        grey = np.clip((hi - np.where(valid, depth, hi)) / max(hi - lo, 1e-6) * 255, 0, 255).astype(np.uint8)
        out = cv2.cvtColor(cv2.applyColorMap(grey, cv2.COLORMAP_TURBO), cv2.COLOR_BGR2RGB)
        out[~valid] = 0
    return out


def contact_tile(scene: Scene, height: int = 240) -> np.ndarray:
    """One scene: RGB, RGB with its grasps, and its sensor depth, side by side, ``height`` rows."""
    scale = height / scene.rgb.shape[0]
    size = (int(round(scene.rgb.shape[1] * scale)), height)
    small = cv2.resize(scene.rgb, size, interpolation=cv2.INTER_AREA)
    with_grasps = draw_grasps(small, [g.scaled(scale) for g in scene.grasps], ranked=False)
    depth = cv2.resize(depth_colour(scene.depth), size, interpolation=cv2.INTER_NEAREST)
    return np.concatenate([small, with_grasps, depth], axis=1)


def contact_sheet(tiles: list[np.ndarray], columns: int = 2, gap: int = 6) -> np.ndarray:
    """Tiles (equal height) on a white grid."""
    if not tiles:
        raise ValueError("contact sheet needs at least one scene")
    h = max(t.shape[0] for t in tiles)
    w = max(t.shape[1] for t in tiles)
    rows = math.ceil(len(tiles) / columns)
    sheet = np.full((rows * (h + gap) + gap, min(columns, len(tiles)) * (w + gap) + gap, 3), 255, np.uint8)
    for k, tile in enumerate(tiles):
        r, c = divmod(k, columns)
        y, x = gap + r * (h + gap), gap + c * (w + gap)
        sheet[y:y + tile.shape[0], x:x + tile.shape[1]] = tile
    return sheet
