"""Optional int8: onnxruntime static quantisation (QDQ, per-channel weights) calibrated on dataset
images, kept only where it is faster on this CPU and loses at most one point of accuracy.

Accuracy is the rectangle metric (grasp.metric.grasp_success of the top-1 grasp) over the
calibration datasets' views (the crops training uses); speed is the median onnxruntime latency at
1 x 4 x 224 x 224. The int8 model is written beside the fp32 one as FILE.int8.onnx.
"""
from __future__ import annotations

import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static

from grasp.timing import median_ms
from export.onnx_export import INPUT_NAME, OUTPUT_NAMES
from grasp.constants import CROP_SIZE
from grasp.inputs import make_input
from grasp.maps import GraspMaps, decode
from grasp.metric import grasp_success

MAX_ACCURACY_LOSS = 1.0     # percentage points
MAX_IMAGES = 200            # evaluated at most; every other one also calibrates
LATENCY_RUNS = 30


@dataclass(frozen=True)
class LabelledInput:
    tensor: np.ndarray  # 4 x H x W
    grasps: list        # ground truth in the tensor's pixels


def load_labelled_inputs(sources: list[str], limit: int = MAX_IMAGES) -> list[LabelledInput]:
    """Test-mode views of each ``kind:path`` (or ``path``, Cornell format) dataset, as network inputs."""
    from training.data.torch_dataset import GraspTorchDataset
    from training.sources import CROP, open_source

    items: list[LabelledInput] = []
    for source in sources:
        kind, _, root = str(source).rpartition(":") if ":" in str(source) else ("", "", str(source))
        kind = kind or "cornell"
        dataset = GraspTorchDataset(open_source(kind, root), crop=CROP[kind], size=CROP_SIZE)
        for i in range(min(len(dataset), limit - len(items))):
            view = dataset.view(i, augmented=False)
            items.append(LabelledInput(make_input(view.rgb, view.depth), list(view.grasps)))
    return items


class _Calibration(CalibrationDataReader):
    def __init__(self, inputs: list[LabelledInput]):
        self._batches = iter([{INPUT_NAME: item.tensor[None]} for item in inputs])

    def get_next(self):
        return next(self._batches, None)


def _session(path: Path, threads: int) -> ort.InferenceSession:
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    return ort.InferenceSession(str(path), sess_options=options, providers=["CPUExecutionProvider"])


def accuracy(session: ort.InferenceSession, items: list[LabelledInput]) -> float:
    """Percentage of items whose top-1 grasp matches a ground-truth rectangle."""
    hits = 0
    for item in items:
        outputs = session.run(list(OUTPUT_NAMES), {INPUT_NAME: item.tensor[None]})
        found = decode(GraspMaps.from_array(outputs), top_k=1)
        hits += bool(found) and grasp_success(found[0], item.grasps)
    return 100.0 * hits / len(items)


def latency_ms(session: ort.InferenceSession, size: int = CROP_SIZE, runs: int = LATENCY_RUNS) -> float:
    x = np.zeros((1, 4, size, size), np.float32)
    return median_ms(lambda: session.run(None, {INPUT_NAME: x}), runs)


def quantize_model(fp32_path: Path, out: Path, calibration: list[LabelledInput]) -> Path:
    quantize_static(str(fp32_path), str(out), _Calibration(calibration), quant_format=QuantFormat.QDQ,
                    per_channel=True, activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8)
    return out


def _annotate(path: Path, properties: dict[str, str]) -> None:
    model = onnx.load(str(path))
    existing = {p.key: p.value for p in model.metadata_props}
    del model.metadata_props[:]
    onnx.helper.set_model_props(model, {**existing, **properties})
    onnx.checker.check_model(model)
    onnx.save(model, str(path), save_as_external_data=False)


def quantize_report(fp32_path: Path, sources: list, threads: int = 0) -> int:
    """Quantise ``fp32_path`` and print the accuracy change and speed-up; 0 kept or not faster, 1 refused."""
    fp32_path = Path(fp32_path)
    out = fp32_path.with_name(fp32_path.stem + ".int8.onnx")
    if not sources:
        print("error: --int8 needs --calibration DATASET (kind:path, e.g. cornell:data/cornell)", file=sys.stderr)
        return 2
    try:
        items = load_labelled_inputs([str(s) for s in sources])
    except (ValueError, FileNotFoundError) as error:
        print(f"error: calibration data: {error}", file=sys.stderr)
        return 2
    if not items:
        print("error: the calibration datasets hold no image", file=sys.stderr)
        return 2
    calibration = items[::2]
    out.unlink(missing_ok=True)  # an int8 file of earlier weights must not stay beside these
    with tempfile.TemporaryDirectory(dir=out.parent) as scratch:
        candidate = quantize_model(fp32_path, Path(scratch) / out.name, calibration)
        fp32, int8 = _session(fp32_path, threads), _session(candidate, threads)
        accuracy_fp32, accuracy_int8 = accuracy(fp32, items), accuracy(int8, items)
        latency_fp32, latency_int8 = latency_ms(fp32), latency_ms(int8)
        speedup = latency_fp32 / latency_int8
        loss = accuracy_fp32 - accuracy_int8
        print(f"int8: calibrated on {len(calibration)} images, evaluated on {len(items)}")
        print(f"int8: accuracy {accuracy_fp32:.1f} % (fp32) -> {accuracy_int8:.1f} % (int8), change {-loss:+.1f} points")
        print(f"int8: latency at 224 x 224 {latency_fp32:.2f} ms (fp32) -> {latency_int8:.2f} ms (int8), "
              f"speed-up x{speedup:.2f}")
        if loss > MAX_ACCURACY_LOSS:
            print(f"error: int8 refused: it loses {loss:.1f} points of accuracy (at most {MAX_ACCURACY_LOSS:g})",
                  file=sys.stderr)
            return 1
        if speedup <= 1.0:
            print("int8: not faster on this CPU; not written")
            return 0
        _annotate(candidate, {"quantisation": "int8 static QDQ, per-channel weights",
                              "int8_accuracy_points": f"{accuracy_int8:.1f} (fp32 {accuracy_fp32:.1f})",
                              "int8_speedup": f"{speedup:.2f}"})
        candidate.replace(out)
    print(f"int8: wrote {out}")
    return 0
