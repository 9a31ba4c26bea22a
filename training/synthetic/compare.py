"""Measure synthetic scenes against real samples: ``python -m training.synthetic.compare --real DIR``.

Prints one table of figures for real Cornell / Jacquard samples and for freshly generated scenes
of the same style (the numbers quoted in the README, "Synthetic scenes", come from here).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from grasp.imageio import read_depth, read_mask, read_rgb
from training.data.cornell import read_cornell_rectangles
from training.data.jacquard import read_jacquard_grasps
from training.synthetic.dataset import scene_seed
from training.synthetic.scene import SceneConfig, generate_scene


def depth_figures(depth: np.ndarray, table: np.ndarray | None = None) -> dict[str, float]:
    """Depth statistics of one image (holes = 0, negative or NaN).

    ``row_gradient_mm_px``: how fast depth grows towards the top of the image (the table's tilt);
    ``noise_mm``: residual of plane fits to 24 x 24 patches of bare table (median over patches);
    ``step_mm``: the smallest common step between depth values near the median (quantisation).
    """
    d = depth.astype(np.float64)
    valid = np.isfinite(d) & (d > 0)
    h, w = d.shape
    rows = (int(h * 0.4), int(h * 0.8))
    cols = slice(int(w * 0.3), int(w * 0.7))
    top, bottom = d[rows[0], cols], d[rows[1], cols]
    ok = (top > 0) & (bottom > 0) & np.isfinite(top) & np.isfinite(bottom)
    gradient = float(np.median(top[ok] - bottom[ok]) / (rows[1] - rows[0]) * 1000) if ok.any() else float("nan")
    residuals = []
    bare = valid if table is None else valid & table
    for r in range(int(h * 0.55), h - 24, 24):
        for c in range(0, w - 24, 24):
            if not bare[r:r + 24, c:c + 24].all():
                continue
            patch = d[r:r + 24, c:c + 24]
            yy, xx = np.mgrid[:24, :24]
            a = np.c_[xx.ravel(), yy.ravel(), np.ones(576)]
            coef, *_ = np.linalg.lstsq(a, patch.ravel(), rcond=None)
            res = patch.ravel() - a @ coef
            if np.abs(res).max() < 0.02:  # skip patches over an edge
                residuals.append(res.std())
    values = np.unique(np.round(d[valid], 6))
    near = values[np.abs(values - np.median(d[valid])) < 0.05]
    steps = np.diff(near)
    return {
        "median_m": float(np.median(d[valid])),
        "p1_m": float(np.percentile(d[valid], 1)),
        "p99_m": float(np.percentile(d[valid], 99)),
        "holes_pct": float(100 * (~valid).mean()),
        "row_gradient_mm_px": gradient,
        "noise_mm": float(np.median(residuals) * 1000) if residuals else float("nan"),
        "step_mm": float(np.median(steps) * 1000) if len(steps) else float("nan"),
    }


def grasp_figures(grasps) -> dict[str, float]:
    lengths = np.array([g.length for g in grasps])
    widths = np.array([g.width for g in grasps])
    return {"n": len(grasps), "opening_px": lengths, "jaw_px": widths}


def _summarise(rows: list[dict], grasp_rows: list[dict], rgb_means: list[float]) -> dict[str, str]:
    out = {}
    for key in rows[0]:
        values = np.array([r[key] for r in rows], float)
        values = values[np.isfinite(values)]
        out[key] = f"{np.median(values):.3g}" if len(values) else "-"
    openings = np.concatenate([g["opening_px"] for g in grasp_rows]) if grasp_rows else np.array([])
    jaws = np.concatenate([g["jaw_px"] for g in grasp_rows]) if grasp_rows else np.array([])
    q = lambda v: f"{np.percentile(v, 10):.0f}/{np.median(v):.0f}/{np.percentile(v, 90):.0f}" if len(v) else "-"  # noqa: E731
    out["opening_px p10/50/90"] = q(openings)
    out["jaw_px p10/50/90"] = q(jaws)
    out["grasps/image"] = f"{np.mean([g['n'] for g in grasp_rows]):.1f}" if grasp_rows else "-"
    out["rgb_mean"] = f"{np.mean(rgb_means):.0f}"
    return out


def real_cornell(root: Path):
    rows, grasps, rgb = [], [], []
    for tiff in sorted(root.rglob("pcd*d.tiff")):
        rows.append(depth_figures(read_depth(tiff)))
        found, _ = read_cornell_rectangles(tiff.with_name(tiff.name.replace("d.tiff", "cpos.txt")))
        grasps.append(grasp_figures(found))
        rgb.append(float(read_rgb(tiff.with_name(tiff.name.replace("d.tiff", "r.png"))).mean()))
    return rows, grasps, rgb


def real_jacquard(root: Path, kind: str):
    rows, grasps, rgb = [], [], []
    for tiff in sorted(root.rglob(f"*_{kind}_depth.tiff")):
        stem = tiff.name[: -len(f"_{kind}_depth.tiff")]
        mask = read_mask(tiff.with_name(stem + "_mask.png")) == 0
        rows.append(depth_figures(read_depth(tiff), table=mask))
        grasps.append(grasp_figures(read_jacquard_grasps(tiff.with_name(stem + "_grasps.txt"))))
        rgb.append(float(read_rgb(tiff.with_name(stem + "_RGB.png")).mean()))
    return rows, grasps, rgb


def synthetic(style: str, n: int, seed: int, kind: str = "sensor"):
    config = SceneConfig(style=style)
    rows, grasps, rgb = [], [], []
    for i in range(n):
        scene = generate_scene(config, scene_seed(seed, i))
        depth = scene.depth if kind == "sensor" else scene.depth_perfect
        rows.append(depth_figures(depth, table=scene.labels == 0))
        grasps.append(grasp_figures(scene.grasps))
        rgb.append(float(scene.rgb.mean()))
    return rows, grasps, rgb


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m training.synthetic.compare", description=__doc__.splitlines()[0])
    p.add_argument("--real", type=Path, required=True, help="folder with cornell/ and jacquard/ samples")
    p.add_argument("--n", type=int, default=40, help="synthetic scenes per style (default 40)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if not args.real.is_dir():
        p.error(f"--real {args.real} is not a folder")
    if args.n < 1:
        p.error("--n must be at least 1")
    table = {
        "real Cornell": _summarise(*real_cornell(args.real / "cornell")),
        "synthetic cornell": _summarise(*synthetic("cornell", args.n, args.seed)),
        "real Jacquard stereo": _summarise(*real_jacquard(args.real / "jacquard", "stereo")),
        "synthetic jacquard stereo": _summarise(*synthetic("jacquard", max(args.n // 4, 1), args.seed)),
        "real Jacquard perfect": _summarise(*real_jacquard(args.real / "jacquard", "perfect")),
    }
    keys = list(next(iter(table.values())).keys())
    print("| figure | " + " | ".join(table) + " |")
    print("|---|" + "---|" * len(table))
    for key in keys:
        print(f"| {key} | " + " | ".join(col.get(key, "-") for col in table.values()) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
