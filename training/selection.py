"""Choose the best of several candidates scored on the same images, and how much that flatters it.

    python -m training.selection runs/a/report.json runs/b/report.json [...] [--metric top1|top5] [--json]

Each report (`python -m training.evaluate ... --report DIR` writes DIR/report.json, `--json`
prints the same) is one candidate: a checkpoint, a recipe or a decoding option, scored on the same
images with object ids (a z.txt in the data or `--objects FILE`). Printed: each candidate's
accuracy with its 95 % intervals and its paired difference from the first listed (the images it
fixes and breaks, a by-object bootstrap interval), the one chosen (the best; ties go to the first
listed), its in-sample accuracy, and a leave-one-object-out estimate of the accuracy of the
selection procedure itself: for each object, the best candidate on the other objects is chosen and scored on
that object's images; the held-out scores are pooled over all images. The chosen candidate's
in-sample accuracy minus that estimate is the optimism: how much choosing on these images
flatters the figure. Where candidates are within an image or two of each other, the
leave-one-object-out choice tends to be the one that loses the held-out object (their totals are
nearly equal, so the best on the rest is the worst on it), and the estimate is pessimistic; a
second estimate, the bootstrap optimism (objects resampled with replacement, the best chosen on
each resample, its accuracy there minus its accuracy on all images, averaged), is printed beside.
"""
from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from training.intervals import accuracy_summary, format_summary, paired_difference

METRICS = ("top1", "top5")
RESAMPLES = 2000


@dataclass(frozen=True)
class Candidate:
    label: str
    names: tuple[str, ...]
    objects: tuple[str, ...]
    correct: tuple[bool, ...]


def load_candidate(path: Path, metric: str) -> Candidate:
    """A report's per-image results under ``metric``, in the report's image order."""
    if not path.is_file():
        raise ValueError(f"report not found: {path}")
    try:
        report = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise ValueError(f"{path} is not JSON: {error}") from None
    images = report.get("images") if isinstance(report, dict) else None
    if not images:
        raise ValueError(f"{path} has no per-image results: write it with python -m training.evaluate --report")
    if not isinstance(images, list) or not all(isinstance(r, dict) for r in images):
        raise ValueError(f"{path}: 'images' must be a list of objects, one per image (name, object, top1, top5), "
                         "as python -m training.evaluate --report writes")
    lacking = sorted({key for r in images for key in ("name", "object", metric) if key not in r})
    if lacking:
        raise ValueError(f"{path}: per-image results lack {lacking}")
    names = [r["name"] for r in images]
    if len(set(names)) != len(names):
        raise ValueError(f"{path} scores some images twice")
    if any(r.get("object") is None for r in images):
        raise ValueError(f"{path} has no object ids: evaluate with --objects FILE (or a z.txt in the data)")
    return Candidate(str(path), tuple(names), tuple(str(r["object"]) for r in images),
                     tuple(bool(r[metric]) for r in images))


def aligned(candidates: list[Candidate]) -> list[Candidate]:
    """The candidates with their images in the first one's order; an error unless all scored the same images."""
    first = candidates[0]
    order = {name: i for i, name in enumerate(first.names)}
    out = [first]
    for c in candidates[1:]:
        if set(c.names) != set(first.names):
            raise ValueError(f"{c.label} and {first.label} scored different images "
                             f"({len(set(c.names) ^ set(first.names))} differ)")
        by_name = dict(zip(c.names, zip(c.objects, c.correct)))
        if any(by_name[n][0] != o for n, o in zip(first.names, first.objects)):
            raise ValueError(f"{c.label} and {first.label} give different object ids to the same images")
        ranked = sorted(c.names, key=order.__getitem__)
        out.append(Candidate(c.label, tuple(ranked), first.objects, tuple(by_name[n][1] for n in ranked)))
    return out


def best_on(candidates: list[Candidate], keep: list[bool]) -> int:
    """Index of the candidate with the most correct images among ``keep`` (ties: the first listed)."""
    scores = [sum(ok for ok, k in zip(c.correct, keep) if k) for c in candidates]
    return scores.index(max(scores))


def leave_one_object_out(candidates: list[Candidate]) -> tuple[list[bool], dict[str, int]]:
    """Per image: whether the candidate chosen without its object gets it right; and the choice per object."""
    objects = candidates[0].objects
    held_out = [False] * len(objects)
    choices: dict[str, int] = {}
    for obj in dict.fromkeys(objects):
        chosen = best_on(candidates, [o != obj for o in objects])
        choices[obj] = chosen
        for i, o in enumerate(objects):
            if o == obj:
                held_out[i] = candidates[chosen].correct[i]
    return held_out, choices


def bootstrap_optimism(candidates: list[Candidate], resamples: int = RESAMPLES, seed: int = 0) -> float:
    """Mean over object resamples of (the best candidate's accuracy on the resample minus on all images)."""
    objects = sorted(set(candidates[0].objects))
    column = {o: j for j, o in enumerate(objects)}
    correct = np.zeros((len(candidates), len(objects)))
    for i, c in enumerate(candidates):
        for ok, o in zip(c.correct, c.objects):
            correct[i, column[o]] += ok
    images = np.bincount([column[o] for o in candidates[0].objects], minlength=len(objects)).astype(np.float64)
    draws = np.random.default_rng(seed).multinomial(len(objects), np.full(len(objects), 1 / len(objects)),
                                                    size=resamples).astype(np.float64)
    resampled = (draws @ correct.T) / (draws @ images)[:, None]  # resamples x candidates
    chosen = resampled.argmax(axis=1)                             # ties: the first listed
    overall = correct.sum(axis=1) / images.sum()
    return float(np.mean(resampled[np.arange(resamples), chosen] - overall[chosen]))


def selection(candidates: list[Candidate]) -> dict:
    candidates = aligned(candidates)
    objects = candidates[0].objects
    if len(set(objects)) < 2:
        raise ValueError("leave-one-object-out needs images of at least 2 objects")
    everything = [True] * len(objects)
    chosen = best_on(candidates, everything)
    held_out, choices = leave_one_object_out(candidates)
    in_sample = accuracy_summary(candidates[chosen].correct, objects)
    estimate = accuracy_summary(held_out, objects)
    return {
        "images": len(objects),
        "objects": len(set(objects)),
        "candidates": [{"label": c.label, **accuracy_summary(c.correct, objects),
                        "vs_first": paired_difference(candidates[0].correct, c.correct, objects) if k else None}
                       for k, c in enumerate(candidates)],
        "chosen": candidates[chosen].label,
        "in_sample": in_sample,
        "leave_one_object_out": estimate,
        "chosen_per_held_out_object": {o: candidates[i].label for o, i in choices.items()},
        "optimism": in_sample["accuracy"] - estimate["accuracy"],
        "bootstrap_optimism": bootstrap_optimism(candidates),
    }


def text(result: dict, metric: str) -> str:
    lines = [f"{len(result['candidates'])} candidates on the same {result['images']} images of "
             f"{result['objects']} objects ({metric}, 95 % intervals):"]
    width = max(len(c["label"]) for c in result["candidates"])
    lines += [f"  {c['label']:<{width}}  {format_summary(c)}{_versus(c['vs_first'])}" for c in result["candidates"]]
    picks = Counter(result["chosen_per_held_out_object"].values())
    lines += [f"chosen: {result['chosen']}",
              f"  in-sample:                 {format_summary(result['in_sample'])}",
              f"  leave-one-object-out:      {format_summary(result['leave_one_object_out'])}",
              f"  optimism (in-sample minus leave-one-object-out): {100 * result['optimism']:+.1f} points",
              f"  bootstrap optimism (objects resampled): {100 * result['bootstrap_optimism']:+.1f} points",
              "  chosen with each object held out: " + ", ".join(f"{label} x{n}" for label, n in picks.most_common())]
    return "\n".join(lines) + "\n"


def _versus(paired: dict | None) -> str:
    if paired is None:
        return ""
    low, high = paired["bootstrap"]
    return (f"; vs the first {100 * paired['difference']:+.1f} points (fixes {paired['fixed']}, breaks "
            f"{paired['broken']}; by object {100 * low:+.1f} to {100 * high:+.1f})")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m training.selection", description=__doc__.split("\n\n")[0])
    parser.add_argument("reports", nargs="+", type=Path, metavar="REPORT.json",
                        help="one report.json of training.evaluate per candidate")
    parser.add_argument("--metric", choices=METRICS, default="top1", help="what to choose by (default top1)")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    args = parser.parse_args(argv)
    try:
        result = selection([load_candidate(p, args.metric) for p in args.reports])
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(json.dumps(result, indent=2) if args.json else text(result, args.metric), end="\n" if args.json else "")
    return 0


if __name__ == "__main__":
    sys.exit(main())
