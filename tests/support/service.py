"""Helpers shared by the service tests (no tests here): a tiny ONNX model whose output we control,
synthetic scenes, and encoders for every accepted upload format.

The model: Q = sigmoid(20 * (R - 0.25)) on the normalised red channel, so a bright disc in the
image becomes a Q blob at the same place, and constant maps for the angle and the opening. The
service must find the disc's centre and map it back through the ROI crop and the resize.

Without the onnx package (the service-only virtual environment), the model is read from
$CFFGN_TEST_MODEL, which `make service-venv-test` writes beforehand with the dev environment.
"""
from __future__ import annotations

import io
import math
import os
from pathlib import Path

import cv2
import numpy as np

from grasp.constants import DEFAULT_DEPTH_SCALE
from grasp.imageio import encode_depth_png, encode_rgb

TEST_MODEL_ENV = "CFFGN_TEST_MODEL"
MODEL_ANGLE = math.radians(30.0)  # the angle the controlled model predicts everywhere
MODEL_WIDTH = 0.2                 # its width map: opening = 0.2 * 150 = 30 network pixels


def build_controlled_model(path: Path, height: int | str = "H", width: int | str = "W", batch: int | str = "N") -> Path:
    """Write the controlled ONNX model (needs the onnx package) and return its path; integer
    ``height`` / ``width`` give a model of that fixed input size, an integer ``batch`` one of that
    fixed batch size."""
    import onnx
    from onnx import TensorProto, helper

    def scalar(name, value):
        return helper.make_tensor(name, TensorProto.FLOAT, [], [value])

    nodes = [
        helper.make_node("Slice", ["rgbd", "one", "two", "one"], ["red"]),
        helper.make_node("Sub", ["red", "offset"], ["shifted"]),
        helper.make_node("Mul", ["shifted", "gain"], ["logits"]),
        helper.make_node("Sigmoid", ["logits"], ["q"]),
        helper.make_node("Mul", ["red", "zero"], ["zeros"]),
        helper.make_node("Add", ["zeros", "cos_value"], ["cos2"]),
        helper.make_node("Add", ["zeros", "sin_value"], ["sin2"]),
        helper.make_node("Add", ["zeros", "width_value"], ["width"]),
    ]
    initialisers = [
        helper.make_tensor("one", TensorProto.INT64, [1], [1]),
        helper.make_tensor("two", TensorProto.INT64, [1], [2]),
        scalar("offset", 0.25), scalar("gain", 20.0), scalar("zero", 0.0),
        scalar("cos_value", math.cos(2 * MODEL_ANGLE)), scalar("sin_value", math.sin(2 * MODEL_ANGLE)),
        scalar("width_value", MODEL_WIDTH),
    ]
    dims = [batch, 1, height, width]
    graph = helper.make_graph(
        nodes, "controlled",
        [helper.make_tensor_value_info("rgbd", TensorProto.FLOAT, [batch, 4, height, width])],
        [helper.make_tensor_value_info(name, TensorProto.FLOAT, dims) for name in ("q", "cos2", "sin2", "width")],
        initialisers,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="cffgn-tests")
    model.ir_version = 8
    helper.set_model_props(model, {"name": "controlled-test-model", "version": "0", "width_scale": "150.0",
                                   "architecture": "test"})
    onnx.checker.check_model(model)
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(model, str(path))
    return path


def controlled_model_path(directory: Path) -> Path:
    given = os.environ.get(TEST_MODEL_ENV)
    if given:
        return Path(given)
    return build_controlled_model(directory / "controlled.onnx")


def disc_scene(width=640, height=480, centre=(400, 260), radius=14, table=0.8, top=0.75):
    """A dark table with a bright disc (the 'object') at ``centre``; depth in metres."""
    rgb = np.full((height, width, 3), 30, np.uint8)
    cv2.circle(rgb, centre, radius, (255, 255, 255), -1)
    depth = np.full((height, width), table, np.float32)
    cv2.circle(depth, centre, radius, top, -1)
    return rgb, depth


png = encode_rgb


def jpeg(rgb: np.ndarray) -> bytes:
    return encode_rgb(rgb, ".jpg", (cv2.IMWRITE_JPEG_QUALITY, 95))


def depth_png(depth_m: np.ndarray, scale: float = DEFAULT_DEPTH_SCALE) -> bytes:
    return encode_depth_png(depth_m, scale)


def depth_tiff(depth_m: np.ndarray) -> bytes:
    return cv2.imencode(".tiff", depth_m.astype(np.float32))[1].tobytes()


def npy(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array)
    return buffer.getvalue()


def metric_value(text: str, name: str) -> float:
    """The value of the unlabelled series ``name`` in Prometheus text ``text``."""
    return float(next(line.split()[-1] for line in text.splitlines() if line.startswith(name + " ")))


def decode_map(maps: dict, name: str) -> np.ndarray:
    """What a client does with numpy alone."""
    import base64

    return np.frombuffer(base64.b64decode(maps[name]), dtype=maps["dtype"]).reshape(maps["shape"])
