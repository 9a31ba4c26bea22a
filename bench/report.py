"""The bench's outputs: Markdown tables, the targets it reports against, a JSON file and a PNG plot
of the latency distributions."""
from __future__ import annotations

import json
from pathlib import Path

from bench.model_bench import ORT_RUNTIME
from service.schemas import STAGES

# The targets; they are reported, not enforced. The HTTP ones are of the fast path: raw frames,
# maps=none, without the depth checks (their cost is in the rows beside).
CFFGN_VS_GGCNN = 1 / 6      # cffgn batch-1 latency at most this fraction of ggcnn's
E2E_VS_MODEL = 1.5          # HTTP median (sequential) at most this times the model-only median
C4_VS_MODEL = 0.5           # HTTP throughput at concurrency 4 at least this fraction of model-only batch-1's
FAST_PATH = {"input": "raw", "maps": "none", "checks": False}
HTTPX_CLIENT = "httpx"  # the targets' client; the plain-socket row shows the server's share alone


def _table(header: list[str], rows: list[list]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)


def _ratio(value) -> str:
    return "" if value is None else f"{value:.2f}"


def model_table(results: list[dict]) -> str:
    rows = [[r["arch"], r["runtime"], r["threads"], f"{r['params']:,}", f"{r['macs'] / 1e6:,.1f}",
             f"{r['batch1']['median_ms']:.2f}", f"{r['batch1']['p90_ms']:.2f}", f"{r['batch1']['p99_ms']:.2f}",
             f"{r['batch1_per_s']:.1f}", f"{r['batch_per_s']:.1f}", _ratio(r.get("latency_vs_cffgn")),
             _ratio(r.get("throughput_vs_cffgn")), _ratio(r.get("macs_vs_cffgn")), _ratio(r.get("params_vs_cffgn"))]
            for r in results]
    return _table(["model", "runtime", "threads", "params", "MMACs", "b1 median ms", "b1 p90 ms", "b1 p99 ms",
                   "b1 img/s", "b8 img/s", "latency / cffgn", "b8 throughput / cffgn", "MACs / cffgn",
                   "params / cffgn"], rows)


def _checks(row: dict) -> str:
    return "on" if row.get("checks", True) else "off"


def pipeline_table(results: list[dict]) -> str:
    rows = [[r["input"], r["maps"], _checks(r), r.get("rotations", 1), r.get("roi", "centre"), r.get("network_size", "-"),
             r["threads"], *(f"{r['stages'][s]['median_ms']:.2f}" for s in STAGES), f"{r['wall']['p90_ms']:.2f}",
             f"{r['wall']['p99_ms']:.2f}", f"{r['page_faults']:.1f}" if "page_faults" in r else "-"] for r in results]
    return _table(["input", "maps", "checks", "rotations", "roi", "network size", "threads", *STAGES[:-1],
                   f"{STAGES[-1]} (median ms)", "p90 ms", "p99 ms", "page faults / call"], rows)


def http_table(http: dict) -> str:
    rows = []
    for r in http["runs"]:
        latency = r.get("latency", {})
        rows.append([r["input"], r["maps"], _checks(r), r.get("client", HTTPX_CLIENT), r["concurrency"], r["requests"],
                     r["errors"], f"{r['per_s']:.1f}",
                     *(f"{latency[k]:.1f}" if latency else "-" for k in ("median_ms", "p90_ms", "p99_ms")),
                     *(f"{r[k]:.1f}" if k in r else "-" for k in ("server_cpu_ms", "server_faults"))])
    return _table(["input", "maps", "checks", "client", "concurrency", "requests", "errors", "req/s", "median ms", "p90 ms",
                   "p99 ms", "server CPU ms / request", "server page faults / request"], rows)


def _find(results: list[dict], arch: str, threads: int, runtime: str = ORT_RUNTIME) -> dict | None:
    return next((r for r in results if r["arch"] == arch and r["threads"] == threads and r["runtime"] == runtime),
                None)


def _http_run(http: dict | None, concurrency: int, row: dict = FAST_PATH) -> dict | None:
    if not http:
        return None
    return next((r for r in http["runs"] if r["concurrency"] == concurrency and "latency" in r
                 and r.get("client", HTTPX_CLIENT) == HTTPX_CLIENT
                 and all(r.get(key) == value for key, value in row.items())), None)


def targets(model_results: list[dict], http: dict | None, threads: tuple[int, ...]) -> list[dict]:
    """Each target with its measured value, its limit and whether it holds (None: not measured)."""
    found = []
    for t in threads:
        cffgn, ggcnn = _find(model_results, "cffgn", t), _find(model_results, "ggcnn", t)
        value = cffgn["batch1"]["median_ms"] / ggcnn["batch1"]["median_ms"] if cffgn and ggcnn else None
        found.append({"target": f"cffgn batch-1 latency / ggcnn's ({t} thread{'s' * (t > 1)})",
                      "value": value, "limit": f"<= {CFFGN_VS_GGCNN:.3f}",
                      "holds": None if value is None else value <= CFFGN_VS_GGCNN})
    server_threads = http["threads"] if http else None
    model = _find(model_results, "cffgn", server_threads) if http else None
    sequential, c4 = _http_run(http, 1), _http_run(http, 4)
    value = sequential["latency"]["median_ms"] / model["batch1"]["median_ms"] if sequential and model else None
    found.append({"target": f"HTTP median, raw frames (maps=none, checks off, sequential) / model-only median "
                            f"({server_threads} thread(s))",
                  "value": value, "limit": f"<= {E2E_VS_MODEL}",
                  "holds": None if value is None else value <= E2E_VS_MODEL})
    value = c4["per_s"] / model["batch1_per_s"] if c4 and model else None
    found.append({"target": f"HTTP throughput, raw frames at concurrency 4 (maps=none, checks off) / model-only "
                            f"batch-1 throughput ({server_threads} thread(s); the client shares the cores)",
                  "value": value, "limit": f">= {C4_VS_MODEL}",
                  "holds": None if value is None else value >= C4_VS_MODEL})
    return found


def targets_table(found: list[dict]) -> str:
    verdict = {True: "holds", False: "**does not hold**", None: "not measured"}
    return _table(["target", "measured", "limit", ""],
                  [[t["target"], "-" if t["value"] is None else f"{t['value']:.3f}", t["limit"], verdict[t["holds"]]]
                   for t in found])


def markdown(report: dict) -> str:
    machine = report["machine"]
    parts = [f"## Benchmark ({report['mode']}, {report['started']})",
             f"Machine: {machine['nproc']} cores, {machine['cpu_model']}, load average at start "
             f"{' / '.join(str(v) for v in machine['load_average'])}; onnxruntime {machine['onnxruntime']}, "
             f"torch {machine['torch']}.",
             "Models: " + "; ".join(report["models"]) + ".",
             "### Model only (224 x 224, CPU)", model_table(report["model_only"])]
    if report.get("pipeline"):
        parts += [f"### Pipeline stages (the 640 x 480 scene as each kind of upload, in process, median ms, "
                  f"{report['pipeline'][0]['threads']} thread(s))", pipeline_table(report["pipeline"])]
    if report.get("http"):
        http = report["http"]
        parts += [f"### HTTP end to end (Granian on loopback, {http['threads']} onnxruntime thread(s), "
                  f"{http['workers']} workers, {http['seconds_each']:g} s each; server RSS after: "
                  f"{http['server_rss_mib']:.0f} MiB)", http_table(http)]
    parts += ["### Targets (reported, not enforced)", targets_table(report["targets"])]
    return "\n\n".join(parts) + "\n"


def write_json(report: dict, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=1) + "\n")


def plot(report: dict, path: Path) -> None:
    """Box plots of the latency distributions: model only, pipeline, HTTP."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [("Model only, batch 1 (ms)",
               [(f"{r['arch']}\n{'ort' if r['runtime'] == ORT_RUNTIME else 'torch'} {r['threads']}t", r["samples_ms"])
                for r in report["model_only"]], True)]
    if report.get("pipeline"):
        panels.append(("Pipeline in process, 640 x 480 (ms)",
                       [(f"{r['input']}\n{r['maps'].split('-')[0]}, checks {_checks(r)}"
                         f"{', rot ' + str(r['rotations']) if r.get('rotations', 1) > 1 else ''}"
                         f"{', roi ' + r['roi'] if r.get('roi', 'centre') not in ('default', 'centre') else ''}",
                         r["samples_ms"])
                        for r in report["pipeline"]], False))
    if report.get("http"):
        panels.append(("HTTP end to end (ms)",
                       [(f"{r['input']}\n{r['maps'].split('-')[0]} {_checks(r)}\n{r.get('client', HTTPX_CLIENT)} "
                         f"c={r['concurrency']}", r["samples_ms"])
                        for r in report["http"]["runs"] if r["samples_ms"]], True))
    figure, axes = plt.subplots(1, len(panels), figsize=(6 * len(panels), 4.8),
                                gridspec_kw={"width_ratios": [max(2, len(p[1])) for p in panels]})
    axes = [axes] if len(panels) == 1 else list(axes)
    for axis, (title, series, log) in zip(axes, panels):
        axis.boxplot([s for _, s in series], tick_labels=[name for name, _ in series], showfliers=True,
                     flierprops={"markersize": 2, "alpha": 0.4})
        axis.set_title(title)
        if log:
            axis.set_yscale("log")
        axis.grid(axis="y", alpha=0.3)
        axis.tick_params(axis="x", labelsize=8)
    machine = report["machine"]
    figure.suptitle(f"cffgn bench ({report['mode']}), {machine['nproc']} cores, {machine['cpu_model']}")
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=110)
    plt.close(figure)
