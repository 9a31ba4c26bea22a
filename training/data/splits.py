"""Five-fold splits (the protocol of docs/conventions.md, "Evaluation"): image-wise and object-wise, validation carved from training.

* image-wise: a seeded shuffle of the images into ``folds`` near-equal folds;
* object-wise: a seeded shuffle of the objects, each object's images in one fold (objects are
  dealt to the fold with the fewest images so far, so folds stay balanced). Where object ids are
  unknown (``None``), folds are contiguous blocks of image numbers instead and
  ``Split.object_blocks`` is True: the report must say so.
* validation: ``val_fraction`` of the training folds, never the test fold: random images
  (image-wise), whole objects (object-wise), or the tail of each training block (blocks).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

SPLIT_KINDS = ("image", "object")


@dataclass(frozen=True)
class Split:
    kind: str
    fold: int
    folds: int
    seed: int
    train: tuple[int, ...]
    val: tuple[int, ...]
    test: tuple[int, ...]
    object_blocks: bool  # object-wise without object ids: contiguous blocks of image numbers

    def describe(self) -> str:
        how = self.kind + "-wise"
        if self.object_blocks:
            how += " (no object ids: folds are contiguous blocks of image numbers)"
        return (f"{how}, fold {self.fold + 1}/{self.folds}, seed {self.seed}: "
                f"{len(self.train)} train, {len(self.val)} val, {len(self.test)} test")


def image_folds(n: int, folds: int = 5, seed: int = 0) -> list[np.ndarray]:
    """Indices ``0..n-1`` shuffled with ``seed`` and cut into ``folds`` near-equal sorted folds."""
    _check(n, folds)
    order = np.random.default_rng(seed).permutation(n)
    return [np.sort(part) for part in np.array_split(order, folds)]


def block_folds(order: Sequence[int], folds: int = 5) -> list[np.ndarray]:
    """Contiguous blocks of ``order`` (indices sorted by image number)."""
    _check(len(order), folds)
    return [np.sort(np.asarray(part, dtype=np.int64)) for part in np.array_split(np.asarray(order), folds)]


def object_folds(object_ids: Sequence[str], folds: int = 5, seed: int = 0) -> list[np.ndarray]:
    """Folds of whole objects, balanced by image count (needs every id)."""
    ids = list(object_ids)
    _check(len(ids), folds)
    objects = sorted(set(ids))
    if len(objects) < folds:
        raise ValueError(f"object-wise {folds}-fold split needs at least {folds} objects, got {len(objects)}")
    members: dict[str, list[int]] = {o: [] for o in objects}
    for i, o in enumerate(ids):
        members[o].append(i)
    parts: list[list[int]] = [[] for _ in range(folds)]
    for k in np.random.default_rng(seed).permutation(len(objects)):
        smallest = min(range(folds), key=lambda f: (len(parts[f]), f))
        parts[smallest].extend(members[objects[k]])
    return [np.sort(np.asarray(p, dtype=np.int64)) for p in parts]


def make_split(dataset, kind: str, fold: int, folds: int = 5, seed: int = 0,
               val_fraction: float = 0.1) -> Split:
    """Train / val / test indices of ``dataset`` (anything with ``len`` and ``object_ids``).

    ``image_numbers`` on the dataset (Cornell) orders the contiguous blocks; else index order.
    """
    if kind not in SPLIT_KINDS:
        raise ValueError(f"split kind must be one of {SPLIT_KINDS}, got {kind!r}")
    if not 0 <= fold < folds:
        raise ValueError(f"fold must be in 0..{folds - 1}, got {fold}")
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
    n = len(dataset)
    rng = np.random.default_rng([seed, fold, 1])
    ids = list(dataset.object_ids)
    blocks = kind == "object" and any(i is None for i in ids)
    if kind == "image":
        parts = image_folds(n, folds, seed)
    elif blocks:
        numbers = list(getattr(dataset, "image_numbers", range(n)))
        parts = block_folds(sorted(range(n), key=lambda i: numbers[i]), folds)
    else:
        parts = object_folds(ids, folds, seed)
    test = parts[fold]
    training = [p for f, p in enumerate(parts) if f != fold]
    pool = np.sort(np.concatenate(training))
    if val_fraction == 0 or len(pool) < 2:
        val = np.empty(0, np.int64)
    elif kind == "image":
        val = rng.choice(pool, size=max(1, round(val_fraction * len(pool))), replace=False)
    elif blocks:
        # Tail of each training block: neighbouring image numbers show the same object.
        val = np.concatenate([p[len(p) - max(1, math.ceil(val_fraction * len(p))):] for p in training])
    else:
        val = _whole_objects(pool, ids, val_fraction, rng)
    val = np.sort(val)
    train = np.setdiff1d(pool, val)
    return Split(kind, fold, folds, seed, tuple(int(i) for i in train), tuple(int(i) for i in val),
                 tuple(int(i) for i in test), blocks)


def _whole_objects(pool: np.ndarray, ids: list, fraction: float, rng) -> np.ndarray:
    members: dict[str, list[int]] = {}
    for i in pool:
        members.setdefault(ids[i], []).append(int(i))
    objects = sorted(members)
    if len(objects) < 2:
        return np.empty(0, np.int64)
    target = fraction * len(pool)
    chosen: list[int] = []
    for k in rng.permutation(len(objects)):
        if len(chosen) >= target:
            break
        chosen.extend(members[objects[k]])
    return np.asarray(chosen, dtype=np.int64)


def _check(n: int, folds: int) -> None:
    if folds < 2:
        raise ValueError(f"folds must be >= 2, got {folds}")
    if n < folds:
        raise ValueError(f"{n} images cannot make {folds} folds")
