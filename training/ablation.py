"""The ablation of the paper's Tables 3 and 4: every variant trained and scored under one budget.

    python -m training.ablation --config training/configs/cornell.toml --epochs 30 --split image \
        --root /data/cornell --out runs/ablation [--folds 0,1,2,3,4] [--variants baseline,cffgn]

Each variant is trained per test fold (same seed, data order and recipe; only `arch` changes) and
scored on that fold with training.evaluate. Writes OUT/ablation.md and OUT/ablation.json.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from training.config import load_config
from training.evaluate import evaluate
from training.model import ARCHITECTURES
from training.train import init_runtime, train

# Tables 3 and 4: the Baseline, each module alone and in combination, then CFFGN (the references excluded).
VARIANTS = tuple(a for a in ARCHITECTURES if a.startswith("baseline")) + ("cffgn",)


def run_ablation(config: Path | None, out: Path, epochs: int, split: str, folds: list[int],
                 variants: list[str], overrides: list[str]) -> list[dict]:
    rt = init_runtime()
    rows = []
    for arch in variants:
        for fold in folds:
            cfg = load_config(config, overrides + [f"arch={arch}", f"epochs={epochs}", f"split={split}",
                                                   f"fold={fold}", f"out_dir={out / arch / f'fold{fold}'}"])
            print(f"== {arch} fold {fold}", file=sys.stderr, flush=True)
            train(cfg, rt)
        source = cfg.data[0]
        result = evaluate(out / arch, source.kind, Path(source.root), split, source.options, figure_samples=0)
        result.pop("_samples")
        rows.append(result)
    return rows


def ablation_table(rows: list[dict], epochs: int) -> str:
    base = next((r["accuracy"] for r in rows if r["arch"] == "baseline"), None)
    lines = [f"Ablation under one budget ({epochs} epochs, split {rows[0]['split']}, "
             f"{len(rows[0]['folds'])} fold(s)); latency: PyTorch eager, batch 1, 224 x 224, this CPU.", "",
             "| Architecture | Accuracy (%) | vs baseline | Params | CPU latency (ms) |", "|---|---|---|---|---|"]
    for r in rows:
        delta = "" if base is None or r["arch"] == "baseline" else f"{100 * (r['accuracy'] - base):+.2f}"
        lines.append(f"| {r['arch']} | {100 * r['accuracy']:.2f} ± {100 * r['std']:.2f} | {delta} | "
                     f"{r['params']:,} | {r['latency_ms_cpu_torch']:.1f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m training.ablation", description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", type=Path, default=Path("training/configs/cornell.toml"))
    parser.add_argument("--root", help="dataset root (overrides data.0.root)")
    parser.add_argument("--out", type=Path, default=Path("runs/ablation"))
    parser.add_argument("--epochs", type=int, default=30)
    parser.add_argument("--split", choices=("image", "object"), default="image")
    parser.add_argument("--folds", default="0", help="comma-separated test folds, e.g. 0,1,2,3,4")
    parser.add_argument("--variants", default=",".join(VARIANTS))
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = parser.parse_args(argv)
    try:
        variants = [v.strip() for v in args.variants.split(",") if v.strip()]
        unknown = sorted(set(variants) - set(VARIANTS))
        if unknown:
            raise ValueError(f"unknown variants {unknown}; known: {', '.join(VARIANTS)}")
        folds = [int(f) for f in args.folds.split(",")]
        overrides = args.set + ([f"data.0.root={args.root}"] if args.root else [])
        rows = run_ablation(args.config, args.out, args.epochs, args.split, folds, variants, overrides)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    table = ablation_table(rows, args.epochs)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "ablation.md").write_text(table)
    (args.out / "ablation.json").write_text(json.dumps(rows, indent=2))
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
