"""The training recipe as one dataclass, read from a TOML file with `key=value` overrides.

Defaults are the paper's recipe (section 4.5.1): Adam, lr 1e-3 with cosine annealing, weight decay
1e-4, batch 32, gradient clipping at norm 1.0, up to 200 epochs, early stopping after 20 epochs
without a better validation accuracy.
"""
from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, get_origin, get_type_hints

from grasp.maps import DEFAULT_Q_TARGET, Q_TARGETS
from training.data.augment import AugmentConfig


@dataclass
class DataSource:
    """One dataset in the mix: `kind` is cornell | jacquard; `options` go to its loader."""

    kind: str
    root: str
    options: dict[str, Any] = field(default_factory=dict)


@dataclass
class TrainConfig:
    arch: str = "cffgn"
    model: dict[str, Any] = field(default_factory=dict)  # overrides of the architecture's config
    data: list[DataSource] = field(default_factory=list)
    out_dir: str = "runs/cffgn"
    seed: int = 0
    # Splits (docs/conventions.md, "Evaluation"): the test fold is held out entirely; validation is carved from the rest.
    split: str = "image"  # image | object | none (train on everything but the validation subset)
    folds: int = 5
    fold: int = 0
    val_fraction: float = 0.1
    # Recipe.
    epochs: int = 200
    batch_size: int = 32
    lr: float = 1e-3
    weight_decay: float = 1e-4
    grad_clip: float = 1.0
    patience: int = 20
    loss: str = "smooth_l1"  # smooth_l1 | mse, summed over the four maps
    off_grasp_weight: float = 1.0  # angle/width loss weight away from grasps (1: all pixels alike, 0: grasps only)
    q_target: str = DEFAULT_Q_TARGET  # Q's training target over a grasp's middle third: middle_third (1) | gaussian
    turn_consistency: float = 0.0  # weight of a loss asking the maps of the view turned by a quarter turn, turned back, to match
    teacher_weights: str = ""  # a checkpoint whose maps over the four quarter turns, averaged, are a second target
    distil_weight: float = 0.0  # the loss's share that is the teacher's (0: labels only, 1: teacher only)
    distil_agreement: bool = True  # the teacher's Q times its turns' agreement on the angle (false: Q's mean)
    augment: bool = True
    max_rotation_deg: float = 30.0  # augmentation: the view's random rotation, +- this (the paper's 30)
    depth_tilt_m: float = 0.0  # augmentation: a random plane added to the depth, +- this across the view
    colour_jitter: float = 0.0  # augmentation: random white balance, exposure, saturation, 1 +- this
    scale_jitter: float = 0.0  # augmentation: the random crop's side times 1 +- this (other object scales)
    colour_dropout: float = 0.0  # augmentation: probability of a view with flat grey colour (depth only)
    random_window: float = 0.0  # augmentation: probability of a view anywhere in the image, not on the grasps
    colour_patches: float = 0.0  # augmentation: probability of flat-coloured shapes painted on the colour only
    max_shift: float = 0.0  # augmentation: the objects moved off the view's centre by up to +- this of its side
    # New augmentation draws each epoch; false keeps each image's first draw for the whole run (how
    # the shipped model was trained, and measured no worse on real images: docs/training.md).
    augment_every_epoch: bool = True
    init_weights: str = ""     # start from this checkpoint's weights (fine-tuning); same architecture
    input_size: int = 224
    workers: int = 0
    amp: bool = True  # mixed precision, CUDA only
    max_batches_per_epoch: int = 0  # 0 = the whole training set; >0 caps an epoch (quick runs)
    resume: bool = False
    keep_every_epoch: bool = False  # also write epoch<N>.pt/.json (to choose an epoch on other data later)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def augment_config(self) -> AugmentConfig:
        """The augmentations beyond the paper's, as the datasets take them (ValueError if out of range)."""
        return AugmentConfig(max_rotation_deg=self.max_rotation_deg, depth_tilt_m=self.depth_tilt_m, colour_jitter=self.colour_jitter,
                             scale_jitter=self.scale_jitter, colour_dropout=self.colour_dropout,
                             random_window=self.random_window, colour_patches=self.colour_patches,
                             max_shift=self.max_shift)


SPLITS = ("image", "object", "none")
LOSSES = ("smooth_l1", "mse")


def _parse_value(text: str) -> Any:
    """TOML literal if it parses (numbers, booleans, arrays), else the raw string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def config_from_dict(raw: dict[str, Any]) -> TrainConfig:
    known = {f.name for f in dataclasses.fields(TrainConfig)}
    unknown = sorted(set(raw) - known)
    if unknown:
        raise ValueError(f"unknown config keys {unknown}; known keys: {sorted(known)}")
    raw = dict(raw)
    data = raw.pop("data", [])
    if not isinstance(data, list) or not all(isinstance(item, (dict, DataSource)) for item in data):
        # Without a config file, `--set data.0.root=X` makes a table {"0": ...}, not a list of sources.
        raise ValueError(f"data must be a list of [[data]] tables (kind, root), got {data!r}; "
                         "--set data.N.KEY=VALUE can only change a [[data]] table of the --config file")
    sources = []
    for i, item in enumerate(data):
        if isinstance(item, DataSource):
            sources.append(item)
            continue
        item = dict(item)
        if "kind" not in item or "root" not in item:
            raise ValueError(f"data[{i}] needs 'kind' and 'root', got {sorted(item)}")
        kind, root, options = item.pop("kind"), item.pop("root"), item.pop("options", {})
        if not isinstance(options, dict):
            raise ValueError(f"data.{i}.options must be a table, got {options!r}")
        sources.append(DataSource(kind=kind, root=str(root), options=options | item))
    cfg = TrainConfig(data=sources, **raw)
    validate(cfg)
    return cfg


_TYPE_NAMES = {int: "a whole number", float: "a number", bool: "true or false", str: "a string",
               dict: "a table", list: "a list"}


def _check_types(obj: TrainConfig | DataSource, where: str = "") -> None:
    """Each field against its annotation: TOML and --set give any type, and a wrong one fails deep in training."""
    for name, hint in get_type_hints(type(obj)).items():
        expected, value = get_origin(hint) or hint, getattr(obj, name)
        if expected is float:  # an int is a number too (lr = 1); a bool is neither
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        else:
            ok = isinstance(value, expected) and not (expected is int and isinstance(value, bool))
        if not ok:
            raise ValueError(f"{where}{name} must be {_TYPE_NAMES[expected]}, got {value!r}")


def validate(cfg: TrainConfig) -> None:
    _check_types(cfg)
    for i, source in enumerate(cfg.data):
        if not isinstance(source, DataSource):
            raise ValueError(f"data.{i} must be a DataSource (kind, root), got {source!r}")
        _check_types(source, f"data.{i}.")
    if cfg.split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {cfg.split!r}")
    if cfg.loss not in LOSSES:
        raise ValueError(f"loss must be one of {LOSSES}, got {cfg.loss!r}")
    if not 0 <= cfg.fold < cfg.folds:
        raise ValueError(f"fold must be in [0, {cfg.folds}), got {cfg.fold}")
    if not 0 < cfg.val_fraction < 1:
        raise ValueError(f"val_fraction must be in (0, 1), got {cfg.val_fraction}")
    if cfg.q_target not in Q_TARGETS:
        raise ValueError(f"q_target must be one of {Q_TARGETS}, got {cfg.q_target!r}")
    if not cfg.turn_consistency >= 0:
        raise ValueError(f"turn_consistency must be a number >= 0, got {cfg.turn_consistency!r}")
    if not 0 <= cfg.distil_weight <= 1:
        raise ValueError(f"distil_weight must be a number in [0, 1], got {cfg.distil_weight!r}")
    if (cfg.distil_weight > 0) != bool(cfg.teacher_weights):
        raise ValueError("distil_weight > 0 and teacher_weights go together: give both or neither")
    if cfg.teacher_weights and not Path(cfg.teacher_weights).is_file():
        raise ValueError(f"teacher_weights: checkpoint not found: {cfg.teacher_weights}")
    if cfg.distil_weight > 0 and cfg.turn_consistency > 0:
        raise ValueError("distil_weight and turn_consistency are two ways to the same end: use one")
    if not 0 <= cfg.off_grasp_weight <= 1:
        raise ValueError(f"off_grasp_weight must be a number in [0, 1], got {cfg.off_grasp_weight!r}")
    cfg.augment_config()  # its own checks, one place for the augmentations' ranges
    if cfg.init_weights and not Path(cfg.init_weights).is_file():
        raise ValueError(f"init_weights: checkpoint not found: {cfg.init_weights}")
    if cfg.input_size % 32:
        raise ValueError(f"input_size must be a multiple of 32, got {cfg.input_size}")
    for name in ("epochs", "batch_size", "patience"):
        if getattr(cfg, name) < 1:
            raise ValueError(f"{name} must be at least 1, got {getattr(cfg, name)}")
    if cfg.max_batches_per_epoch < 0:
        raise ValueError(f"max_batches_per_epoch must be 0 (the whole training set) or more, "
                         f"got {cfg.max_batches_per_epoch}")
    if not cfg.data:
        raise ValueError("no dataset: add a [[data]] table (kind, root) to the config")


def load_config(path: str | Path | None, overrides: list[str] = ()) -> TrainConfig:
    """Read a TOML config (or the defaults) and apply `key=value` overrides (`data.0.root=DIR` too)."""
    raw: dict[str, Any] = {}
    if path is not None:
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"config file not found: {path}")
        try:
            raw = tomllib.loads(path.read_text())
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"{path} is not valid TOML: {exc}") from None
    for item in overrides:
        key, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"override {item!r} is not key=value")
        _set_path(raw, key.strip().split("."), _parse_value(value.strip()))
    return config_from_dict(raw)


def _set_path(raw: dict[str, Any], keys: list[str], value: Any) -> None:
    """raw[k0][k1]... = value: missing tables on the way are made, list entries (data.N) must exist."""
    target: Any = raw
    for depth, key in enumerate(keys):
        where = ".".join(keys[:depth])
        if isinstance(target, list):
            if not key.isdigit() or int(key) >= len(target):
                raise ValueError(f"--set {'.'.join(keys)}: {where} has no entry {key!r}; "
                                 f"its entries: {list(range(len(target)))}")
            key = int(key)
        elif not isinstance(target, dict):
            raise ValueError(f"--set {'.'.join(keys)}: {where} is {target!r}, not a table")
        if depth == len(keys) - 1:
            target[key] = value
        else:
            target = target[key] if isinstance(target, list) else target.setdefault(key, {})
