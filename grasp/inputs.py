"""The network input (docs/conventions.md, "Input tensor"): one function, used by training and by the service.

``make_input(rgb, depth)`` returns float32 ``4 x H x W`` with channels depth, R, G, B:

* depth (metres): holes (0, negative, NaN, inf) inpainted, then ``d - mean(d)`` clipped to [-1, 1];
* RGB: ``rgb / 255`` minus its mean **per channel** over the image (each of R, G, B centred on 0).
"""
from __future__ import annotations

import cv2
import numpy as np

from grasp.constants import CHANNELS

_INPAINT_RADIUS = 1
# How make_input normalises, in words: stored in checkpoints' configs and ONNX metadata.
NORMALISATION = ("depth: holes inpainted, d - mean(d) clipped to [-1, 1] (metres); "
                 "rgb: rgb / 255 minus its per-channel mean over the image")


def hole_mask(depth: np.ndarray) -> np.ndarray:
    """True where the depth is missing: 0, negative, NaN or infinite."""
    d = np.asarray(depth)
    with np.errstate(invalid="ignore"):
        return ~np.isfinite(d) | (d <= 0)


def _check_depth(depth) -> np.ndarray:
    d = np.asarray(depth)
    if d.ndim == 3 and d.shape[2] == 1:
        d = d[:, :, 0]
    if d.ndim != 2:
        raise ValueError(f"depth must be a 2-D H x W array, got shape {d.shape}")
    if not (np.issubdtype(d.dtype, np.floating) or np.issubdtype(d.dtype, np.integer)):
        raise ValueError(f"depth must be numeric (float metres), got dtype {d.dtype}")
    if d.size == 0:
        raise ValueError("depth is empty")
    return d.astype(np.float32, copy=False)


def inpaint_depth(depth) -> np.ndarray:
    """Fill depth holes (0, negative, NaN, inf) with ``cv2.inpaint``; float32 ``H x W`` copy.

    The valid depths are scaled into (0, 1] for the inpainting and back afterwards; measured
    pixels are returned unchanged.
    Raises ``ValueError("depth has no valid pixel")`` when nothing can be filled from.
    """
    d = _check_depth(depth)
    holes = hole_mask(d)
    if holes.all():
        raise ValueError("depth has no valid pixel")
    out = d.copy()
    if not holes.any():
        return out
    scale = float(out[~holes].max())
    out[holes] = 0.0
    out /= scale
    filled = cv2.inpaint(out, holes.astype(np.uint8), _INPAINT_RADIUS, cv2.INPAINT_NS)
    # Keep the measured pixels exactly; only the holes take inpainted values.
    out[holes] = filled[holes]
    return out * scale


def _check_rgb(rgb) -> np.ndarray:
    img = np.asarray(rgb)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"rgb must be an H x W x 3 array (RGB order), got shape {img.shape}")
    if img.dtype != np.uint8:
        raise ValueError(f"rgb must be uint8 (0..255), got dtype {img.dtype}")
    return img


def make_input(rgb, depth) -> np.ndarray:
    """float32 ``4 x H x W`` input, channels ``CHANNELS`` = depth, R, G, B (see the module docstring).

    ``rgb``: uint8 ``H x W x 3`` in RGB order; ``depth``: ``H x W`` metres (float; holes allowed).
    """
    img = _check_rgb(rgb)
    d = _check_depth(depth)
    if img.shape[:2] != d.shape:
        raise ValueError(f"rgb is {img.shape[1]}x{img.shape[0]} but depth is {d.shape[1]}x{d.shape[0]} "
                         "(width x height): they must be the same size")
    out = np.empty((len(CHANNELS),) + d.shape, np.float32)
    d = inpaint_depth(d)
    # cv2.mean accumulates in float64 and is several times faster than numpy here.
    np.subtract(d, np.float32(cv2.mean(d)[0]), out=out[0])
    np.clip(out[0], -1.0, 1.0, out=out[0])
    for channel, (plane, mean) in enumerate(zip(cv2.split(img), cv2.mean(img)[:3])):
        np.multiply(plane, np.float32(1.0 / 255.0), out=out[1 + channel], casting="unsafe")
        out[1 + channel] -= np.float32(mean / 255.0)
    return out
