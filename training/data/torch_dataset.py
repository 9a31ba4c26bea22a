"""PyTorch view of any ``GraspDataset``: a fixed-size input, its four target maps, its ground truth.

    from training.data.cornell import CornellDataset
    from training.data.splits import make_split
    from training.data.torch_dataset import GraspTorchDataset

    cornell = CornellDataset(root)
    split = make_split(cornell, "image", fold=0)
    train = GraspTorchDataset(cornell, split.train, crop="grasps", augment=True, seed=0)
    test = GraspTorchDataset(cornell, split.test, crop="grasps")
    x, target, i = train[0]    # float32 tensors 4 x 224 x 224, and the position i in `train`
    train.set_epoch(epoch)     # new augmentations each epoch (deterministic per seed/epoch/item)
    gts = test.ground_truth(i) # list[Grasp] in the 224 x 224 view's pixels, for grasp_success

* ``x``: ``grasp.inputs.make_input`` of the view (channels depth, R, G, B);
* ``target``: ``grasp.maps.draw_targets`` of the view's rectangles, stacked q, cos2, sin2, width;
* ``crop="grasps"`` (Cornell protocol): a ``size x size`` window at native resolution centred on
  the mean of the ground-truth centres, shifted to lie inside the image;
  ``crop="resize"`` (Jacquard): the whole image resized to ``size x size``.
* ``augment``: ``True`` or an ``AugmentConfig`` for training (rotation, 85 % crop, flip applied
  together to pixels and rectangles, and an optional depth tilt and colour cast); test mode (the default) is
  deterministic.
* ``view(i)`` gives everything at once (rgb, depth, grasps, the source->view affine, name) and
  ``view_affine(i)`` the affine alone, to map predictions back to source pixels with
  ``grasp.transformed(cv2.invertAffineTransform(affine))``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch
from torch.utils.data import Dataset

from grasp.constants import CROP_SIZE
from grasp.inputs import make_input
from grasp.maps import DEFAULT_Q_TARGET, draw_targets
from grasp.rectangle import Grasp
from training.data.augment import (AugmentConfig, compose, random_affine, random_colour, random_colour_dropout,
                                   random_colour_patches, random_depth_tilt, warp_sample)
from training.data.base import GraspDataset, check_index
from training.data.jacquard import resize_affine

CROP_MODES = ("grasps", "resize")


@dataclass(frozen=True)
class View:
    rgb: np.ndarray            # uint8 size x size x 3
    depth: np.ndarray          # float32 size x size, metres, holes not yet filled
    grasps: list[Grasp]        # in view pixels
    affine: np.ndarray         # 2 x 3, source pixels -> view pixels
    name: str
    object_id: str | None


def window_affine(cx: float, cy: float, image_shape, size: int) -> np.ndarray:
    """Translation putting a ``size`` window centred on (``cx``, ``cy``), kept inside the image."""
    h, w = int(image_shape[0]), int(image_shape[1])
    left = int(round(cx - size / 2.0))
    top = int(round(cy - size / 2.0))
    # Inside the image where it is large enough; centred on it where it is smaller.
    left = min(max(left, 0), w - size) if w >= size else -((size - w) // 2)
    top = min(max(top, 0), h - size) if h >= size else -((size - h) // 2)
    return np.array([[1.0, 0.0, -left], [0.0, 1.0, -top]])


def grasp_crop_affine(grasps: Sequence[Grasp], image_shape, size: int) -> np.ndarray:
    """The ``size`` window centred on the grasps' mean centre (the image's centre without grasps)."""
    valid = [g for g in grasps if g.is_valid]
    if valid:
        return window_affine(float(np.mean([g.x for g in valid])), float(np.mean([g.y for g in valid])),
                             image_shape, size)
    return window_affine((image_shape[1] - 1) / 2.0, (image_shape[0] - 1) / 2.0, image_shape, size)


def random_window_affine(rng: np.random.Generator, image_shape, size: int) -> np.ndarray:
    """The ``size`` window at a uniformly random place inside the image."""
    h, w = int(image_shape[0]), int(image_shape[1])
    left, top = (int(rng.integers(0, max(side - size, 0) + 1)) for side in (w, h))
    return window_affine(left + size / 2.0, top + size / 2.0, image_shape, size)


class GraspTorchDataset(Dataset):
    """See the module docstring."""

    def __init__(self, dataset: GraspDataset, indices: Sequence[int] | None = None, crop: str = "grasps",
                 size: int = CROP_SIZE, augment: bool | AugmentConfig = False, seed: int = 0,
                 q_target: str = DEFAULT_Q_TARGET):
        if crop not in CROP_MODES:
            raise ValueError(f"crop must be one of {CROP_MODES}, got {crop!r}")
        if int(size) < 1:
            raise ValueError(f"size must be positive, got {size}")
        self.dataset = dataset
        self.indices = list(range(len(dataset))) if indices is None else [int(i) for i in indices]
        for i in self.indices:
            check_index(i, len(dataset))
        self.crop = crop
        self.size = int(size)
        if augment is True:
            augment = AugmentConfig()
        self.augment: AugmentConfig | None = augment or None
        self.seed = int(seed)
        self.q_target = q_target
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        """Pick the augmentation stream of ``epoch`` (call before each training epoch)."""
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.indices)

    def source_index(self, i: int) -> int:
        """Index in the wrapped dataset of item ``i``."""
        return self.indices[check_index(i, len(self))]

    def _base_affine(self, grasps, image_shape, window_rng: np.random.Generator | None = None) -> np.ndarray:
        """``window_rng``: a window drawn uniformly over the image instead of on the grasps."""
        if self.crop == "grasps":
            if window_rng is not None:
                return random_window_affine(window_rng, image_shape, self.size)
            return grasp_crop_affine(grasps, image_shape, self.size)
        return resize_affine(image_shape, (self.size, self.size))

    def view(self, i: int, augmented: bool | None = None) -> View:
        """Item ``i`` as a view; ``augmented`` defaults to whether this dataset augments."""
        source = self.source_index(i)
        sample = self.dataset[source]
        if augmented is None:
            augmented = self.augment is not None
        config = (self.augment or AugmentConfig()) if augmented else None
        window_rng = None
        if config and config.random_window > 0:
            # A stream of its own, so the other augmentations repeat with or without windows.
            drawn = np.random.default_rng([self.seed, self.epoch, source, 1])
            window_rng = drawn if drawn.random() < config.random_window else None
        affine = self._base_affine(sample.grasps, sample.depth.shape, window_rng)
        if config:
            rng = np.random.default_rng([self.seed, self.epoch, source])
            affine = compose(affine, random_affine(rng, (self.size, self.size), config))
        rgb, depth, grasps = warp_sample(sample.rgb, sample.depth, sample.grasps, affine, (self.size, self.size))
        if config:
            depth = random_depth_tilt(rng, depth, config.depth_tilt_m)
            rgb = random_colour(rng, rgb, config.colour_jitter)
            rgb = random_colour_dropout(rng, rgb, config.colour_dropout)
            rgb = random_colour_patches(rng, rgb, config.colour_patches)
        return View(rgb, depth, grasps, affine, sample.name, sample.object_id)

    def view_affine(self, i: int) -> np.ndarray:
        """Source -> view affine of item ``i`` in test mode."""
        return self.view(i, augmented=False).affine

    def ground_truth(self, i: int) -> list[Grasp]:
        """Ground-truth rectangles of item ``i`` in the (test-mode) view's pixels."""
        return self.view(i, augmented=False).grasps

    def name(self, i: int) -> str:
        return self.dataset.names[self.source_index(i)]

    def __getitem__(self, i: int):
        v = self.view(i)
        try:
            x = torch.from_numpy(make_input(v.rgb, v.depth))
        except ValueError as error:
            raise ValueError(f"{v.name}: {error}") from None
        target = torch.from_numpy(draw_targets(v.grasps, (self.size, self.size), self.q_target).to_array())
        return x, target, int(i)
