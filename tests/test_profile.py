"""`python -m export.profile` on a tiny model: onnxruntime's kernel events summed per operator and
node, the graph optimisation levels timed, the Markdown written; bad arguments are refused."""
from __future__ import annotations

from export.profile import LEVELS, kernel_events, kernel_table, main
from tests.support.service import build_controlled_model


def test_kernel_table_sums_the_timed_runs(tmp_path):
    model = build_controlled_model(tmp_path / "controlled.onnx")
    events, wall = kernel_events(model, threads=1, runs=4, size=64)
    assert wall > 0
    runs = 4
    table = kernel_table(events, runs)
    # Only the timed runs' kernels: the same nodes each run, none of the warm-up's.
    nodes = {e["name"] for e in events}
    assert len(events) == runs * len(nodes)
    assert abs(sum(r["ms"] for r in table["ops"]) - table["kernel_ms"]) < 1e-9
    assert abs(sum(r["share"] for r in table["ops"]) - 1.0) < 1e-9
    assert [r["ms"] for r in table["ops"]] == sorted((r["ms"] for r in table["ops"]), reverse=True)
    assert {"Slice", "Sigmoid"} <= {r["op"] for r in table["ops"]}


def test_main_writes_the_markdown_and_refuses_bad_arguments(tmp_path, capsys):
    model = build_controlled_model(tmp_path / "controlled.onnx")
    out = tmp_path / "profile.md"
    assert main(["--model", str(model), "--runs", "3", "--out", str(out)]) == 0
    text = out.read_text()
    assert "| operator | ms per run | share |" in text and "| Sigmoid |" in text
    assert all(f"| {level} |" in text for level in LEVELS)
    assert main(["--model", str(tmp_path / "missing.onnx")]) == 2
    assert main(["--model", str(model), "--runs", "0"]) == 2
    assert "must be positive" in capsys.readouterr().err
