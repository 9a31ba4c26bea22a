"""`python -m bench` end to end in its smallest form (so that it keeps working as the service
changes), and the target arithmetic on hand-made numbers."""
from __future__ import annotations

import json
import subprocess
import sys

import cv2

from bench.report import targets
from tests.support.paths import REPO_ROOT
from tests.support.reliability import service_model


def _model_result(arch: str, threads: int, median_ms: float, runtime: str = "onnxruntime") -> dict:
    return {"arch": arch, "runtime": runtime, "threads": threads, "batch1": {"median_ms": median_ms},
            "batch1_per_s": 1000.0 / median_ms}


def _http(threads: int, sequential_ms: float, c4_per_s: float) -> dict:
    return {"threads": threads, "runs": [
        {"maps": "none", "concurrency": 1, "latency": {"median_ms": sequential_ms}, "per_s": 1000 / sequential_ms},
        {"maps": "none", "concurrency": 4, "latency": {"median_ms": 4 * sequential_ms}, "per_s": c4_per_s},
    ]}


def test_targets_hold_or_not_by_their_limits():
    models = [_model_result("cffgn", 1, 10.0), _model_result("ggcnn", 1, 31.0),
              _model_result("cffgn", 2, 10.0), _model_result("ggcnn", 2, 29.0)]
    found = targets(models, _http(1, sequential_ms=15.0, c4_per_s=79.0), (1, 2))
    assert [t["holds"] for t in found] == [True, False, True, False]
    assert abs(found[0]["value"] - 10 / 31) < 1e-9
    assert abs(found[2]["value"] - 1.5) < 1e-9          # 15 ms over 10 ms: exactly at the limit holds
    assert abs(found[3]["value"] - 0.79) < 1e-9         # 79 req/s over 100 img/s: under 0.8
    # Without the references or the HTTP part, the targets say so instead of guessing.
    missing = targets([_model_result("cffgn", 1, 10.0)], None, (1,))
    assert [t["holds"] for t in missing] == [None, None, None]


def test_quick_bench_writes_tables_json_and_plot(tmp_path_factory, tmp_path):
    model = service_model(tmp_path_factory)
    out = tmp_path / "bench.json"
    command = [sys.executable, "-m", "bench", "--quick", "--model", str(model.path), "--references", "",
               "--threads", "1", "--runs", "3", "--http-seconds", "0.5", "--out", str(out)]
    result = subprocess.run(command, cwd=REPO_ROOT, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    report = json.loads(out.read_text())
    assert report["machine"]["nproc"] >= 1 and report["machine"]["cpu_model"]
    assert {(r["arch"], r["runtime"]) for r in report["model_only"]} == {("cffgn", "onnxruntime"),
                                                                        ("cffgn", "pytorch-eager")}
    for row in report["model_only"]:
        assert row["batch1"]["n"] == 3 and row["batch1"]["median_ms"] > 0 and row["macs"] > 0
    assert [p["maps"] for p in report["pipeline"]] == ["none", "float16-base64"]
    runs = report["http"]["runs"]
    assert [(r["maps"], r["concurrency"]) for r in runs] == [(m, c) for m in ("none", "float16-base64")
                                                            for c in (1, 4, 16)]
    assert all(r["errors"] == 0 and r["requests"] > 0 for r in runs), runs
    assert str(model.path) in report["models"][0]
    assert "### Targets" in result.stdout and "| cffgn | onnxruntime | 1 |" in result.stdout
    plot = cv2.imread(str(out.with_suffix(".png")))
    assert plot is not None and plot.shape[1] > 1000
