"""Model only, on the CPU: batch-1 latency and batch-8 throughput at 224 x 224 for each ONNX model
under onnxruntime (the service's own session settings, via ``GraspRunner``) and for PyTorch eager
CFFGN, at each intra-op thread count; parameters and MACs beside each."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bench.models import ModelFile
from grasp.timing import summarize, time_calls, time_for
from grasp.constants import CROP_SIZE
from service.runner import GraspRunner

TORCH_RUNTIME = "pytorch-eager"
ORT_RUNTIME = "onnxruntime"


@dataclass(frozen=True)
class ModelBenchConfig:
    threads: tuple[int, ...] = (1, 2)
    runs: int = 200          # timed batch-1 runs (after the warm-up)
    warmup: int = 10
    batch: int = 8
    batch_seconds: float = 3.0  # batch-8 throughput: time spent at least, and at least 3 batches
    size: int = CROP_SIZE


def complexity(arch: str, size: int = CROP_SIZE) -> dict:
    """{"params", "macs"} of ``arch`` at ``size`` x ``size`` (training.model's counters)."""
    from training.model import build_model, count_macs, count_parameters

    model = build_model(arch).eval()
    return {"params": count_parameters(model), "macs": count_macs(model, size, size)}


def _inputs(config: ModelBenchConfig) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    shape = (4, config.size, config.size)
    return (rng.standard_normal((1, *shape)).astype(np.float32) * 0.3,
            rng.standard_normal((config.batch, *shape)).astype(np.float32) * 0.3)


def _result(arch: str, runtime: str, threads: int, single: list[float], batched: list[float], batch: int) -> dict:
    latency = summarize(single)
    return {"arch": arch, "runtime": runtime, "threads": threads, "batch1": latency,
            "batch1_per_s": 1000.0 / latency["median_ms"],
            "batch_size": batch, "batch_per_s": batch * 1000.0 / float(np.median(batched)),
            "samples_ms": [round(v, 3) for v in single]}


def bench_onnx(model: ModelFile, threads: int, config: ModelBenchConfig) -> dict:
    # The arena on: each model at its fastest (the service turns it off to bound memory; for cffgn
    # that costs nothing measurable, for the references' large maps about half their speed).
    session = GraspRunner(model.path, threads, memory_arena=True).session
    name = session.get_inputs()[0].name
    one, many = _inputs(config)
    label = f"{model.arch} ort {threads}t"
    single = time_calls(lambda: session.run(None, {name: one}), config.runs, config.warmup, f"{label} b1")
    batched = time_for(lambda: session.run(None, {name: many}), config.batch_seconds, 3, f"{label} b{config.batch}")
    return _result(model.arch, ORT_RUNTIME, threads, single, batched, config.batch)


def bench_torch(arch: str, threads: int, config: ModelBenchConfig) -> dict:
    import torch

    from training.model import build_model

    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        torch.manual_seed(0)
        model = build_model(arch).eval()
        one, many = (torch.from_numpy(a) for a in _inputs(config))

        def run(x):
            with torch.inference_mode():
                return model(x)

        label = f"{arch} torch {threads}t"
        single = time_calls(lambda: run(one), config.runs, config.warmup, f"{label} b1")
        batched = time_for(lambda: run(many), config.batch_seconds, 3, f"{label} b{config.batch}")
    finally:
        torch.set_num_threads(previous)
    return _result(arch, TORCH_RUNTIME, threads, single, batched, config.batch)


def add_ratios(results: list[dict], reference: str = "cffgn") -> None:
    """Each result's latency and throughput as a ratio to onnxruntime CFFGN's at the same thread count."""
    base = {r["threads"]: r for r in results if r["arch"] == reference and r["runtime"] == ORT_RUNTIME}
    for result in results:
        ref = base.get(result["threads"])
        if ref is None:
            continue
        result["latency_vs_cffgn"] = result["batch1"]["median_ms"] / ref["batch1"]["median_ms"]
        result["throughput_vs_cffgn"] = result["batch_per_s"] / ref["batch_per_s"]
        result["macs_vs_cffgn"] = result["macs"] / ref["macs"]
        result["params_vs_cffgn"] = result["params"] / ref["params"]


def run_model_bench(models: list[ModelFile], config: ModelBenchConfig, torch_arch: str = "cffgn") -> list[dict]:
    counts = {m.arch: complexity(m.arch, config.size) for m in models}
    counts.setdefault(torch_arch, complexity(torch_arch, config.size))
    results = []
    for threads in config.threads:
        for model in models:
            results.append({**bench_onnx(model, threads, config), **counts[model.arch], "model": model.source})
        results.append({**bench_torch(torch_arch, threads, config), **counts[torch_arch], "model": "fresh"})
    add_ratios(results)
    return results
