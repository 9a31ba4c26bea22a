"""`python -m training.soup --out STEM CKPT CKPT [...]`: one network whose weights are the mean of
several checkpoints fine-tuned from the same weights (a uniform model soup, Wortsman et al., 2022).
`python -m training.soup --recipe FILE --out STEM` first trains the recipe's members that are not
trained yet (training/configs/synthetic-soup.toml: how the shipped model is made).

Fine-tunes of one starting point stay in one basin of the loss, so the mean of their weights is a
network of its own: the same architecture, size and speed as each member, not an ensemble (one
forward pass). BatchNorm's running means and variances are averaged like the weights. Members must
share the architecture and everything the config says about the input (sizes, normalisation,
width scale); the soup's config lists them with their weights' sha256, and their data where they
all trained on the same. It keeps the members' training split only where they all had the same
one, so an evaluation with ``--split`` never scores a soup on images one of its members trained on.

Networks trained apart from different initialisations need not share a basin, and their mean can
be a broken network. The tool warns where the members' configs name different starting weights
(``init_weights``) or none (a run from scratch), and averages them all the same: the caller may know
better (two stage-1 runs from scratch with the same seed, hence the same initialisation, average to
a working network: docs/experiments.md).
"""
from __future__ import annotations

import argparse
import json
import sys
import tomllib
from pathlib import Path

import torch

from training.checkpoint import (checkpoint_paths, checkpoint_stem, load_checkpoint, read_checkpoint_config,
                                 save_checkpoint)
from training.model import PARAMETER_FREE_OPTIONS, ModelConfig, build_model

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
    if all(c.get("data") == first_config.get("data") for _, c in members):  # what it learned from
        config["data"] = first_config.get("data")
    if all(all(t.get(k) == trainings[0].get(k) for k in SPLIT_KEYS) for t in trainings):
        config["training"] = {k: trainings[0].get(k) for k in SPLIT_KEYS}
    return first_model.eval(), config


def with_options(model: torch.nn.Module, config: dict, options: dict) -> tuple[torch.nn.Module, dict]:
    """``model``'s weights in a network built with the parameter-free ``options`` too."""
    if not options:
        return model, config
    config = {**config, "model": {**config.get("model", {}), **options}}
    rebuilt = build_model(config["arch"], **config["model"])
    rebuilt.load_state_dict(model.state_dict())
    return rebuilt.eval(), config


def read_recipe(path: str | Path) -> dict:
    """A soup recipe (TOML): ``base`` (a training config), ``runs`` (member NAME trains into RUNS/NAME),
    ``epoch`` (the checkpoint each member gives), ``set`` (overrides for every member) and one
    ``[[member]]`` table per member with its ``name``, its own ``set`` and optionally its own ``epoch``;
    optionally ``model``, parameter-free model options the soup itself gets (the members' mean
    under another head padding, say)."""
    path = Path(path)
    try:
        recipe = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"recipe {path} not found") from None
    except tomllib.TOMLDecodeError as error:
        raise ValueError(f"recipe {path}: {error}") from None
    unknown = set(recipe) - {"base", "runs", "epoch", "set", "member", "model"}
    if unknown or not {"base", "runs", "epoch"} <= set(recipe):
        raise ValueError(f"recipe {path} needs base, runs and epoch (and [[member]] tables); "
                         f"unknown keys: {sorted(unknown) or 'none'}")
    options = recipe.get("model", {})
    if not isinstance(options, dict) or not set(options) <= set(PARAMETER_FREE_OPTIONS):
        raise ValueError(f"recipe {path}: model may set only the parameter-free options "
                         f"{list(PARAMETER_FREE_OPTIONS)}, got {options!r}")
    try:  # their values too, before hours of training
        ModelConfig.from_overrides(**options)
    except ValueError as error:
        raise ValueError(f"recipe {path}: model: {error}") from None
    members = recipe.get("member", [])
    names = [m.get("name") for m in members]
    if len(members) < 2 or not all(isinstance(n, str) and n for n in names) or len(set(names)) != len(names):
        raise ValueError(f"recipe {path} needs at least two [[member]] tables with distinct names")
    for member in members:
        where = f"recipe {path}, member {member['name']}"
        unknown = set(member) - {"name", "set", "epoch"}
        if unknown:
            raise ValueError(f"{where}: unknown keys {sorted(unknown)}")
        epoch = member_epoch(recipe, member)
        if not isinstance(epoch, int) or isinstance(epoch, bool) or epoch < 1:
            raise ValueError(f"{where}: epoch must be a whole number >= 1, got {epoch!r}")
    for where, table in [(f"recipe {path}", recipe), *((f"recipe {path}, member {m['name']}", m) for m in members)]:
        sets = table.get("set", [])
        if not isinstance(sets, list) or not all(isinstance(item, str) for item in sets):
            raise ValueError(f"{where}: set must be a list of \"KEY=VALUE\" strings, got {sets!r}")
    return recipe


def member_epoch(recipe: dict, member: dict) -> int:
    """The epoch whose checkpoint the member gives: its own, else the recipe's."""
    return member.get("epoch", recipe["epoch"])


def member_checkpoint(recipe: dict, member: dict) -> Path:
    return Path(recipe["runs"]) / member["name"] / f"epoch{member_epoch(recipe, member)}.pt"


def train_members(recipe: dict, overrides: list[str] = ()) -> list[Path]:
    """Trains each member whose checkpoint is missing (resuming a stopped run); returns the checkpoints."""
    from training.train import main as train_main

    paths = []
    for k, member in enumerate(recipe["member"], 1):
        path = member_checkpoint(recipe, member)
        if path.is_file():
            print(f"member {k}/{len(recipe['member'])} {member['name']}: {path} is there")
        else:
            print(f"member {k}/{len(recipe['member'])} {member['name']}: training into {path.parent}", flush=True)
            sets = [f"out_dir={path.parent}", "keep_every_epoch=true", *recipe.get("set", []), *member.get("set", []),
                    *overrides]
            argv = ["--config", recipe["base"], *[a for s in sets for a in ("--set", s)]]
            if train_main(argv + (["--resume"] if (path.parent / "state.pt").is_file() else [])) != 0 \
                    or not path.is_file():
                raise ValueError(f"member {member['name']} did not write {path}")
        paths.append(path)
    return paths


def training_log(recipe: dict, paths: list[Path]) -> list[dict]:
    """One line per epoch: how the starting weights were made, then each member's epochs up to the
    one it gives. The starting weights' log is a soup's (``STEM-metrics.jsonl`` beside ``STEM.pt``,
    its stages as they are; the members are the stage after its last) or a run's (``metrics.jsonl``
    in its folder: stage 1; the members are stage 2)."""
    def epochs(log: Path, last: int | None = None) -> list[dict]:
        rows = {}
        for line in log.read_text().splitlines() if log.is_file() else []:
            row = json.loads(line)
            rows[row["epoch"]] = row  # a resumed run logs an epoch again: keep the last
        return [rows[e] for e in sorted(rows) if last is None or e <= last]

    init = read_checkpoint_config(paths[0]).get("training", {}).get("init_weights")
    soup_log = Path(init).with_name(f"{Path(init).stem}-metrics.jsonl") if init else None
    if soup_log and soup_log.is_file():
        lines = [json.loads(line) for line in soup_log.read_text().splitlines()]
    else:
        lines = [{"stage": 1, **row} for row in epochs(Path(init).parent / "metrics.jsonl")] if init else []
    stage = max((row["stage"] for row in lines), default=1) + 1
    for member, path in zip(recipe["member"], paths):
        lines += [{"stage": stage, "member": member["name"], **row}
                  for row in epochs(path.parent / "metrics.jsonl", member_epoch(recipe, member))]
    return lines


def refuse_out_among_members(out: str | Path, members) -> None:
    """ValueError where the soup's checkpoint at stem ``out`` would overwrite one of ``members``."""
    if checkpoint_paths(out)[0].resolve() in _weights_files(members):
        raise ValueError(f"--out {out} is one of the members: the soup would overwrite it")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m training.soup", description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoints", nargs="*", help="checkpoints (.pt, .json or stem) fine-tuned from the same weights")
    parser.add_argument("--recipe", help="TOML recipe: train its missing members, then average them (instead of CHECKPOINTs)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="with --recipe: an override for every member's training, e.g. --set workers=2")
    parser.add_argument("--out", required=True, help="stem of the soup's checkpoint (writes STEM.pt and STEM.json)")
    args = parser.parse_args(argv)
    if bool(args.recipe) == bool(args.checkpoints):
        parser.error("give either CHECKPOINTs or --recipe FILE")
    try:
        recipe = read_recipe(args.recipe) if args.recipe else None
        if recipe:  # before hours of training: a member's file is epochN.pt, never --out FOLDER's <arch>.pt
            refuse_out_among_members(args.out, [member_checkpoint(recipe, m) for m in recipe["member"]])
        checkpoints = train_members(recipe, args.set) if recipe else args.checkpoints
        model, config = soup(checkpoints)
        if recipe:
            model, config = with_options(model, config, recipe.get("model", {}))
            config["soup"]["recipe"] = args.recipe
            for entry, member in zip(config["soup"]["members"], recipe["member"]):
                entry.update(name=member["name"], set=member.get("set", []))
        refuse_out_among_members(checkpoint_stem(args.out, config["arch"]), checkpoints)  # --out FOLDER: FOLDER/<arch>.pt
        pt, _ = save_checkpoint(args.out, model, config)
        if recipe:
            log = pt.with_name(f"{pt.stem}-metrics.jsonl")
            log.write_text("".join(json.dumps(row) + "\n" for row in training_log(recipe, checkpoints)))
    except (ValueError, FileNotFoundError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    if "warning" in config["soup"]:
        print(f"warning: {config['soup']['warning']}", file=sys.stderr)
    print(f"wrote {pt} (the mean of {len(checkpoints)} checkpoints)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
