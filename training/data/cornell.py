"""The Cornell grasping dataset as distributed (folders ``01`` .. ``10``), and Cornell-format folders.

Per image ``pcdXXXX`` in any sub-folder of the root:

* ``pcdXXXXr.png``: RGB 640 x 480;
* depth: ``pcdXXXXd.tiff`` (float32 metres) where present, else converted on the fly from the
  ``pcdXXXX.txt`` point cloud (slow: run ``python -m training.data.cornell cache --root DIR`` once);
* ``pcdXXXXcpos.txt``: positive rectangles, 4 lines of ``x y`` each, corner 0 -> 1 the opening axis.
  Rectangles with a NaN corner are skipped and counted (``skipped_rectangles``); images left with
  no valid rectangle are left out and listed (``images_without_grasps``).

Object ids come from a ``z.txt`` in the root or in a folder (lines ``image_number object_id ...``);
without one, ``object_ids`` are all None and object-wise folds fall back to contiguous blocks.

Depth from the point cloud: Cornell's PCD points are in millimetres in a frame whose x axis
looks forward (the first field is ~1900 for a far pixel, the third is the height), so the depth
of a pixel is the point's Euclidean distance from the camera, ``sqrt(x^2 + y^2 + z^2) / 1000``.
That is what the distributed ``pcdXXXXd.tiff`` hold (pcd0100: the three points published for
pixels 25547-25549 match its TIFF to float precision; see tests/test_datasets.py).
Pixels with no point are 0 (holes, inpainted by ``grasp.inputs.make_input``).
"""
from __future__ import annotations

import argparse
import re
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from grasp.imageio import read_depth, read_rgb, write_depth_tiff
from grasp.rectangle import Grasp
from training.data.base import Sample, check_index

CORNELL_SHAPE = (480, 640)  # rows, columns
PCD_UNIT_M = 0.001          # Cornell point clouds are in millimetres
_IMAGE_RE = re.compile(r"^pcd(\d+)r\.png$")


# ----------------------------------------------------------------------------- file readers
def read_cornell_rectangles(path) -> tuple[list[Grasp], int]:
    """Valid rectangles of a ``cpos``/``cneg`` file and how many NaN rectangles were skipped."""
    p = Path(path)
    corners: list[tuple[float, float]] = []
    for number, line in enumerate(p.read_text().splitlines(), 1):
        fields = line.split()
        if not fields:
            continue
        if len(fields) != 2:
            raise ValueError(f"{p}:{number}: expected 'x y', got {line.strip()!r}")
        try:
            corners.append((float(fields[0]), float(fields[1])))
        except ValueError:
            raise ValueError(f"{p}:{number}: not numbers: {line.strip()!r}") from None
    if len(corners) % 4:
        raise ValueError(f"{p}: {len(corners)} corner lines, not a multiple of 4")
    grasps, skipped = [], 0
    for i in range(0, len(corners), 4):
        g = Grasp.from_corners(corners[i:i + 4])
        if g.is_valid:
            grasps.append(g)
        else:
            skipped += 1
    return grasps, skipped


def pcd_to_depth(path, shape: tuple[int, int] = CORNELL_SHAPE, unit_m: float = PCD_UNIT_M) -> np.ndarray:
    """float32 depth in metres (Euclidean distance; 0 where no point) from an ASCII PCD v0.7 file."""
    p = Path(path)
    with p.open() as f:
        fields = ["x", "y", "z", "rgb", "index"]
        for line in f:
            tokens = line.split()
            if not tokens or tokens[0].startswith("#"):
                continue
            key = tokens[0].upper()
            if key == "FIELDS":
                fields = [t.lower() for t in tokens[1:]]
            elif key == "DATA":
                if len(tokens) < 2 or tokens[1].lower() != "ascii":
                    raise ValueError(f"{p}: only ASCII PCD files are supported, got {line.strip()!r}")
                break
        else:
            raise ValueError(f"{p}: no 'DATA ascii' line: not a PCD file")
        missing = [name for name in ("x", "y", "z", "index") if name not in fields]
        if missing:
            raise ValueError(f"{p}: PCD FIELDS lack {missing}")
        columns = [fields.index(name) for name in ("x", "y", "z", "index")]
        try:
            data = np.loadtxt(f, usecols=columns, ndmin=2)
        except ValueError as error:
            raise ValueError(f"{p}: unreadable point data ({error})") from None
    depth = np.zeros(shape, np.float32)
    if len(data) == 0:
        return depth
    index = data[:, 3].astype(np.int64)
    if index.min() < 0 or index.max() >= shape[0] * shape[1]:
        raise ValueError(f"{p}: pixel index out of range for a {shape[1]} x {shape[0]} image")
    distance = np.sqrt((data[:, :3] ** 2).sum(axis=1)) * unit_m
    depth.reshape(-1)[index] = distance
    return depth


def read_object_ids(root) -> dict[int, str] | None:
    """Image number -> object id from every ``z.txt`` in ``root`` or one folder below; None if none."""
    root = Path(root)
    files = sorted(set(root.glob("z.txt")) | set(root.glob("*/z.txt")))
    if not files:
        return None
    ids: dict[int, str] = {}
    for path in files:
        ids.update(read_object_file(path))
    return ids


def read_object_file(path) -> dict[int, str]:
    """Image number -> object id from one ``z.txt``-format file (``#`` lines are comments)."""
    path = Path(path)
    ids: dict[int, str] = {}
    for number, line in enumerate(path.read_text().splitlines(), 1):
        fields = line.split()
        if not fields or fields[0].startswith("#"):
            continue
        try:
            image = int(fields[0])
        except ValueError:
            raise ValueError(f"{path}:{number}: expected 'image_number object_id ...', got {line.strip()!r}") from None
        if len(fields) < 2:
            raise ValueError(f"{path}:{number}: no object id after the image number")
        ids[image] = fields[1]
    return ids


# ----------------------------------------------------------------------------- the dataset
@dataclass(frozen=True)
class CornellImage:
    number: int
    rgb: Path
    depth_tiff: Path
    point_cloud: Path
    grasps: tuple[Grasp, ...]

    @property
    def name(self) -> str:
        return self.rgb.name[: -len("r.png")]


def find_cornell_images(root) -> list[Path]:
    """``pcdXXXXr.png`` files under ``root`` (any depth), by image number."""
    found = [p for p in Path(root).rglob("pcd*r.png") if _IMAGE_RE.match(p.name)]
    return sorted(found, key=lambda p: int(_IMAGE_RE.match(p.name).group(1)))


class CornellDataset:
    """Cornell images under ``root`` (see the module docstring); implements ``GraspDataset``."""

    def __init__(self, root):
        self.root = Path(root)
        if not self.root.is_dir():
            raise ValueError(f"Cornell root is not a folder: {self.root}")
        rgb_paths = find_cornell_images(self.root)
        if not rgb_paths:
            raise ValueError(f"no Cornell images (pcdXXXXr.png) under {self.root}")
        ids = read_object_ids(self.root)
        self.skipped_rectangles = 0
        self.images_without_grasps: list[str] = []
        self._images: list[CornellImage] = []
        seen: dict[int, Path] = {}
        for rgb in rgb_paths:
            number = int(_IMAGE_RE.match(rgb.name).group(1))
            if number in seen:
                raise ValueError(f"image number {number} appears twice: {seen[number]} and {rgb}")
            seen[number] = rgb
            stem = rgb.with_name(rgb.name[: -len("r.png")])
            cpos = stem.with_name(stem.name + "cpos.txt")
            tiff, cloud = stem.with_name(stem.name + "d.tiff"), stem.with_name(stem.name + ".txt")
            if not cpos.is_file():
                raise ValueError(f"{rgb}: its rectangles {cpos.name} are missing")
            if not (tiff.is_file() or cloud.is_file()):
                raise ValueError(f"{rgb}: no depth ({tiff.name} or {cloud.name})")
            grasps, skipped = read_cornell_rectangles(cpos)
            self.skipped_rectangles += skipped
            if not grasps:
                self.images_without_grasps.append(stem.name)
                continue
            self._images.append(CornellImage(number, rgb, tiff, cloud, tuple(grasps)))
        if not self._images:
            raise ValueError(f"no Cornell image under {self.root} has a valid rectangle")
        self._ids = [None if ids is None else ids.get(im.number) for im in self._images]
        if ids is not None and any(i is None for i in self._ids):
            missing = [im.name for im, i in zip(self._images, self._ids) if i is None]
            raise ValueError(f"z.txt gives no object id for {len(missing)} images, e.g. {missing[:3]}")

    def __len__(self) -> int:
        return len(self._images)

    @property
    def names(self) -> list[str]:
        return [im.name for im in self._images]

    @property
    def object_ids(self) -> list[str | None]:
        return list(self._ids)

    @property
    def image_numbers(self) -> list[int]:
        return [im.number for im in self._images]

    def grasps(self, index: int) -> tuple[Grasp, ...]:
        """Ground truth of one image without reading its pixels."""
        return self._images[check_index(index, len(self))].grasps

    def read_depth(self, index: int) -> np.ndarray:
        im = self._images[check_index(index, len(self))]
        if im.depth_tiff.is_file():
            return read_depth(im.depth_tiff)
        return pcd_to_depth(im.point_cloud)

    def __getitem__(self, index: int) -> Sample:
        i = check_index(index, len(self))
        im = self._images[i]
        rgb = read_rgb(im.rgb)
        depth = self.read_depth(i)
        if depth.shape != rgb.shape[:2]:
            raise ValueError(f"{im.name}: depth is {depth.shape[1]}x{depth.shape[0]}, "
                             f"rgb {rgb.shape[1]}x{rgb.shape[0]}")
        return Sample(rgb, depth, im.grasps, im.name, self._ids[i])


# ----------------------------------------------------------------------------- depth cache
def cache_depth(root, overwrite: bool = False, progress: bool = True) -> tuple[int, int]:
    """Write ``pcdXXXXd.tiff`` from every ``pcdXXXX.txt`` under ``root``; returns (written, kept)."""
    from tqdm import tqdm

    clouds = sorted(p for p in Path(root).rglob("pcd*.txt") if re.match(r"^pcd\d+\.txt$", p.name))
    written = kept = 0
    for cloud in tqdm(clouds, desc="point clouds -> depth TIFF", unit="image", disable=not progress):
        tiff = cloud.with_name(cloud.stem + "d.tiff")
        if tiff.exists() and not overwrite:
            kept += 1
            continue
        write_depth_tiff(tiff, pcd_to_depth(cloud))
        written += 1
    return written, kept


def _summary(dataset: CornellDataset) -> str:
    ids = dataset.object_ids
    objects = "none (object-wise folds use contiguous blocks)" if ids[0] is None else str(len(set(ids)))
    n_grasps = sum(len(dataset.grasps(i)) for i in range(len(dataset)))
    return (f"{len(dataset)} images, {n_grasps} positive rectangles, "
            f"{dataset.skipped_rectangles} NaN rectangles skipped, "
            f"{len(dataset.images_without_grasps)} images without a valid rectangle, objects: {objects}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m training.data.cornell",
                                     description="Cornell dataset tools")
    commands = parser.add_subparsers(dest="command", required=True)
    cache = commands.add_parser("cache", help="convert pcdXXXX.txt point clouds to pcdXXXXd.tiff depth")
    cache.add_argument("--root", required=True, type=Path, help="folder holding 01 .. 10")
    cache.add_argument("--overwrite", action="store_true", help="rewrite existing TIFFs")
    info = commands.add_parser("info", help="count images, rectangles and objects")
    info.add_argument("--root", required=True, type=Path)
    args = parser.parse_args(argv)
    try:
        if not args.root.is_dir():
            raise ValueError(f"not a folder: {args.root}")
        if args.command == "cache":
            written, kept = cache_depth(args.root, overwrite=args.overwrite)
            print(f"wrote {written} depth TIFFs, kept {kept} existing")
        else:
            print(_summary(CornellDataset(args.root)))
    except (ValueError, OSError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
