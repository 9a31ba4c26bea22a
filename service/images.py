"""The uploads' decoders: ``grasp.imageio``'s (one implementation for the service and the training
code), with the upload's part name in each message and its ``ImageError`` as the service's error."""
from __future__ import annotations

from contextlib import contextmanager

import numpy as np

from grasp import imageio
from service.errors import ServiceError

STATUS_OF_REASON = {"malformed": 400, "unsupported": 415, "too_large": 413, "invalid": 422}


@contextmanager
def _as_service_error():
    try:
        yield
    except imageio.ImageError as error:
        raise ServiceError(STATUS_OF_REASON[error.reason], error.code, error.detail) from None


def decode_rgb(data: bytes, max_pixels: int, part: str = "rgb") -> np.ndarray:
    """An uploaded colour image as uint8 H x W x 3 in RGB order."""
    with _as_service_error():
        return imageio.decode_rgb(data, max_pixels, what=part)


def decode_depth(data: bytes, max_pixels: int, depth_scale: float = 0.001, part: str = "depth") -> np.ndarray:
    """An uploaded depth image as float32 H x W metres (holes kept as 0 / NaN for the inpainting)."""
    with _as_service_error():
        return imageio.decode_depth(data, max_pixels, depth_scale, what=part)
