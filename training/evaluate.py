"""Evaluate trained weights under the rectangle metric (SPEC.md) and write the paper-style report.

    python -m training.evaluate --weights runs/cornell-image --dataset cornell --root DIR --split image
    python -m training.evaluate --weights models/cffgn-synthetic.pt --dataset jacquard --root DIR --all

`--split image|object` takes a folder of per-fold runs (`python -m training.train --all-folds`
writes fold0 ... fold4, each with best.pt) and scores each fold's checkpoint on its own test
fold, never on images it trained on: mean and standard deviation over the folds. `--all` scores
one checkpoint on every image (for data the model never saw). Cornell images are cropped 224 x 224
around the ground truth (the field's protocol), Jacquard images are resized whole.

The report (`--report DIR`): report.md (a table like the paper's Table 1), report.json and
predictions.png (sample images with predicted and ground-truth rectangles and the Q, angle and
width maps).
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

from grasp.inputs import make_input
from grasp.maps import smooth
from training.checkpoint import load_checkpoint
from training.predict import evaluate_items, to_maps
from training.sources import fold_indices, open_source, test_dataset

DATASETS = ("cornell", "jacquard", "synthetic")


def count_parameters(model: torch.nn.Module) -> int:
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


@torch.no_grad()
def cpu_latency_ms(model: torch.nn.Module, size: int = 224, runs: int = 30) -> float:
    """Median batch-1 forward time in PyTorch eager on this CPU (the benchmark measures onnxruntime)."""
    model = model.eval().cpu()
    x = torch.zeros(1, 4, size, size)
    for _ in range(3):
        model(x)
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        model(x)
        times.append((time.perf_counter() - t) * 1000)
    return statistics.median(times)


def _fold_checkpoints(weights: Path) -> list[Path]:
    if weights.is_dir():
        found = sorted(weights.glob("fold*/best.pt"))
        if not found:
            raise ValueError(f"{weights} holds no fold*/best.pt: train with --all-folds first")
        return found
    return [weights]


def evaluate(weights: Path, dataset: str, root: Path, split: str | None, options: dict,
             figure_samples: int = 4) -> dict:
    kind = "cornell" if dataset == "synthetic" else dataset
    source = open_source(kind, root, options)
    folds, model = [], None
    samples = []
    for ckpt in _fold_checkpoints(weights) if split else [weights]:
        model, config = load_checkpoint(ckpt)
        if split:
            trained = config.get("training", {})
            if trained.get("split") != split:
                raise ValueError(f"{ckpt} was trained with split={trained.get('split')!r}, not {split!r}: "
                                 "its test fold would overlap its training images")
            indices = fold_indices(source, split, trained["folds"], trained["fold"], trained["seed"])
        else:
            indices = list(range(len(source)))
        data = test_dataset(source, indices, kind, size=config.get("input_size", 224))
        items = evaluate_items(model, data, torch.device("cpu"))
        accuracy = sum(r["correct"] for r in items) / max(len(items), 1)
        folds.append({"checkpoint": str(ckpt), "accuracy": accuracy, "n": len(items)})
        if not samples:
            samples = _figure_samples(model, data, items, figure_samples)
    accuracies = [f["accuracy"] for f in folds]
    return {
        "weights": str(weights),
        "arch": config["arch"],
        "dataset": dataset,
        "root": str(root),
        "split": split or "all",
        "accuracy": statistics.fmean(accuracies),
        "std": statistics.pstdev(accuracies) if len(accuracies) > 1 else 0.0,
        "n": sum(f["n"] for f in folds),
        "folds": folds,
        "params": count_parameters(model),
        "latency_ms_cpu_torch": round(cpu_latency_ms(model), 2),
        "trained_on": config.get("data"),
        "_samples": samples,
    }


def _figure_samples(model, data, items, count: int) -> list[dict]:
    """A few images, half correct and half wrong where possible, with their maps and rectangles."""
    wrong = [r for r in items if not r["correct"]]
    right = [r for r in items if r["correct"]]
    chosen = (right[: count - min(len(wrong), count // 2)] + wrong)[:count]
    out = []
    for r in chosen:
        view = data.view(r["index"])
        x = torch.from_numpy(make_input(view.rgb, view.depth))[None]
        q, angle, length = smooth(to_maps(model(x))[0])
        out.append({"rgb": view.rgb, "q": q, "angle": angle, "length": length,
                    "pred": r["grasp"], "truth": view.grasps, "correct": r["correct"]})
    return out


def write_report(result: dict, out_dir: Path) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    samples = result.pop("_samples")
    (out_dir / "report.json").write_text(json.dumps(result, indent=2))
    (out_dir / "report.md").write_text(markdown_table([result]))
    if samples:
        plot_predictions(samples, out_dir / "predictions.png")


def markdown_table(results: list[dict]) -> str:
    """Rows like the paper's Table 1: accuracy per split, parameters (M), detection speed (ms)."""
    lines = ["| Model | Data | Split | Accuracy (%) | n | Params (M) | CPU latency (ms) |",
             "|---|---|---|---|---|---|---|"]
    for r in results:
        acc = f"{100 * r['accuracy']:.1f}" + (f" ± {100 * r['std']:.1f}" if r["split"] != "all" else "")
        lines.append(f"| {r['arch']} | {r['dataset']} | {r['split']} | {acc} | {r['n']} | "
                     f"{r['params'] / 1e6:.3f} | {r['latency_ms_cpu_torch']:.1f} |")
    return "\n".join(lines) + "\n"


def plot_predictions(samples: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    fig, axes = plt.subplots(len(samples), 4, figsize=(12, 3 * len(samples)), squeeze=False)
    for row, s in zip(axes, samples):
        row[0].imshow(s["rgb"])
        for g in s["truth"]:
            row[0].add_patch(Polygon(g.corners(), fill=False, edgecolor="lime", linewidth=1))
        if s["pred"] is not None:
            row[0].add_patch(Polygon(s["pred"].corners(), fill=False, edgecolor="red", linewidth=2))
        row[0].set_title("correct" if s["correct"] else "wrong", color="green" if s["correct"] else "red")
        for ax, key, cmap, lim in ((row[1], "q", "jet", (0, 1)), (row[2], "angle", "hsv", (-np.pi / 2, np.pi / 2)),
                                   (row[3], "length", "jet", (0, None))):
            im = ax.imshow(s[key], cmap=cmap, vmin=lim[0], vmax=lim[1])
            ax.set_title({"q": "Q", "angle": "angle (rad)", "length": "opening (px)"}[key])
            fig.colorbar(im, ax=ax, fraction=0.046)
        for ax in row:
            ax.axis("off")
    fig.suptitle("red: predicted top-1, green: ground truth")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m training.evaluate", description=__doc__.split("\n\n")[0])
    parser.add_argument("--weights", required=True, type=Path, help="checkpoint (.pt) or a folder of fold runs")
    parser.add_argument("--dataset", required=True, choices=DATASETS)
    parser.add_argument("--root", required=True, type=Path)
    how = parser.add_mutually_exclusive_group(required=True)
    how.add_argument("--split", choices=("image", "object"), help="per-fold test sets, mean ± std")
    how.add_argument("--all", action="store_true", help="every image (data the model never saw)")
    parser.add_argument("--depth", choices=("perfect", "stereo"), default="perfect", help="Jacquard depth")
    parser.add_argument("--report", type=Path, help="write report.md, report.json, predictions.png here")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    args = parser.parse_args(argv)
    options = {"depth": args.depth} if args.dataset == "jacquard" else {}
    try:
        if not args.weights.exists():
            raise ValueError(f"weights not found: {args.weights}")
        if not args.root.is_dir():
            raise ValueError(f"dataset root is not a folder: {args.root}")
        result = evaluate(args.weights, args.dataset, args.root, args.split, options)
    except (ValueError, FileNotFoundError, KeyError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.report:
        write_report(result, args.report)
    else:
        result.pop("_samples")
    print(json.dumps(result, indent=2) if args.json else markdown_table([result]), end="\n" if args.json else "")
    return 0


if __name__ == "__main__":
    sys.exit(main())
