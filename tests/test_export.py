"""ONNX export: the file, its metadata, parity with PyTorch, every architecture, and that the
service serves what the export writes."""
from __future__ import annotations

import hashlib
import json

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from fastapi.testclient import TestClient

from export.__main__ import main as export_main
from export.onnx_export import (INPUT_NAME, OUTPUT_NAMES, ParityError, check_parity, export_onnx, model_metadata,
                                parity_inputs)
from training.checkpoint import save_checkpoint
from training.model import ARCHITECTURES, build_model, count_parameters

METADATA_KEYS = {"name", "version", "architecture", "parameters", "width_scale", "input_channels",
                 "input_normalisation", "training_data", "weights_sha256"}


@pytest.fixture(scope="module")
def exported_cffgn(tmp_path_factory):
    """`python -m export --arch cffgn --out ...` (the full CLI, parity on all four shapes)."""
    out = tmp_path_factory.mktemp("export") / "fresh-cffgn.onnx"
    code = export_main(["--arch", "cffgn", "--out", str(out)])
    assert code == 0
    return out


def _metadata(path) -> dict:
    return {p.key: p.value for p in onnx.load(str(path)).metadata_props}


def test_cli_exports_one_checked_file_with_dynamic_input(exported_cffgn, capsys):
    model = onnx.load(str(exported_cffgn))
    onnx.checker.check_model(model, full_check=True)
    assert [f.name for f in exported_cffgn.parent.iterdir()] == [exported_cffgn.name]  # no external data
    assert all(t.data_location != onnx.TensorProto.EXTERNAL for t in model.graph.initializer)
    (graph_input,) = model.graph.input
    assert graph_input.name == INPUT_NAME
    dims = graph_input.type.tensor_type.shape.dim
    assert [d.dim_param or d.dim_value for d in dims] == ["N", 4, "H", "W"]
    assert [o.name for o in model.graph.output] == list(OUTPUT_NAMES)
    metadata = _metadata(exported_cffgn)
    assert METADATA_KEYS <= set(metadata)
    assert metadata["architecture"] == "cffgn"
    torch.manual_seed(0)
    assert int(metadata["parameters"]) == count_parameters(build_model("cffgn"))
    assert metadata["width_scale"] == "150.0"
    assert metadata["input_channels"] == "depth,r,g,b"
    assert metadata["weights_sha256"].startswith("none")
    assert metadata["name"] == "fresh-cffgn"


def test_exported_model_runs_any_batch_and_size(exported_cffgn):
    session = ort.InferenceSession(str(exported_cffgn), providers=["CPUExecutionProvider"])
    for batch, height, width in [(1, 224, 224), (3, 96, 160), (2, 480, 640)]:
        outputs = session.run(None, {INPUT_NAME: parity_inputs(batch, height, width)})
        assert [o.shape for o in outputs] == [(batch, 1, height, width)] * 4
        q, cos2, sin2, opening = outputs
        assert q.min() >= 0 and q.max() <= 1 and opening.min() >= 0 and opening.max() <= 1
        assert np.abs(cos2).max() <= 1 and np.abs(sin2).max() <= 1


def test_checkpoint_export_records_its_weights_and_matches_torch(tmp_path, capsys):
    torch.manual_seed(3)
    model = build_model("baseline")
    config = {"arch": "baseline", "input_size": 224, "normalisation": "as grasp.inputs.make_input",
              "data": ["cornell:data/synthetic"]}
    pt_path, _ = save_checkpoint(tmp_path / "trained", model, config)
    out = tmp_path / "trained.onnx"
    assert export_main(["--weights", str(pt_path), "--out", str(out), "--name", "baseline-test"]) == 0
    printed = capsys.readouterr().out
    assert printed.count("parity batch") == 4 and "largest absolute difference" in printed
    metadata = _metadata(out)
    assert metadata["weights_sha256"] == hashlib.sha256(pt_path.read_bytes()).hexdigest()
    assert metadata["version"] == metadata["weights_sha256"][:12]
    assert metadata["training_data"] == "cornell:data/synthetic"
    assert metadata["name"] == "baseline-test"
    assert json.loads(metadata["checkpoint_config"])["arch"] == "baseline"
    session = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    x = parity_inputs(2, 128, 96, seed=5)
    with torch.no_grad():
        expected = [t.numpy() for t in model.eval()(torch.from_numpy(x))]
    for e, g in zip(expected, session.run(list(OUTPUT_NAMES), {INPUT_NAME: x})):
        np.testing.assert_allclose(g, e, atol=1e-4)


@pytest.mark.parametrize("arch", sorted(ARCHITECTURES))
def test_every_architecture_exports_fresh(arch, tmp_path):
    torch.manual_seed(0)
    model = build_model(arch).eval()
    out = export_onnx(model, tmp_path / f"{arch}.onnx", model_metadata(model, arch, arch, None, None))
    (result,) = check_parity(model, out, cases=((1, 64, 96),))
    assert result.max_abs_diff <= 1e-4


def test_parity_check_fails_on_a_different_model(exported_cffgn):
    torch.manual_seed(1)  # other weights than the exported ones
    other = build_model("cffgn")
    with pytest.raises(ParityError, match="differ by more than"):
        check_parity(other, exported_cffgn, cases=((1, 64, 64),))
    torch.manual_seed(0)
    same = build_model("cffgn")
    with pytest.raises(ParityError):  # the threshold is applied: nothing is exactly equal
        check_parity(same, exported_cffgn, cases=((1, 64, 64),), tolerance=0.0)


def test_parity_check_fails_on_a_nan_in_any_output_and_any_case(exported_cffgn):
    torch.manual_seed(0)
    same = build_model("cffgn").eval()

    class NaNSin2AtTheSecondSize(torch.nn.Module):  # NaN neither in the first output nor the first case
        def forward(self, x):
            q, cos2, sin2, width = same(x)
            return q, cos2, (sin2 * float("nan") if x.shape[-1] == 96 else sin2), width

    with pytest.raises(ParityError, match="nan"):
        check_parity(NaNSin2AtTheSecondSize(), exported_cffgn, cases=((1, 64, 64), (1, 64, 96)))


def test_cli_errors_are_clear(tmp_path, capsys):
    assert export_main(["--weights", str(tmp_path / "none.pt"), "--out", str(tmp_path / "a.onnx")]) == 2
    assert "not found" in capsys.readouterr().err
    assert export_main(["--arch", "no-such-net", "--out", str(tmp_path / "a.onnx")]) == 2
    assert "unknown architecture" in capsys.readouterr().err
    assert export_main(["--arch", "cffgn", "--out", str(tmp_path / "a.txt")]) == 2
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(SystemExit):
        export_main(["--out", str(tmp_path / "a.onnx")])  # neither --weights nor --arch


def test_service_serves_the_exported_model(exported_cffgn, sample_data):
    from service.app import create_app
    from service.settings import Settings

    cornell = sample_data / "cornell" / "01"
    files = {"rgb": ("rgb.png", (cornell / "pcd0100r.png").read_bytes()),
             "depth": ("depth.tiff", (cornell / "pcd0100d.tiff").read_bytes())}
    with TestClient(create_app(Settings(model_path=exported_cffgn, threads=1))) as client:
        model = client.get("/model").json()
        assert model["metadata"]["architecture"] == "cffgn"
        assert model["sha256"] == hashlib.sha256(exported_cffgn.read_bytes()).hexdigest()
        response = client.post("/grasp", files=files, params={"top_k": 3, "size": 320, "roi": "160,100,320,280"})
    assert response.status_code == 200, response.text
    result = response.json()
    assert result["maps"]["shape"] == [280, 320]
    for grasp in result["grasps"]:  # an untrained net may find none; any it finds lie in the ROI
        assert 160 <= grasp["x"] <= 480 and 100 <= grasp["y"] <= 380


def test_int8_reports_accuracy_and_speed_and_keeps_it_only_where_faster(exported_cffgn, sample_data, capsys):
    from export.quantize import quantize_report

    int8 = exported_cffgn.with_name(exported_cffgn.stem + ".int8.onnx")
    int8.write_bytes(b"an int8 file of earlier weights")  # must not survive this export
    code = quantize_report(exported_cffgn, [f"cornell:{sample_data / 'cornell'}"], threads=1)
    printed = capsys.readouterr().out
    assert code == 0, printed
    assert "int8: accuracy" in printed and "change" in printed
    speedup = float(printed.split("speed-up x")[1].split()[0])
    assert int8.exists() == (speedup > 1.0)
    if int8.exists():
        metadata = _metadata(int8)
        assert metadata["architecture"] == "cffgn" and "int8" in metadata["quantisation"]
    else:
        assert "not faster on this CPU" in printed
    assert quantize_report(exported_cffgn, []) == 2
