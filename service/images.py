"""The uploads' decoders: ``grasp.imageio``'s (one implementation for the service and the training
code), with the upload's part name in each message and its ``ImageError`` as the service's error."""
from __future__ import annotations

from contextlib import contextmanager

import numpy as np

from grasp import imageio
from grasp.constants import DEFAULT_DEPTH_SCALE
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


def decode_depth(data: bytes, max_pixels: int, depth_scale: float = DEFAULT_DEPTH_SCALE, part: str = "depth") -> np.ndarray:
    """An uploaded depth image as float32 H x W metres (holes kept as 0 / NaN for the inpainting)."""
    with _as_service_error():
        return imageio.decode_depth(data, max_pixels, depth_scale, what=part)


def decode_raw_rgb(data: bytes, encoding: str, width: int, height: int, max_pixels: int,
                   part: str = "rgb") -> np.ndarray:
    """Raw ``rgb8`` / ``bgr8`` pixels as uint8 H x W x 3 in RGB order (a view, not a copy)."""
    with _as_service_error():
        return imageio.decode_raw_rgb(data, encoding, width, height, max_pixels, what=part)


def decode_raw_depth(data: bytes, encoding: str, width: int, height: int, max_pixels: int,
                     depth_scale: float = DEFAULT_DEPTH_SCALE, part: str = "depth") -> np.ndarray:
    """Raw ``16UC1`` (x ``depth_scale``) / ``32FC1`` (metres) pixels as float32 H x W metres."""
    with _as_service_error():
        return imageio.decode_raw_depth(data, encoding, width, height, max_pixels, depth_scale, what=part)


def read_header(data: bytes, part: str) -> imageio.Header:
    """What an uploaded file declares (format, size, channels), without decoding it."""
    with _as_service_error():
        return imageio.read_header(data, part)
