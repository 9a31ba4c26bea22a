"""`python -m export.profile [--model FILE.onnx] [--threads 1] [--runs 200]` (`make profile`).

Where onnxruntime spends a batch-1 inference: the session runs with ``enable_profiling`` at the
service's settings, and the kernel events of the timed runs are summed per operator type and per
node. Writes a Markdown table (the top operators and nodes by time, share of the total) to
``bench/results/profile-<model>.md`` and prints it. Beside it, the batch-1 median at each graph
optimisation level, measured in the same run, to show what the optimiser buys.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
from collections import defaultdict
from pathlib import Path

import numpy as np
import onnxruntime as ort

from grasp.timing import median_ms
from grasp.constants import CHANNELS, CROP_SIZE

REPO_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_MODEL = REPO_ROOT / "models" / "cffgn-synthetic.onnx"  # the shipped model; export never imports the service
RESULTS = REPO_ROOT / "bench" / "results"
LEVELS = ("ORT_DISABLE_ALL", "ORT_ENABLE_BASIC", "ORT_ENABLE_EXTENDED", "ORT_ENABLE_LAYOUT", "ORT_ENABLE_ALL")
WARMUP = 10


def session_options(threads: int, level: str = "ORT_ENABLE_ALL") -> ort.SessionOptions:
    """The service's session settings (see ``service.runner.GraspRunner``) at ``level``."""
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    options.graph_optimization_level = getattr(ort.GraphOptimizationLevel, level)
    return options


def _input(size: int) -> np.ndarray:
    return np.random.default_rng(0).uniform(-0.5, 0.5, (1, len(CHANNELS), size, size)).astype(np.float32)


def kernel_events(model: Path, threads: int, runs: int, size: int = CROP_SIZE) -> tuple[list[dict], float]:
    """The profiler's kernel events of ``runs`` inferences (after the warm-up) and their median wall ms."""
    with tempfile.TemporaryDirectory(prefix="cffgn-profile-") as scratch:
        options = session_options(threads)
        options.enable_profiling = True
        options.profile_file_prefix = str(Path(scratch) / "ort")
        session = ort.InferenceSession(str(model), sess_options=options, providers=["CPUExecutionProvider"])
        feed = {session.get_inputs()[0].name: _input(size)}
        wall = median_ms(lambda: session.run(None, feed), runs, WARMUP)
        trace = json.loads(Path(session.end_profiling()).read_text())
    kernels = [e for e in trace if e.get("cat") == "Node" and e.get("name", "").endswith("_kernel_time")]
    # The warm-up runs come first; keep the kernels of the timed runs only.
    per_run = len(kernels) // (runs + WARMUP)
    return kernels[per_run * WARMUP:], wall


def kernel_table(events: list[dict], runs: int, top: int = 12) -> dict:
    """Milliseconds per run by operator type and by node, largest first."""
    by_op: dict[str, float] = defaultdict(float)
    by_node: dict[tuple[str, str], float] = defaultdict(float)
    for event in events:
        op = event["args"].get("op_name", "?")
        by_op[op] += event["dur"] / 1000 / runs
        by_node[(event["name"].removesuffix("_kernel_time"), op)] += event["dur"] / 1000 / runs
    total = sum(by_op.values())
    return {"kernel_ms": total,
            "ops": [{"op": op, "ms": ms, "share": ms / total} for op, ms in sorted(by_op.items(), key=lambda x: -x[1])],
            "nodes": [{"node": node, "op": op, "ms": ms, "share": ms / total}
                      for (node, op), ms in sorted(by_node.items(), key=lambda x: -x[1])[:top]]}


def level_latencies(model: Path, threads: int, runs: int, size: int = CROP_SIZE) -> dict[str, float]:
    feed_input = _input(size)
    latencies = {}
    for level in LEVELS:
        session = ort.InferenceSession(str(model), sess_options=session_options(threads, level),
                                       providers=["CPUExecutionProvider"])
        feed = {session.get_inputs()[0].name: feed_input}
        latencies[level] = median_ms(lambda: session.run(None, feed), runs, WARMUP)
    return latencies


def markdown(model: Path, threads: int, runs: int, table: dict, wall: float, levels: dict[str, float]) -> str:
    lines = [f"## onnxruntime profile: {model.name}, batch 1, {CROP_SIZE} x {CROP_SIZE}, {threads} thread(s), "
             f"{runs} runs", "",
             f"Median wall time {wall:.2f} ms; kernels {table['kernel_ms']:.2f} ms per run.", "",
             "| operator | ms per run | share |", "|---|---|---|"]
    lines += [f"| {r['op']} | {r['ms']:.3f} | {100 * r['share']:.1f} % |" for r in table["ops"]]
    lines += ["", "| node (top by time) | operator | ms per run | share |", "|---|---|---|---|"]
    lines += [f"| {r['node']} | {r['op']} | {r['ms']:.3f} | {100 * r['share']:.1f} % |" for r in table["nodes"]]
    lines += ["", "| graph optimisation level | batch-1 median ms |", "|---|---|"]
    lines += [f"| {level} | {ms:.2f} |" for level, ms in levels.items()]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m export.profile", description=__doc__.split("\n\n")[1])
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL, help="the ONNX model (default: the shipped one)")
    parser.add_argument("--threads", type=int, default=1, help="intra-op threads (default 1)")
    parser.add_argument("--runs", type=int, default=200, help="timed inferences (default 200)")
    parser.add_argument("--out", type=Path, help="Markdown file (default bench/results/profile-<model>.md)")
    args = parser.parse_args(argv)
    if not args.model.is_file():
        print(f"error: --model {args.model} does not exist", file=sys.stderr)
        return 2
    if args.threads < 1 or args.runs < 1:
        print("error: --threads and --runs must be positive", file=sys.stderr)
        return 2
    events, wall = kernel_events(args.model, args.threads, args.runs)
    text = markdown(args.model, args.threads, args.runs, kernel_table(events, args.runs), wall,
                    level_latencies(args.model, args.threads, args.runs))
    out = args.out or RESULTS / f"profile-{args.model.stem}.md"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(text)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
