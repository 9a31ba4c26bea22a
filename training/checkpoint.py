"""Weights on disk: <stem>.pt holds only a state_dict (loaded with torch.load(weights_only=True)),
<stem>.json the config that rebuilds the exact model. Never a pickled model.

    pt, js = save_checkpoint(Path("runs/a/best"), model, {"arch": "cffgn", "model": {}, ...})
    model, config = load_checkpoint("runs/a/best.pt")      # or the .json, or the stem

Required config keys: arch, model (build_model overrides), width_scale, input_size,
normalisation; any other key (hyperparameters, metrics) is kept and given back.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import torch
from torch import nn

from grasp.constants import WIDTH_SCALE
from training.model import build_model

REQUIRED_KEYS = ("arch", "model", "width_scale", "input_size", "normalisation")
WEIGHTS_SHA256_KEY = "weights_sha256"
_SUFFIXES = (".pt", ".json")


def file_sha256(path: str | Path) -> str:
    """Hex sha256 of a file's bytes (the export records the .pt's)."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def config_hash(config: dict) -> str:
    """Hex sha256 of a config's canonical JSON (sorted keys): equal configs, equal hashes."""
    return hashlib.sha256(json.dumps(config, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def checkpoint_paths(path: str | Path) -> tuple[Path, Path]:
    """(<stem>.pt, <stem>.json) for a stem or for either file's path."""
    path = Path(path)
    stem = path.with_suffix("") if path.suffix in _SUFFIXES else path
    return stem.with_name(stem.name + ".pt"), stem.with_name(stem.name + ".json")


def checkpoint_stem(stem: str | Path, arch: str) -> Path:
    """Where ``save_checkpoint(stem, ...)`` writes a model of ``arch``: a stem that is an existing
    directory means ``<dir>/<arch>``."""
    stem = Path(stem)
    return stem / arch if stem.is_dir() else stem


def _check_config(config: dict) -> None:
    if not isinstance(config, dict):
        raise ValueError(f"checkpoint config must be a dict, got {type(config).__name__}")
    missing = [k for k in REQUIRED_KEYS if k not in config]
    if missing:
        raise ValueError(f"checkpoint config lacks {missing} (required: {list(REQUIRED_KEYS)})")
    if not isinstance(config["model"], dict):
        raise ValueError(f"checkpoint config 'model' must be a dict of overrides, got {config['model']!r}")


def _check_state_dict(model: nn.Module, state: dict, source: str) -> None:
    """Raise ValueError naming every missing key, unexpected key and shape mismatch."""
    expected = model.state_dict()
    missing = [k for k in expected if k not in state]
    unexpected = [k for k in state if k not in expected]
    mismatched = [f"{k}: file {tuple(state[k].shape)} vs model {tuple(v.shape)}"
                  for k, v in expected.items() if k in state and tuple(state[k].shape) != tuple(v.shape)]
    problems = []
    if missing:
        problems.append(f"missing keys {missing}")
    if unexpected:
        problems.append(f"unexpected keys {unexpected}")
    if mismatched:
        problems.append(f"shape mismatches {mismatched}")
    if problems:
        raise ValueError(f"{source} does not fit the configured model: " + "; ".join(problems))


def _unwrap(model: nn.Module) -> nn.Module:
    """The network inside a DistributedDataParallel / DataParallel or torch.compile wrapper, whose
    state_dict keys would otherwise carry a 'module.' / '_orig_mod.' prefix."""
    while True:
        if isinstance(model, (nn.parallel.DistributedDataParallel, nn.DataParallel)):
            model = model.module
        elif hasattr(model, "_orig_mod") and isinstance(model._orig_mod, nn.Module):
            model = model._orig_mod
        else:
            return model


def save_checkpoint(stem: str | Path, model: nn.Module, config: dict) -> tuple[Path, Path]:
    """Write <stem>.pt (state_dict) and <stem>.json (config + the .pt's sha256). A stem that is an
    existing directory means <dir>/<arch>. The config must rebuild a model that fits the weights."""
    model = _unwrap(model)
    config = {"model": {}, "width_scale": WIDTH_SCALE, **config}
    _check_config(config)
    # Fail now, not at load time, if the config would not rebuild this model.
    _check_state_dict(build_model(config["arch"], **config["model"]), model.state_dict(),
                      f"the model being saved as {config['arch']!r}")
    try:
        json.dumps(config)
    except TypeError as err:
        raise ValueError(f"checkpoint config must be JSON-serialisable: {err}") from None
    pt_path, json_path = checkpoint_paths(checkpoint_stem(stem, config["arch"]))
    pt_path.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    torch.save(state, pt_path)
    config = {**config, WEIGHTS_SHA256_KEY: file_sha256(pt_path)}
    json_path.write_text(json.dumps(config, indent=2, sort_keys=True) + "\n")
    return pt_path, json_path


def read_checkpoint_config(path: str | Path) -> dict:
    """The config of the checkpoint at `path` (stem, .pt or .json)."""
    _, json_path = checkpoint_paths(path)
    if not json_path.is_file():
        raise FileNotFoundError(f"checkpoint config {json_path} not found (a checkpoint is <stem>.pt + <stem>.json)")
    try:
        config = json.loads(json_path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{json_path} is not valid JSON: {err}") from None
    _check_config(config)
    return config


def load_checkpoint(path: str | Path) -> tuple[nn.Module, dict]:
    """Rebuild the model from <stem>.json, load <stem>.pt into it; returns (model in eval mode, config).
    Unknown architecture, missing/unexpected keys, shape mismatches or a .pt whose sha256 differs
    from the recorded one raise ValueError."""
    pt_path, json_path = checkpoint_paths(path)
    config = read_checkpoint_config(path)
    if not pt_path.is_file():
        raise FileNotFoundError(f"checkpoint weights {pt_path} not found (beside {json_path.name})")
    recorded = config.get(WEIGHTS_SHA256_KEY)
    if recorded and recorded != file_sha256(pt_path):
        raise ValueError(f"{pt_path} does not match the sha256 recorded in {json_path.name}: "
                         "weights and config are not from the same save")
    model = build_model(config["arch"], **config["model"])
    try:
        state = torch.load(pt_path, map_location="cpu", weights_only=True)
    except Exception as err:  # pickle errors, truncated files, a pickled model
        raise ValueError(f"{pt_path} is not a loadable state_dict: {err}") from None
    if not isinstance(state, dict):
        raise ValueError(f"{pt_path} holds a {type(state).__name__}, not a state_dict")
    _check_state_dict(model, state, str(pt_path))
    model.load_state_dict(state)
    return model.eval(), config
