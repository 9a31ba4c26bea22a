"""What every dataset reader returns, and the interface the rest of training relies on."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, Sequence, runtime_checkable

import numpy as np

from grasp.rectangle import Grasp


@dataclass(frozen=True)
class Sample:
    """One RGB-D image with its positive grasps.

    rgb: uint8 H x W x 3 (RGB order); depth: float32 H x W metres (holes, as 0, negative or NaN, not filled);
    grasps: valid ground-truth rectangles in pixels of this image; name: unique within the dataset;
    object_id: which physical object it shows (None where the dataset does not say).
    """

    rgb: np.ndarray
    depth: np.ndarray
    grasps: tuple[Grasp, ...]
    name: str
    object_id: str | None

    def __post_init__(self) -> None:
        if self.rgb.ndim != 3 or self.rgb.shape[2] != 3 or self.rgb.dtype != np.uint8:
            raise ValueError(f"{self.name}: rgb must be uint8 H x W x 3, got {self.rgb.dtype} {self.rgb.shape}")
        if self.depth.shape != self.rgb.shape[:2]:
            raise ValueError(f"{self.name}: depth {self.depth.shape} and rgb {self.rgb.shape[:2]} differ in size")
        object.__setattr__(self, "grasps", tuple(self.grasps))


@runtime_checkable
class GraspDataset(Protocol):
    """A sized, indexable collection of Samples; ``names`` / ``object_ids`` without loading images."""

    def __len__(self) -> int: ...

    def __getitem__(self, index: int) -> Sample: ...

    @property
    def names(self) -> Sequence[str]: ...

    @property
    def object_ids(self) -> Sequence[str | None]: ...


def check_index(index: int, length: int) -> int:
    """Python-style index (negative from the end) or IndexError."""
    i = int(index)
    if i < 0:
        i += length
    if not 0 <= i < length:
        raise IndexError(f"index {index} out of range for a dataset of {length}")
    return i
