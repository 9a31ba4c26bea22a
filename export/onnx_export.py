"""PyTorch grasp network -> one self-contained ONNX file, with metadata and a parity check.

The graph has one input ``rgbd`` (N x 4 x H x W, all three dynamic) and the outputs ``q``,
``cos2``, ``sin2``, ``width`` (N x 1 x H x W). Metadata properties say what the model is and how
its input must be built, so the service needs nothing but the file.
"""
from __future__ import annotations

import json
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import torch
from torch import nn

from grasp.constants import CHANNELS, CROP_SIZE, SIZE_MULTIPLE, WIDTH_SCALE
from grasp.inputs import NORMALISATION
from grasp.maps import MAP_NAMES
from export.fold import fold_heads
from training.model import count_parameters

INPUT_NAME = "rgbd"
OUTPUT_NAMES = MAP_NAMES  # the graph's outputs are the grasp maps, in their order
OPSET = 18
PARITY_TOLERANCE = 1e-4
PARITY_CASES = ((1, 224, 224), (4, 224, 224), (1, 480, 640), (4, 480, 640))  # (batch, height, width)


class ParityError(RuntimeError):
    """ONNX Runtime and PyTorch disagree by more than the tolerance."""


@dataclass(frozen=True)
class ParityResult:
    batch: int
    height: int
    width: int
    max_abs_diff: float

    def __str__(self) -> str:
        return f"batch {self.batch} at {self.height} x {self.width}: max |onnx - torch| = {self.max_abs_diff:.2e}"


def model_metadata(model: nn.Module, arch: str, name: str, config: dict | None, weights_sha256: str | None) -> dict:
    """The ONNX metadata properties (all strings)."""
    config = config or {}
    data = config.get("data")
    training_data = ", ".join(data) if isinstance(data, list) else str(data) if data else "none (untrained)"
    metadata = {
        "name": name,
        "version": (weights_sha256 or "untrained")[:12],
        "architecture": arch,
        "parameters": str(count_parameters(model)),
        "width_scale": str(float(config.get("width_scale", WIDTH_SCALE))),
        "input_name": INPUT_NAME,
        "input_channels": ",".join(CHANNELS),
        "input_normalisation": config.get("normalisation", NORMALISATION),
        "input_size": str(config.get("input_size", CROP_SIZE)),
        "size_multiple": str(SIZE_MULTIPLE),
        "outputs": ",".join(OUTPUT_NAMES),
        "training_data": training_data,
        "weights_sha256": weights_sha256 or "none (freshly initialised)",
        "torch_version": torch.__version__,
    }
    if config:
        metadata["checkpoint_config"] = json.dumps(config, sort_keys=True)
    return metadata


def _export_graph(model: nn.Module, path: Path, opset: int) -> None:
    axes = {0: "N", 2: "H", 3: "W"}
    example = torch.zeros(1, len(CHANNELS), CROP_SIZE, CROP_SIZE)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the exporter's deprecation and tracing notes
        torch.onnx.export(model, (example,), str(path), dynamo=False, opset_version=opset,
                          input_names=[INPUT_NAME], output_names=list(OUTPUT_NAMES),
                          dynamic_axes={INPUT_NAME: axes, **{n: axes for n in OUTPUT_NAMES}})


def export_onnx(model: nn.Module, out: Path, metadata: dict[str, str], opset: int = OPSET) -> Path:
    """Write ``model`` (eval mode) to ``out`` as a single ONNX file with ``metadata``; checks it.
    Replicate-padded heads are written folded below the last resize (export.fold): the same
    outputs, faster; check_parity compares the file with ``model`` as it is."""
    model = model.eval()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out.parent) as scratch:
        raw = Path(scratch) / "raw.onnx"
        _export_graph(fold_heads(model), raw, opset)
        graph = onnx.load(str(raw))
    graph.graph.name = metadata.get("name", "cffgn")
    graph.doc_string = f"{metadata.get('architecture', '')} grasp network: rgbd -> q, cos2, sin2, width"
    del graph.metadata_props[:]
    onnx.helper.set_model_props(graph, metadata)
    onnx.checker.check_model(graph, full_check=True)
    onnx.save(graph, str(out), save_as_external_data=False)
    onnx.checker.check_model(str(out), full_check=True)
    return out


def parity_inputs(batch: int, height: int, width: int, seed: int = 0) -> np.ndarray:
    """Random inputs in the ranges make_input produces (depth in [-1, 1], colour in [-0.5, 0.5])."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-0.5, 0.5, size=(batch, len(CHANNELS), height, width)).astype(np.float32)
    x[:, 0] = rng.uniform(-1, 1, size=(batch, height, width))
    return x


def check_parity(model: nn.Module, onnx_path: Path, cases=PARITY_CASES,
                 tolerance: float = PARITY_TOLERANCE) -> list[ParityResult]:
    """Run PyTorch and ONNX Runtime on the same inputs; ParityError if any output differs by more than ``tolerance``."""
    model = model.eval()
    session = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    results = []
    for batch, height, width in cases:
        x = parity_inputs(batch, height, width)
        with torch.no_grad():
            expected = [t.numpy() for t in model(torch.from_numpy(x))]
        got = session.run(list(OUTPUT_NAMES), {INPUT_NAME: x})
        for name, e, g in zip(OUTPUT_NAMES, expected, got):
            if g.shape != e.shape:
                raise ParityError(f"output {name}: ONNX shape {g.shape} differs from PyTorch {e.shape}")
        # np.max over an array keeps a NaN (Python's max would skip it): a NaN output must fail.
        diff = float(np.max([np.max(np.abs(e - g)) for e, g in zip(expected, got)]))
        results.append(ParityResult(batch, height, width, diff))
    worst = results[int(np.argmax([r.max_abs_diff for r in results]))]  # argmax stops at the first NaN
    if not worst.max_abs_diff <= tolerance:
        raise ParityError(f"ONNX and PyTorch differ by more than {tolerance:g}: {worst}")
    return results
