"""`python -m bench` end to end in its smallest form (so that it keeps working as the service
changes), and the target arithmetic on hand-made numbers."""
from __future__ import annotations

import json
import re
import subprocess
import sys

import cv2

from bench.report import targets
from tests.support.paths import REPO_ROOT
from tests.support.reliability import service_model


def _model_result(arch: str, threads: int, median_ms: float, runtime: str = "onnxruntime") -> dict:
    return {"arch": arch, "runtime": runtime, "threads": threads, "batch1": {"median_ms": median_ms},
            "batch1_per_s": 1000.0 / median_ms}


def _run(kind: str, checks: bool, concurrency: int, median_ms: float, per_s: float) -> dict:
    return {"input": kind, "maps": "none", "checks": checks, "concurrency": concurrency,
            "latency": {"median_ms": median_ms}, "per_s": per_s}


def _http(threads: int, sequential_ms: float, c4_per_s: float) -> dict:
    # The PNG runs and the raw runs with the checks are faster here, to show that only the fast
    # path (raw frames, checks off) counts.
    return {"threads": threads, "runs": [
        _run("png+png16", True, 1, 1.0, 1000.0), _run("png+png16", True, 4, 1.0, 4000.0),
        _run("raw", True, 1, 1.0, 1000.0), _run("raw", True, 4, 1.0, 4000.0),
        _run("raw", False, 1, sequential_ms, 1000 / sequential_ms), _run("raw", False, 4, 4 * sequential_ms, c4_per_s),
        {**_run("raw", False, 1, 1.0, 1000.0), "client": "socket"},  # the server's share alone: not a target
    ]}


def test_targets_hold_or_not_by_their_limits():
    models = [_model_result("cffgn", 1, 10.0), _model_result("ggcnn", 1, 61.0),
              _model_result("cffgn", 2, 10.0), _model_result("ggcnn", 2, 55.0)]
    found = targets(models, _http(1, sequential_ms=15.0, c4_per_s=49.0), (1, 2))
    assert [t["holds"] for t in found] == [True, False, True, False]
    assert abs(found[0]["value"] - 10 / 61) < 1e-9     # under 1/6
    assert abs(found[2]["value"] - 1.5) < 1e-9          # 15 ms over 10 ms: exactly at the limit holds
    assert abs(found[3]["value"] - 0.49) < 1e-9         # 49 req/s over 100 img/s: under 0.5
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
    assert [(p["input"], p["maps"], p["checks"], p["rotations"], p["roi"]) for p in report["pipeline"]] == [
        ("png+png16", "none", True, 1, "centre"), ("png+png16", "float16-base64", True, 1, "centre"),
        ("jpeg+png16", "none", True, 1, "centre"), ("raw", "none", True, 1, "centre"),
        ("raw", "none", False, 1, "centre"), ("raw", "none", True, 4, "centre"), ("raw", "none", True, 1, "auto"),
        ("raw", "none", True, 4, "peak (default)"),  # a 224 window: turned
        ("raw+camera", "none", True, 4, "auto (default with intrinsics)")]  # the box turned: at most 256 px
    camera = report["pipeline"][-1]
    assert camera["network_size"] != 224 and camera["network_size"] % 32 == 0  # size=auto, not the default 224
    for row in report["pipeline"]:
        assert row["stages"]["total"]["median_ms"] >= row["stages"]["inference"]["median_ms"] > 0
        assert row["page_faults"] >= 0
    raw = {p["checks"]: p for p in report["pipeline"]
           if p["input"] == "raw" and p["rotations"] == 1 and p["roi"] == "centre"}
    png = report["pipeline"][0]
    assert raw[True]["stages"]["decode"]["median_ms"] < png["stages"]["decode"]["median_ms"]
    runs = report["http"]["runs"]
    assert [(r["input"], r["maps"], r["checks"], r["concurrency"], r["client"]) for r in runs] == [
        *(("png+png16", m, True, c, "httpx") for m in ("none", "float16-base64") for c in (1, 4, 16)),
        ("raw", "none", True, 1, "httpx"), ("raw", "none", True, 4, "httpx"), ("raw", "none", False, 1, "httpx"),
        ("raw", "none", False, 4, "httpx"), ("jpeg+png16", "none", True, 1, "httpx"),
        ("v2-binary", "none", False, 1, "httpx"), ("v2-binary", "none", False, 4, "httpx"),
        ("raw", "none", False, 1, "socket")]
    assert all(r["errors"] == 0 and r["requests"] > 0 for r in runs), runs
    # The server's own cost per request, from /proc: some CPU, and a count of the pages it faulted in.
    assert all(r["server_cpu_ms"] > 0 and r["server_faults"] >= 0 for r in runs), runs
    assert "server page faults / request" in result.stdout
    assert report["models"][0].startswith(f"cffgn: {model.path.name} (")  # the file, not a machine path
    assert "### Targets" in result.stdout and "| cffgn | onnxruntime | 1 |" in result.stdout
    plot = cv2.imread(str(out.with_suffix(".png")))
    assert plot is not None and plot.shape[1] > 1000


def test_interleaved_samples_alternate_the_models_round_by_round():
    # A machine that slows down half way must slow every model alike: the calls alternate in
    # rounds, each call gets its runs (a remainder spread over the first rounds), warm-ups apart.
    from bench.model_bench import interleaved_samples

    order = []
    calls = [lambda: order.append("a"), lambda: order.append("b")]
    samples = interleaved_samples(calls, runs=7, warmup=2, rounds=3)
    assert [len(s) for s in samples] == [7, 7] and all(t >= 0 for s in samples for t in s)
    assert order == ["a", "a", "b", "b"] + ["a"] * 3 + ["b"] * 3 + ["a"] * 2 + ["b"] * 2 + ["a"] * 2 + ["b"] * 2
    assert [len(s) for s in interleaved_samples(calls, runs=2, warmup=0, rounds=10)] == [2, 2]  # rounds <= runs
    # Settling: untimed calls at each round's start, for at least that long, not counted as runs.
    order.clear()
    samples = interleaved_samples(calls, runs=2, warmup=0, rounds=2, settle_s=0.01)
    assert [len(s) for s in samples] == [2, 2] and order.count("a") > 2 and order.count("b") > 2


def test_the_connection_flood_reports_health_sockets_and_memory():
    run = subprocess.run([sys.executable, "-m", "bench.connections", "40", "--keep-alive-timeout", "30"], cwd=REPO_ROOT,
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr[-2000:]
    found = re.fullmatch(r"40 idle connections opened in [\d.]+ s \(0 not opened\); GET /health 200 after [\d.]+ s; "
                         r"the server holds (\d+) sockets, \d+ -> \d+ MiB\n", run.stdout)
    assert found, run.stdout
    assert int(found[1]) >= 40  # all 40 held open (the keep-alive timeout is far off)
    refused = subprocess.run([sys.executable, "-m", "bench.connections", "0"], cwd=REPO_ROOT, capture_output=True,
                             text=True, timeout=60)
    assert refused.returncode == 2 and "count must be at least 1" in refused.stderr
