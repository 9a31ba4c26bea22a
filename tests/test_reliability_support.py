"""Helpers shared by the reliability and page tests (no tests here): the model they serve and a
live server process on loopback, both from bench/ (one implementation for the bench and the tests)."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from bench.models import ModelFile, cffgn_model
from grasp.imageio import encode_depth_png, encode_image, encode_rgb

MODEL_ENV = "CFFGN_RELIABILITY_MODEL"  # run these tests against another ONNX model (int8, a checkpoint's export)


def service_model(tmp_path_factory) -> ModelFile:
    """$CFFGN_RELIABILITY_MODEL, else the shipped model, else one fresh cffgn export per test session
    (shared by the modules)."""
    given = os.environ.get(MODEL_ENV)
    if given:
        return ModelFile("cffgn", Path(given), "given")
    return cffgn_model(tmp_path_factory.getbasetemp() / "service-model")


def small_scene(width: int = 320, height: int = 240) -> tuple[bytes, bytes]:
    """A PNG pair the service accepts: a grey box on a table, depth 0.8 m with the box 5 cm nearer."""
    rgb = np.full((height, width, 3), (170, 140, 120), np.uint8)
    depth = np.full((height, width), 0.8, np.float32)
    box = (slice(height // 2 - 20, height // 2 + 20), slice(width // 2 - 12, width // 2 + 12))
    rgb[box] = (90, 90, 100)
    depth[box] = 0.75
    return encode_rgb(rgb), encode_depth_png(depth)


def png_bytes(image: np.ndarray) -> bytes:
    """Any array cv2 can write as PNG (grey, BGR(A), 8 or 16 bit), written as it is."""
    return encode_image(image)


def artifacts_dir() -> Path:
    path = Path(__file__).resolve().parent / "artifacts"
    path.mkdir(exist_ok=True)
    return path
