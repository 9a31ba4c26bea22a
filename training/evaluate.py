"""Evaluate trained weights under the rectangle metric (docs/conventions.md) and write the paper-style report.

    python -m training.evaluate --weights runs/cornell-image --dataset cornell --root DIR --split image
    python -m training.evaluate --weights models/cffgn-synthetic.pt --dataset jacquard --root DIR --all

`--split image|object` takes a folder of per-fold runs (`python -m training.train --all-folds`
writes fold0 ... fold4, each with best.pt) and scores each fold's checkpoint on its own test
fold, never on images it trained on: mean and standard deviation over the folds. `--all` scores
one checkpoint on every image (for data the model never saw). Cornell images are cropped 224 x 224
around the ground truth (the field's protocol), Jacquard images are resized whole.

Every accuracy comes with a 95 % interval (training/intervals.py): Wilson, and where object ids
are known (a z.txt in the data, or `--objects FILE` in the same format) a cluster bootstrap by
object, since views of one object are not independent. Beside top-1: top-k "any correct" for
k = 1..5 (a correct grasp among the first k decoded peaks), accuracy per object, the opening
calibration (median predicted / labelled opening at the top-1, against the nearest label) and a
result per image (name, object, top-1 and top-5 correct, the kind of miss), which
`python -m training.selection` reads.

The report (`--report DIR`): report.md (a table like the paper's Table 1, top-k, per object),
report.json and predictions.png (sample images with predicted and ground-truth rectangles and the
Q, angle and width maps). `--misses DIR`: misses.png (a contact sheet of the misses), misses.json
and misses.md (each miss: far from every label or an angle miss, its best IoU, angle and opening
ratio; counts and shares per kind). See docs/evaluation.md.
"""
from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from grasp.timing import median_ms
from grasp.constants import IOU_THRESHOLD
from grasp.inputs import make_input
from grasp.maps import smooth
from grasp.metric import angle_difference, grasp_success, iou
from grasp.rectangle import Grasp
from grasp.rotations import ROTATION_CHOICES
from training.checkpoint import load_checkpoint
from training.data.cornell import read_object_file
from training.data.splits import make_split
from training.intervals import accuracy_summary, format_summary
from training.model import count_parameters
from training.predict import evaluate_items, to_maps
from training.sources import open_source, test_dataset

DATASETS = ("cornell", "jacquard", "synthetic")
TOP_K = 5  # decoded peaks scored per image (top-k "any correct", k = 1..TOP_K)
MISS_KINDS = ("far", "angle", "no grasp")


@torch.no_grad()
def cpu_latency_ms(model: torch.nn.Module, size: int = 224, runs: int = 30) -> float:
    """Median batch-1 forward time in PyTorch eager on this CPU (the benchmark measures onnxruntime)."""
    model = model.eval().cpu()
    x = torch.zeros(1, 4, size, size)
    return median_ms(lambda: model(x), runs)


def _fold_checkpoints(weights: Path) -> list[Path]:
    if weights.is_dir():
        found = sorted(weights.glob("fold*/best.pt"))
        if not found:
            raise ValueError(f"{weights} holds no fold*/best.pt: train with --all-folds first")
        return found
    return [weights]


def object_ids_for(source, objects: Path | None) -> list[str | None]:
    """Object id per source image: from ``objects`` (z.txt format) where given, else the data's own."""
    if objects is None:
        return list(source.object_ids)
    if not hasattr(source, "image_numbers"):
        raise ValueError("--objects needs Cornell-format data (its lines are image numbers)")
    if not objects.is_file():
        raise ValueError(f"objects file not found: {objects}")
    mapping = read_object_file(objects)
    missing = [name for name, number in zip(source.names, source.image_numbers) if number not in mapping]
    if missing:
        raise ValueError(f"{objects} gives no object for {len(missing)} images, e.g. {missing[:3]}")
    return [mapping[number] for number in source.image_numbers]


def evaluate(weights: Path, dataset: str, root: Path, split: str | None, options: dict,
             figure_samples: int = 4, objects: Path | None = None, miss_views: bool = False,
             rotations: int = 1) -> dict:
    kind = "cornell" if dataset == "synthetic" else dataset
    source = open_source(kind, root, options)
    ids = object_ids_for(source, objects)
    folds, images, model = [], [], None
    samples, views = [], {}
    blocks = False  # object-wise folds that had no object ids to go by
    for fold, ckpt in enumerate(_fold_checkpoints(weights) if split else [weights]):
        model, config = load_checkpoint(ckpt)
        if split:
            trained = config.get("training", {})
            if trained.get("split") != split:
                raise ValueError(f"{ckpt} was trained with split={trained.get('split')!r}, not {split!r}: "
                                 "its test fold would overlap its training images")
            # The call training made: its test fold is exactly the held-out images.
            held_out = make_split(source, split, trained["fold"], trained["folds"], trained["seed"])
            indices, blocks = list(held_out.test), blocks or held_out.object_blocks
        else:
            indices = list(range(len(source)))
        data = test_dataset(source, indices, kind, size=config.get("input_size", 224))
        items = evaluate_items(model, data, torch.device("cpu"), top_k=TOP_K, rotations=rotations)
        records = [image_record(item, source.names[indices[item["index"]]], ids[indices[item["index"]]], fold)
                   for item in items]
        images += records
        accuracy = sum(r["correct"] for r in items) / max(len(items), 1)
        folds.append({"checkpoint": str(ckpt), "accuracy": accuracy, "n": len(items)})
        if not samples:
            samples = _figure_samples(model, data, items, figure_samples)
        if miss_views:
            views.update({(fold, r["name"]): (data.view(item["index"]).rgb, item["truth"], item["grasps"])
                          for item, r in zip(items, records) if not r["top1"]})
    accuracies = [f["accuracy"] for f in folds]
    return {
        "weights": str(weights),
        "arch": config["arch"],
        "dataset": dataset,
        "root": str(root),
        # Blocks of image numbers can hold one object on both sides: the figure must say so.
        "split": (split or "all") + (" (no object ids: folds are blocks of image numbers)" if blocks else ""),
        "rotations": rotations,
        "accuracy": statistics.fmean(accuracies),
        "std": statistics.pstdev(accuracies) if len(accuracies) > 1 else 0.0,
        "n": sum(f["n"] for f in folds),
        "folds": folds,
        "params": count_parameters(model),
        "latency_ms_cpu_torch": round(cpu_latency_ms(model), 2),
        "trained_on": config.get("data"),
        "objects_from": str(objects) if objects else ("the data" if ids and ids[0] is not None else None),
        **summarise(images),
        "images": images,
        "_samples": samples,
        **({"_miss_views": views} if miss_views else {}),
    }


def first_correct_rank(grasps: list[Grasp], truth) -> int | None:
    """1-based rank of the first decoded grasp that the metric accepts, None if none does."""
    return next((k for k, g in enumerate(grasps, 1) if grasp_success(g, truth)), None)


def analyse_top1(pred: Grasp | None, truth) -> dict:
    """Where the top-1 grasp stands against the labels.

    kind: correct, far (IoU <= 0.25 with every label, whatever the angle), angle (overlaps a label
    but every overlapping one is 30 degrees or more off) or no grasp (no peak above the threshold);
    best IoU and the angle off the best-overlapping label; distance to and opening ratio against
    the nearest label (by centre), the one whose opening the gripper would have to match; and
    whether the same centre and angle with that label's opening and jaw size would be correct
    (a miss of size alone, which a better opening calibration would fix).
    """
    truth = [g for g in truth if g.is_valid]
    if pred is None or not truth:
        return {"kind": "no grasp", "best_iou": None, "angle_diff_deg": None, "distance_px": None,
                "opening_px": None, "label_opening_px": None, "opening_ratio": None, "correct_at_label_size": False}
    ious = [iou(pred, g) for g in truth]
    best = truth[int(np.argmax(ious))]
    nearest = min(truth, key=lambda g: math.hypot(g.x - pred.x, g.y - pred.y))
    if grasp_success(pred, truth):
        kind = "correct"
    else:
        kind = "angle" if max(ious) > IOU_THRESHOLD else "far"
    return {
        "kind": kind,
        "best_iou": round(max(ious), 4),
        "angle_diff_deg": round(math.degrees(angle_difference(pred, best)), 1),
        "distance_px": round(math.hypot(nearest.x - pred.x, nearest.y - pred.y), 1),
        "opening_px": round(pred.length, 1),
        "label_opening_px": round(nearest.length, 1),
        "opening_ratio": round(pred.length / nearest.length, 3) if nearest.length > 0 else None,
        "correct_at_label_size": grasp_success(replace(pred, length=nearest.length, width=nearest.width), truth),
    }


def image_record(item: dict, name: str, object_id: str | None, fold: int = 0) -> dict:
    rank = first_correct_rank(item["grasps"], item["truth"])
    return {"name": name, "object": object_id, "fold": fold, "top1": bool(item["correct"]),
            f"top{TOP_K}": rank is not None, "rank": rank, **analyse_top1(item["grasp"], item["truth"])}


def summarise(images: list[dict]) -> dict:
    """Top-1 and top-k with intervals, per object, the misses by kind and the opening calibration."""
    ids = [r["object"] for r in images]
    known = bool(images) and all(i is not None for i in ids)
    top_k = [{"k": k, **accuracy_summary([r["rank"] is not None and r["rank"] <= k for r in images], ids)}
             for k in range(1, TOP_K + 1)]
    per_object = None
    if known:
        # One object is one cluster: its own interval can only be Wilson's.
        per_object = [{"object": o, **accuracy_summary([r["top1"] for r in images if r["object"] == o])}
                      for o in dict.fromkeys(ids)]
    return {"top1": accuracy_summary([r["top1"] for r in images], ids), "top_k": top_k,
            "per_object": per_object, "misses": miss_summary(images), "opening": opening_calibration(images)}


def miss_summary(images: list[dict]) -> dict:
    misses = [r for r in images if not r["top1"]]
    kinds = {}
    for kind in MISS_KINDS:
        these = [r for r in misses if r["kind"] == kind]
        kinds[kind] = {"count": len(these), "share": len(these) / len(misses) if misses else 0.0,
                       "of_images": len(these) / len(images) if images else 0.0,
                       "median_best_iou": _median(r["best_iou"] for r in these),
                       "median_angle_diff_deg": _median(r["angle_diff_deg"] for r in these),
                       "median_opening_ratio": _median(r["opening_ratio"] for r in these),
                       "correct_at_label_size": sum(r["correct_at_label_size"] for r in these)}
    return {"count": len(misses), "kinds": kinds}


def opening_calibration(images: list[dict]) -> dict:
    """Predicted / labelled opening at the top-1 grasp (nearest label), over every image with a grasp."""
    ratios = [r["opening_ratio"] for r in images if r["opening_ratio"] is not None]
    quartiles = [float(q) for q in np.percentile(ratios, [25, 75])] if ratios else None
    return {"n": len(ratios), "median_ratio": _median(ratios), "quartiles": quartiles,
            "median_opening_px": _median(r["opening_px"] for r in images),
            "median_label_opening_px": _median(r["label_opening_px"] for r in images)}


def _median(values) -> float | None:
    values = [v for v in values if v is not None]
    return round(float(statistics.median(values)), 3) if values else None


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
    (out_dir / "report.md").write_text(text_report(result))
    if samples:
        plot_predictions(samples, out_dir / "predictions.png")


def markdown_table(results: list[dict]) -> str:
    """Rows like the paper's Table 1: accuracy per split with its 95 % intervals, parameters (M), speed (ms)."""
    lines = ["| Model | Data | Split | Accuracy (%) | 95 % CI, Wilson | 95 % CI, by object | n | Params (M) "
             "| CPU latency (ms) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        acc = f"{100 * r['accuracy']:.1f}" + (f" ± {100 * r['std']:.1f}" if r["split"] != "all" else "")
        top1 = r["top1"]
        lines.append(f"| {r['arch']} | {r['dataset']} | {r['split']} | {acc} | {_percent_range(top1['wilson'])} | "
                     f"{_percent_range(top1['bootstrap'])} | {r['n']} | "
                     f"{r['params'] / 1e6:.3f} | {r['latency_ms_cpu_torch']:.1f} |")
    return "\n".join(lines) + "\n"


def text_report(result: dict) -> str:
    """The Table-1 row, top-k "any correct" and accuracy per object, each with its intervals."""
    parts = [markdown_table([result]), _top_k_table(result["top_k"])]
    if result["per_object"]:
        parts.append(_per_object_table(result["per_object"]))
    return "\n".join(parts)


def _percent_range(interval) -> str:
    return "-" if interval is None else f"{100 * interval[0]:.1f}-{100 * interval[1]:.1f}"


def _top_k_table(top_k: list[dict]) -> str:
    lines = ["| top-k (a correct grasp among the first k) | accuracy (%) | 95 % CI, Wilson | 95 % CI, by object |",
             "|---|---|---|---|"]
    lines += [f"| {t['k']} | {100 * t['accuracy']:.1f} ({t['correct']}/{t['n']}) | {_percent_range(t['wilson'])} | "
              f"{_percent_range(t['bootstrap'])} |" for t in top_k]
    return "\n".join(lines) + "\n"


def _per_object_table(per_object: list[dict]) -> str:
    lines = ["| object | top-1 correct | accuracy (%) | 95 % CI, Wilson |", "|---|---|---|---|"]
    lines += [f"| {o['object']} | {o['correct']}/{o['n']} | {100 * o['accuracy']:.0f} | {_percent_range(o['wilson'])} |"
              for o in per_object]
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------- the misses report
def write_misses(result: dict, out_dir: Path) -> None:
    """misses.json, misses.md and the contact sheet misses.png of one evaluation."""
    out_dir.mkdir(parents=True, exist_ok=True)
    views = result.pop("_miss_views")
    misses = [r for r in result["images"] if not r["top1"]]
    keys = ("weights", "dataset", "root", "split", "n", "objects_from", "top1", "top_k", "misses", "opening",
            "per_object")
    (out_dir / "misses.json").write_text(json.dumps({**{k: result[k] for k in keys}, "images": misses}, indent=2))
    (out_dir / "misses.md").write_text(misses_markdown(result, misses))
    plot_misses([(r, *views[(r["fold"], r["name"])]) for r in misses], out_dir / "misses.png")


def misses_markdown(result: dict, misses: list[dict]) -> str:
    opening = result["opening"]
    lines = [f"# Misses of {result['weights']} on {result['dataset']} {result['root']} ({result['split']})", "",
             f"Top-1: {format_summary(result['top1'])}; {result['misses']['count']} misses.", "",
             "| kind | misses | share of misses | share of images | median best IoU | median angle off (deg) "
             "| median opening ratio | correct at the label's size |",
             "|---|---|---|---|---|---|---|---|"]
    for kind, k in result["misses"]["kinds"].items():
        lines.append(f"| {kind} | {k['count']} | {100 * k['share']:.0f} % | {100 * k['of_images']:.0f} % | "
                     f"{_or_dash(k['median_best_iou'])} | {_or_dash(k['median_angle_diff_deg'])} | "
                     f"{_or_dash(k['median_opening_ratio'])} | {k['correct_at_label_size']} |")
    lines += ["", "far: IoU <= 0.25 with every labelled rectangle, whatever the angle; angle: IoU > 0.25 with "
              "a label but 30 degrees or more off every such label; opening ratio: predicted opening / "
              "opening of the nearest label (by centre); correct at the label's size: the same centre and "
              "angle with the nearest label's opening and jaw size would pass.", "",
              f"Opening calibration over all {opening['n']} images with a grasp: median predicted / labelled "
              f"opening {_or_dash(opening['median_ratio'])} (quartiles {_or_dash(opening['quartiles'])}); "
              f"median predicted {_or_dash(opening['median_opening_px'])} px, nearest label "
              f"{_or_dash(opening['median_label_opening_px'])} px.", "", _top_k_table(result["top_k"])]
    if result["per_object"]:
        lines += [_per_object_table(result["per_object"])]
    lines += ["| image | object | kind | best IoU | angle off (deg) | distance (px) | opening (px) | label (px) "
              "| ratio | at label size | first correct of top-5 |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in misses:
        lines.append(f"| {r['name']} | {_or_dash(r['object'])} | {r['kind']} | {_or_dash(r['best_iou'])} | "
                     f"{_or_dash(r['angle_diff_deg'])} | {_or_dash(r['distance_px'])} | {_or_dash(r['opening_px'])} | "
                     f"{_or_dash(r['label_opening_px'])} | {_or_dash(r['opening_ratio'])} | "
                     f"{'correct' if r['correct_at_label_size'] else 'miss'} | {_or_dash(r['rank'])} |")
    return "\n".join(lines) + "\n"


def _or_dash(value) -> str:
    if value is None:
        return "-"
    if isinstance(value, list):
        return "-".join(f"{v:.2f}" for v in value)
    return f"{value:.2f}" if isinstance(value, float) else str(value)


def plot_misses(tiles: list[tuple], path: Path, columns: int = 5) -> None:
    """One tile per miss: the crop, labels green, the top-1 red, the other top-5 thin orange, a caption."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    columns = max(1, min(columns, len(tiles)))
    rows = max(1, math.ceil(len(tiles) / columns))
    fig, axes = plt.subplots(rows, columns, figsize=(2.8 * columns, 3.1 * rows), squeeze=False)
    for ax in axes.flat:
        ax.axis("off")
    if not tiles:
        axes[0, 0].text(0.5, 0.5, "no misses", ha="center", va="center")
    for ax, (record, rgb, truth, grasps) in zip(axes.flat, tiles):
        ax.imshow(rgb)
        for g in truth:
            ax.add_patch(Polygon(g.corners(), fill=False, edgecolor="lime", linewidth=0.8))
        for g in grasps[1:]:
            ax.add_patch(Polygon(g.corners(), fill=False, edgecolor="orange", linewidth=0.7))
        if grasps:
            ax.add_patch(Polygon(grasps[0].corners(), fill=False, edgecolor="red", linewidth=2))
        ax.set_title(_caption(record), fontsize=7)
    fig.suptitle("misses: labels green, top-1 red, the other top-5 orange", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _caption(r: dict) -> str:
    head = r["name"] + (f" ({r['object']})" if r["object"] else "") + f": {r['kind']}"
    if r["best_iou"] is None:
        return head
    return head + f"\nIoU {r['best_iou']:.2f}, {r['angle_diff_deg']:.0f} deg off, opening x{_or_dash(r['opening_ratio'])}"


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


def _make_output_folder(option: str, folder: Path) -> None:
    """Made before evaluating, so that a path that cannot be a folder fails now, not after the whole evaluation."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"{option} {folder}: cannot make this folder ({exc.strerror})") from None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m training.evaluate", description=__doc__.split("\n\n")[0])
    parser.add_argument("--weights", required=True, type=Path, help="checkpoint (.pt) or a folder of fold runs")
    parser.add_argument("--dataset", required=True, choices=DATASETS)
    parser.add_argument("--root", required=True, type=Path)
    how = parser.add_mutually_exclusive_group(required=True)
    how.add_argument("--split", choices=("image", "object"), help="per-fold test sets, mean ± std")
    how.add_argument("--all", action="store_true", help="every image (data the model never saw)")
    parser.add_argument("--depth", choices=("perfect", "stereo"), default="perfect", help="Jacquard depth")
    parser.add_argument("--objects", type=Path, metavar="FILE",
                        help="object id per image (z.txt format: image_number object_id) for the per-object "
                             "table and the by-object intervals; folds still come from the data")
    parser.add_argument("--report", type=Path, help="write report.md, report.json, predictions.png here")
    parser.add_argument("--misses", type=Path, metavar="DIR", help="write misses.png, misses.json, misses.md here")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    parser.add_argument("--rotations", type=int, choices=ROTATION_CHOICES, default=1,
                        help="average the maps over this many quarter turns of each view (the service's rotations)")
    args = parser.parse_args(argv)
    options = {"depth": args.depth} if args.dataset == "jacquard" else {}
    try:
        if not args.weights.exists():
            raise ValueError(f"weights not found: {args.weights}")
        if not args.root.is_dir():
            raise ValueError(f"dataset root is not a folder: {args.root}")
        for option, folder in (("--report", args.report), ("--misses", args.misses)):
            if folder is not None:
                _make_output_folder(option, folder)
        result = evaluate(args.weights, args.dataset, args.root, args.split, options, objects=args.objects,
                          miss_views=args.misses is not None, rotations=args.rotations)
    except (ValueError, FileNotFoundError, KeyError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.misses:
        write_misses(result, args.misses)
    if args.report:
        write_report(result, args.report)
    else:
        result.pop("_samples")
    print(json.dumps(result, indent=2) if args.json else text_report(result), end="\n" if args.json else "")
    return 0


if __name__ == "__main__":
    sys.exit(main())
