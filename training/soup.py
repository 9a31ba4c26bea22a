"""`python -m training.soup --out STEM CKPT CKPT [...]`: one network whose weights are the mean of
several checkpoints fine-tuned from the same weights (a uniform model soup, Wortsman et al., 2022).

Fine-tunes of one starting point stay in one basin of the loss, so the mean of their weights is a
network of its own: the same architecture, size and speed as each member, not an ensemble (one
forward pass). BatchNorm's running means and variances are averaged like the weights. Members must
share the architecture and everything the config says about the input (sizes, normalisation,
width scale); the soup's config lists them with their weights' sha256. It keeps the members'
training split only where they all had the same one, so an evaluation with ``--split`` never
scores a soup on images one of its members trained on.

Networks trained apart from different initialisations need not share a basin, and their mean can
be a broken network. The tool warns where the members' configs name different starting weights
(``init_weights``) or none (a run from scratch), and averages them all the same: the caller may know
better (two stage-1 runs from scratch with the same seed, hence the same initialisation, average to
a working network: docs/experiments.md).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from training.checkpoint import checkpoint_paths, checkpoint_stem, load_checkpoint, save_checkpoint

# What must be equal for the members' weights to mean the same thing.
SHARED_KEYS = ("arch", "model", "width_scale", "input_size", "normalisation", "channels")
# What makes a training split: where all members agree on these the soup keeps its test fold.
SPLIT_KEYS = ("split", "folds", "fold", "seed", "val_fraction", "data")


def _weights_files(paths) -> set[Path]:
    """The .pt files the checkpoints at ``paths`` (stems, .pt or .json) stand for, resolved."""
    return {checkpoint_paths(p)[0].resolve() for p in paths}


def soup(paths: list[str | Path]) -> tuple[torch.nn.Module, dict]:
    """The uniform soup of the checkpoints at ``paths``: (model in eval mode, its config)."""
    if len(paths) < 2:
        raise ValueError(f"a soup needs at least two checkpoints, got {len(paths)}")
    if len(_weights_files(paths)) != len(paths):
        raise ValueError("a checkpoint is listed twice (it would weigh double)")
    members = [load_checkpoint(p) for p in paths]
    first_model, first_config = members[0]
    for path, (_, config) in zip(paths[1:], members[1:]):
        differs = [k for k in SHARED_KEYS if config.get(k) != first_config.get(k)]
        if differs:
            raise ValueError(f"{path} differs from {paths[0]} in {differs}: their weights cannot be averaged")
    states = [model.state_dict() for model, _ in members]
    mean = {name: (sum(s[name] for s in states) / len(states) if value.is_floating_point() else value)
            for name, value in states[0].items()}  # integer buffers (BatchNorm's batch count) from the first
    first_model.load_state_dict(mean)
    config = {k: first_config[k] for k in SHARED_KEYS if k in first_config}
    config["soup"] = {"method": "uniform mean of the weights",
                      "members": [{"path": str(p), "weights_sha256": c.get("weights_sha256")} for p, (_, c) in zip(paths, members)]}
    trainings = [c.get("training", {}) for _, c in members]
    starts = {t.get("init_weights") or "" for t in trainings}
    if len(starts) > 1 or "" in starts:
        config["soup"]["warning"] = ("the members do not all name the same starting weights (init_weights: "
                                     f"{sorted(s or 'none, from scratch' for s in starts)}): their mean may not be a working network")
    if all(all(t.get(k) == trainings[0].get(k) for k in SPLIT_KEYS) for t in trainings):
        config["training"] = {k: trainings[0].get(k) for k in SPLIT_KEYS}
        config["data"] = first_config.get("data")
    return first_model.eval(), config


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m training.soup", description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoints", nargs="+", help="checkpoints (.pt, .json or stem) fine-tuned from the same weights")
    parser.add_argument("--out", required=True, help="stem of the soup's checkpoint (writes STEM.pt and STEM.json)")
    args = parser.parse_args(argv)
    try:
        model, config = soup(args.checkpoints)
        target = checkpoint_paths(checkpoint_stem(args.out, config["arch"]))[0].resolve()
        if target in _weights_files(args.checkpoints):  # --out FOLDER writes FOLDER/<arch>.pt
            raise ValueError(f"--out {args.out} is one of the members: the soup would overwrite it")
        pt, _ = save_checkpoint(args.out, model, config)
    except (ValueError, FileNotFoundError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    if "warning" in config["soup"]:
        print(f"warning: {config['soup']['warning']}", file=sys.stderr)
    print(f"wrote {pt} (the mean of {len(args.checkpoints)} checkpoints)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
