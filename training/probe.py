"""What a trained network leans on: top-1 and top-5 accuracy with its input changed on purpose.

    python -m training.probe --weights models/cffgn-synthetic.pt --dataset cornell --root DIR

Each probe changes the input tensor (``grasp.inputs.make_input`` of the test view) in one way and
scores the decoded grasps with the rectangle metric, on the same images:

* ``as-is``: the input the network always gets;
* ``no-colour`` / ``no-depth``: that part set to 0 (the mean of every normalised channel);
* ``grey``: R, G and B replaced by their mean (colour without hue);
* ``depth-flattened``: the least-squares plane of the depth channel removed (what is left is
  height above the support, roughly); ``depth-ramp+``/``depth-ramp-``: a plane whose depth
  grows 0.3 m down the view, or shrinks, added on top of that;
* ``zoom-0.8`` / ``zoom-1.25``: the crop scaled about its centre (objects smaller / larger).

A network that generalises from its training images to these should lose little under the ramps
and the zooms; a large gain from ``depth-flattened`` says that the support plane's tilt (the
camera's view angle and distance), not the objects, is steering it. This is a diagnostic: the
service always feeds ``as-is``.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from training.checkpoint import load_checkpoint
from training.data.augment import compose, warp_sample
from training.data.torch_dataset import View, grasp_crop_affine
from training.evaluate import first_correct_rank
from training.predict import evaluate_items
from training.sources import CROP, open_source, test_dataset

RAMP_M = 0.3  # metres across the view: the order of a Cornell crop's own table ramp (about 0.4 m)


def _flattened(x: np.ndarray) -> np.ndarray:
    h, w = x.shape[1:]
    rows, cols = np.mgrid[:h, :w]
    design = np.stack([cols.ravel(), rows.ravel(), np.ones(h * w)], axis=1)
    coef, *_ = np.linalg.lstsq(design, x[0].ravel().astype(np.float64), rcond=None)
    out = x.copy()
    out[0] = (x[0].ravel() - design @ coef).reshape(h, w)
    return out


def _ramp(sign: float):
    def probe(x: np.ndarray) -> np.ndarray:
        out = _flattened(x)
        h = x.shape[1]
        out[0] += (sign * RAMP_M * (np.arange(h, dtype=np.float32) / (h - 1) - 0.5))[:, None]
        return out
    return probe


def _zeroed(channels: slice):
    def probe(x: np.ndarray) -> np.ndarray:
        out = x.copy()
        out[channels] = 0.0
        return out
    return probe


def _grey(x: np.ndarray) -> np.ndarray:
    out = x.copy()
    out[1:] = x[1:].mean(axis=0, keepdims=True)
    return out


TENSOR_PROBES = {
    "as-is": None,
    "no-colour": _zeroed(slice(1, 4)),
    "grey": _grey,
    "no-depth": _zeroed(slice(0, 1)),
    "depth-flattened": _flattened,
    "depth-ramp+": _ramp(1.0),
    "depth-ramp-": _ramp(-1.0),
}
ZOOMS = {"zoom-0.8": 0.8, "zoom-1.25": 1.25}


class _Zoomed:
    """The test views of ``data`` with the crop scaled by ``zoom`` about its centre (Cornell protocol)."""

    def __init__(self, data, zoom: float, size: int):
        self.data, self.size = data, size
        centre = (size - 1) / 2.0
        self.scale = np.array([[zoom, 0.0, centre * (1 - zoom)], [0.0, zoom, centre * (1 - zoom)]])

    def __len__(self) -> int:
        return len(self.data)

    def view(self, i: int) -> View:
        part = self.data.datasets[0]
        sample = part.dataset[part.source_index(i)]
        affine = compose(grasp_crop_affine(sample.grasps, sample.depth.shape, self.size), self.scale)
        rgb, depth, grasps = warp_sample(sample.rgb, sample.depth, sample.grasps, affine, (self.size, self.size))
        return View(rgb, depth, grasps, affine, sample.name, sample.object_id)


def _score(model, data, change=None) -> dict:
    items = evaluate_items(model, data, torch.device("cpu"), top_k=5, change_input=change)
    n = max(len(items), 1)
    return {"top1": sum(r["correct"] for r in items) / n,
            "top5": sum(first_correct_rank(r["grasps"], r["truth"]) is not None for r in items) / n,
            "n": len(items)}


def probe(weights: Path, dataset: str, root: Path) -> list[dict]:
    kind = "cornell" if dataset == "synthetic" else dataset
    model, config = load_checkpoint(weights)
    size = config.get("input_size", 224)
    source = open_source(kind, root)
    data = test_dataset(source, range(len(source)), kind, size=size)
    rows = [{"probe": name, **_score(model, data, change)} for name, change in TENSOR_PROBES.items()]
    if CROP[kind] == "grasps":  # zooming a resized whole image would only change its border
        rows += [{"probe": name, **_score(model, _Zoomed(data, zoom, size))} for name, zoom in ZOOMS.items()]
    return rows


def table(rows: list[dict]) -> str:
    lines = ["| probe | top-1 (%) | top-5 any (%) | n |", "|---|---|---|---|"]
    lines += [f"| {r['probe']} | {100 * r['top1']:.1f} | {100 * r['top5']:.1f} | {r['n']} |" for r in rows]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m training.probe", description=__doc__.split("\n\n")[0])
    parser.add_argument("--weights", required=True, type=Path, help="checkpoint (.pt)")
    parser.add_argument("--dataset", required=True, choices=("cornell", "jacquard", "synthetic"))
    parser.add_argument("--root", required=True, type=Path)
    parser.add_argument("--json", action="store_true", help="print the rows as JSON")
    args = parser.parse_args(argv)
    try:
        if not args.weights.is_file():
            raise ValueError(f"weights not found: {args.weights}")
        rows = probe(args.weights, args.dataset, args.root)
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(rows, indent=2) if args.json else table(rows), end="\n" if args.json else "")
    return 0


if __name__ == "__main__":
    sys.exit(main())
