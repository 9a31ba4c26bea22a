"""Many scenes at once, in parallel, each deterministic by (seed, index) whatever the worker count."""
from __future__ import annotations

import multiprocessing
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np

from grasp.imageio import write_rgb
from training.synthetic.scene import GRIPPERS, Scene, SceneConfig, generate_scene
from training.synthetic.writer import (contact_sheet, contact_tile, cornell_z_line, jacquard_name,
                                       write_cornell, write_jacquard)

FORMATS = ("cornell", "jacquard")
SHEET_SCENES = 8


def scene_seed(seed: int, index: int) -> np.random.SeedSequence:
    """The seed of scene ``index``: independent streams for every (seed, index) pair."""
    return np.random.SeedSequence([int(seed), int(index)])


@dataclass(frozen=True)
class _Job:
    out: str
    seed: int
    fmt: str
    config: SceneConfig
    sheet_scenes: int


def _make_one(job: _Job, index: int) -> tuple[int, str, int, np.ndarray | None]:
    scene: Scene = generate_scene(job.config, scene_seed(job.seed, index))
    if job.fmt == "cornell":
        write_cornell(job.out, index, scene)
        line = cornell_z_line(index, scene)
    else:
        write_jacquard(job.out, jacquard_name(job.seed, index), scene)
        line = ""
    tile = contact_tile(scene) if index < job.sheet_scenes else None
    return index, line, len(scene.grasps), tile


def _worker(args):
    return _make_one(*args)


def generate_dataset(out, n: int, seed: int = 0, fmt: str = "cornell", objects_min: int = 1, objects_max: int = 4,
                     workers: int = 1, contact_sheet_path=None,
                     progress: Callable[[int], None] | None = None, end_margin: float = 0.0,
                     coloured_tables: float = 0.0, level_surround: float = 0.0, large_boxes: float = 0.0) -> dict:
    """Write ``n`` scenes under ``out``; returns a summary (scenes, grasps, path of the sheet)."""
    if fmt not in FORMATS:
        raise ValueError(f"format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    if n < 1:
        raise ValueError(f"--n must be at least 1, got {n}")
    if workers < 1:
        raise ValueError(f"--workers must be at least 1, got {workers}")
    if not 0.0 <= end_margin < 0.5:
        raise ValueError(f"--end-margin must be in [0, 0.5), got {end_margin}")
    config = SceneConfig(style=fmt, objects_min=objects_min, objects_max=objects_max,
                         gripper=replace(GRIPPERS[fmt], end_margin=end_margin),
                         coloured_table_prob=coloured_tables, level_surround_prob=level_surround,
                         large_box_prob=large_boxes)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    job = _Job(str(out), seed, fmt, config, SHEET_SCENES if contact_sheet_path else 0)
    lines: dict[int, str] = {}
    tiles: dict[int, np.ndarray] = {}
    total_grasps = 0
    tasks = ((job, i) for i in range(n))
    if workers == 1:
        results = map(_worker, tasks)
        pool = None
    else:
        pool = multiprocessing.get_context("spawn").Pool(workers)
        results = pool.imap_unordered(_worker, tasks, chunksize=4)
    try:
        for index, line, count, tile in results:
            lines[index] = line
            total_grasps += count
            if tile is not None:
                tiles[index] = tile
            if progress:
                progress(1)
    finally:
        if pool is not None:
            pool.close()
            pool.join()
    if fmt == "cornell":
        (out / "z.txt").write_text("".join(lines[i] for i in range(n)))
    sheet = None
    if contact_sheet_path:
        sheet = Path(contact_sheet_path)
        write_rgb(sheet, contact_sheet([tiles[i] for i in sorted(tiles)]))
    return {"scenes": n, "grasps": total_grasps, "contact_sheet": str(sheet) if sheet else None}
