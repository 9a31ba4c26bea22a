"""From the config's data sources to the torch datasets that training and evaluation iterate.

Each source is a GraspDataset (training/data/); the split (docs/conventions.md, "Evaluation") is made per source with the
run's seed, so a checkpoint's config is enough to find its test fold again. Cornell-format data
(Cornell itself and the synthetic scenes) is cropped 224 x 224 around the ground truth; Jacquard
images are resized whole.
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
from torch.utils.data import ConcatDataset

from grasp.maps import DEFAULT_Q_TARGET
from training.config import TrainConfig
from training.data.augment import AugmentConfig
from training.data.cornell import CornellDataset
from training.data.jacquard import JacquardDataset
from training.data.splits import make_split
from training.data.torch_dataset import GraspTorchDataset

LOADERS = {"cornell": CornellDataset, "jacquard": JacquardDataset}
CROP = {"cornell": "grasps", "jacquard": "resize"}


def open_source(kind: str, root: str | Path, options: dict | None = None):
    if kind not in LOADERS:
        raise ValueError(f"unknown dataset kind {kind!r}; known: {sorted(LOADERS)}")
    if not Path(root).is_dir():
        raise ValueError(f"{kind} dataset root is not a folder: {root}")
    return LOADERS[kind](root, **(options or {}))


class GraspConcat(ConcatDataset):
    """Several GraspTorchDatasets as one, keeping view/set_epoch per item."""

    def _locate(self, index: int) -> tuple[GraspTorchDataset, int]:
        offset = 0
        for part in self.datasets:
            if index < offset + len(part):
                return part, index - offset
            offset += len(part)
        raise IndexError(index)

    def __getitem__(self, index: int):
        part, local = self._locate(index)
        x, target, _ = part[local]
        return x, target, index

    def view(self, index: int):
        part, local = self._locate(index)
        return part.view(local)

    def set_epoch(self, epoch: int) -> None:
        for part in self.datasets:
            part.set_epoch(epoch)


def _torch_view(source, kind: str, indices: Sequence[int], size: int, augment: bool | AugmentConfig, seed: int,
                q_target: str = DEFAULT_Q_TARGET):
    return GraspTorchDataset(source, list(indices), crop=CROP[kind], size=size, augment=augment, seed=seed,
                             q_target=q_target)


def build_split_datasets(cfg: TrainConfig) -> tuple[GraspConcat, GraspConcat, list[str]]:
    """Training and validation sets over every source, and a line per source describing its split."""
    train_parts, val_parts, info = [], [], []
    augment = cfg.augment_config() if cfg.augment else False
    for k, src in enumerate(cfg.data):
        source = open_source(src.kind, src.root, src.options)
        if cfg.split == "none":
            rng = np.random.default_rng([cfg.seed, k])
            order = rng.permutation(len(source))
            n_val = max(1, round(cfg.val_fraction * len(source))) if len(source) > 1 else 0
            val, train = sorted(order[:n_val]), sorted(order[n_val:])
            info.append(f"{src.kind}:{src.root}: no test split, {len(train)} train, {len(val)} val")
        else:
            split = make_split(source, cfg.split, cfg.fold, cfg.folds, cfg.seed, cfg.val_fraction)
            train, val = split.train, split.val
            info.append(f"{src.kind}:{src.root}: {split.describe()}")
        train_parts.append(_torch_view(source, src.kind, train, cfg.input_size, augment, cfg.seed + k, cfg.q_target))
        if len(val):
            val_parts.append(_torch_view(source, src.kind, val, cfg.input_size, False, cfg.seed + k, cfg.q_target))
    if not sum(len(p) for p in train_parts):
        raise ValueError("the training split is empty: add data or lower val_fraction")
    return GraspConcat(train_parts), (GraspConcat(val_parts) if val_parts else None), info


def test_dataset(source, indices: Sequence[int], kind: str, size: int = 224) -> GraspConcat:
    return GraspConcat([_torch_view(source, kind, indices, size, False, 0)])

