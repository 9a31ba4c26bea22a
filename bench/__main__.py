"""`python -m bench [--quick]` (`make bench`): model-only, pipeline and HTTP benchmarks on the CPU.

Prints Markdown tables and whether each target holds, writes bench/results/bench-{full,quick}.json
with the same tables as .md and a PNG plot of the latency distributions beside it. CFFGN is the shipped model
(models/cffgn-synthetic.onnx) or, where it is absent, a freshly initialised export; the references
(GG-CNN, GR-ConvNet) are always fresh exports (`python -m export --arch NAME`), cached by the hash
of the code that made them.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

from tqdm import tqdm

from bench.machine import machine_info
from bench.model_bench import ModelBenchConfig, run_model_bench
from bench.models import ModelFile, cached_export, cffgn_model
from bench.report import markdown, plot, targets, write_json
from bench.scene import camera_frame, network_input, request_parts, synthetic_scene
from service.settings import REPO_ROOT

RESULTS = REPO_ROOT / "bench" / "results"
REFERENCES = ("ggcnn", "grconvnet")
FULL = {"runs": 200, "warmup": 10, "batch_seconds": 3.0, "pipeline_runs": 200, "http_seconds": 8.0}
QUICK = {"runs": 30, "warmup": 3, "batch_seconds": 0.5, "pipeline_runs": 30, "http_seconds": 2.0}


def _thread_list(text: str) -> tuple[int, ...]:
    try:
        values = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated thread counts, got {text!r}") from None
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"thread counts must be positive integers, got {text!r}")
    return values


def _positive(kind):
    def parse(text: str):
        value = kind(text)
        if value <= 0:
            raise argparse.ArgumentTypeError(f"must be positive, got {text}")
        return value
    return parse


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m bench", description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true",
                        help=f"short run (batch-1 runs {QUICK['runs']}, {QUICK['http_seconds']:.0f} s per HTTP level)")
    parser.add_argument("--model", type=Path, help="the CFFGN ONNX model (default: the shipped one, else a fresh export)")
    parser.add_argument("--references", default=",".join(REFERENCES),
                        help="reference architectures to compare with, comma-separated ('' for none; default %(default)s)")
    parser.add_argument("--threads", type=_thread_list, default=(1, 2), help="intra-op thread counts (default 1,2)")
    parser.add_argument("--runs", type=_positive(int), help="timed batch-1 runs per model (default 200, quick 30)")
    parser.add_argument("--http-seconds", type=_positive(float), help="seconds per HTTP concurrency level (default 8)")
    parser.add_argument("--server-threads", type=_positive(int), default=1,
                        help="CFFGN_THREADS of the benchmarked server (default 1)")
    parser.add_argument("--workers", type=_positive(int), default=2, help="CFFGN_WORKERS of the server (default 2)")
    parser.add_argument("--no-http", action="store_true", help="skip the end-to-end HTTP part")
    parser.add_argument("--out", type=Path, help="JSON file to write (default bench/results/bench-{full,quick}.json)")
    args = parser.parse_args(argv)
    args.references = tuple(a.strip() for a in args.references.split(",") if a.strip())
    return args


def _models(args, workdir: Path) -> list[ModelFile]:
    if args.model is not None:
        if not args.model.is_file():
            raise FileNotFoundError(f"--model {args.model} does not exist")
        cffgn = ModelFile("cffgn", args.model, "given")
    else:
        cffgn = cffgn_model(workdir)
    models = [cffgn]
    for arch in args.references:
        tqdm.write(f"exporting a fresh {arch} (cached after the first time) ...", file=sys.stderr)
        models.append(ModelFile(arch, cached_export(arch), "fresh"))
    return models


def run(args) -> dict:
    settings = QUICK if args.quick else FULL
    runs = args.runs or settings["runs"]
    http_seconds = args.http_seconds or settings["http_seconds"]
    started = time.perf_counter()
    report = {"mode": "quick" if args.quick else "full",
              "started": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"), "machine": machine_info()}
    with tempfile.TemporaryDirectory(prefix="cffgn-bench-") as scratch:
        workdir = Path(scratch)
        models = _models(args, workdir)
        report["models"] = [m.describe() for m in models]
        for line in report["models"]:
            tqdm.write(f"model {line}", file=sys.stderr)

        tqdm.write("model only ...", file=sys.stderr)
        config = ModelBenchConfig(threads=args.threads, runs=runs, warmup=settings["warmup"],
                                  batch_seconds=settings["batch_seconds"])
        report["model_only"] = run_model_bench(models, config)

        tqdm.write("pipeline stages ...", file=sys.stderr)
        from bench.pipeline_bench import run_pipeline_bench

        rgb, depth = synthetic_scene()
        parts = request_parts(rgb, depth, camera_frame())
        report["scene"] = {"width": rgb.shape[1], "height": rgb.shape[0],
                           "bytes": {kind: [len(rgb_part), len(depth_part)] for kind, (rgb_part, depth_part, _) in
                                     parts.items()}}
        report["pipeline"] = run_pipeline_bench(models[0].path, parts, args.server_threads,
                                                args.runs or settings["pipeline_runs"])
        report["http"] = None
        if not args.no_http:
            tqdm.write("HTTP end to end ...", file=sys.stderr)
            from bench.http_bench import run_http_bench

            report["http"] = run_http_bench(models[0].path, parts, network_input(rgb, depth), args.server_threads,
                                            args.workers, http_seconds, workdir / "server.log")
    report["targets"] = targets(report["model_only"], report["http"], args.threads)
    report["duration_s"] = round(time.perf_counter() - started, 1)
    return report


def main(argv=None) -> int:
    args = parse_args(argv)
    out = args.out or RESULTS / f"bench-{'quick' if args.quick else 'full'}.json"
    if out.suffix != ".json":
        print(f"error: --out must end in .json, got {out}", file=sys.stderr)
        return 2
    try:
        report = run(args)
    except (FileNotFoundError, RuntimeError, ValueError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    write_json(report, out)
    plot(report, out.with_suffix(".png"))
    tables = markdown(report)
    out.with_suffix(".md").write_text(tables + "\n")  # what the docs link to instead of copying
    print(tables)
    print(f"wrote {out} (.md, .png beside it) in {report['duration_s']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
