"""Model only, on the CPU: batch-1 latency and batch-8 throughput at 224 x 224 for each ONNX model
under onnxruntime (the service's own session settings, via ``GraspRunner``; at one thread the
models' batch-1 runs interleaved) and for PyTorch eager CFFGN, at each intra-op thread count; parameters and MACs
beside each."""
from __future__ import annotations

import time
from dataclasses import dataclass
from functools import partial
from typing import Callable

import numpy as np
from tqdm import tqdm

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
    rounds: int = 10         # at one thread, the ONNX models' batch-1 runs in this many alternating rounds
    settle_s: float = 0.2    # untimed calls at the start of each round (the caches of the model before)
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


def interleaved_samples(calls: list[Callable[[], object]], runs: int, warmup: int, rounds: int,
                        label: str | None = None, settle_s: float = 0.0) -> list[list[float]]:
    """Milliseconds of ``runs`` calls of each of ``calls`` after ``warmup`` untimed ones each, taken in
    ``rounds`` rounds that go through every call in turn: a machine that speeds up or slows down
    during the bench (other load, clocks, a neighbour on a shared host) then moves every model
    alike, and their ratio stays; one model timed after another took the drift into the ratio.
    Each round starts with ``settle_s`` seconds of untimed calls, so that no model is timed in the
    caches the one before left."""
    for call in calls:
        for _ in range(warmup):
            call()
    rounds = max(1, min(rounds, runs))
    samples: list[list[float]] = [[] for _ in calls]
    for r in tqdm(range(rounds), desc=label, unit="round", leave=False, disable=label is None):
        per_round = runs // rounds + (r < runs % rounds)
        for call, timed in zip(calls, samples):
            settled = time.perf_counter() + settle_s
            while time.perf_counter() < settled:
                call()
            timed.extend(time_calls(call, per_round, 0))
    return samples


def _onnx_session(model: ModelFile, threads: int):
    # The arena on: each model at its fastest (the service turns it off to bound memory; for cffgn
    # that costs nothing measurable, for the references' large maps about half their speed).
    return GraspRunner(model.path, threads, memory_arena=True).session


def bench_onnx_models(models: list[ModelFile], threads: int, config: ModelBenchConfig) -> list[dict]:
    """Each ONNX model's result at ``threads``: batch-1 latency (in interleaved rounds at one thread),
    then batch-8 throughput one model after another."""
    sessions = [_onnx_session(model, threads) for model in models]
    names = [session.get_inputs()[0].name for session in sessions]
    one, many = _inputs(config)
    calls = [partial(session.run, None, {name: one}) for session, name in zip(sessions, names)]
    # Interleaved at one thread only: with a thread pool, the session that ran last slows the next
    # one for a second or more (its workers spin; measured at two threads on two cores: cffgn 3.1 ms
    # alone, 4.8-5.4 ms right after GG-CNN), which would be the interleaving's own artefact.
    rounds = config.rounds if threads == 1 else 1
    singles = interleaved_samples(calls, config.runs, config.warmup, rounds, f"ort {threads}t b1",
                                  settle_s=config.settle_s)
    results = []
    for model, session, name, single in zip(models, sessions, names, singles):
        batched = time_for(partial(session.run, None, {name: many}), config.batch_seconds, 3,
                           f"{model.arch} ort {threads}t b{config.batch}")
        results.append(_result(model.arch, ORT_RUNTIME, threads, single, batched, config.batch))
    return results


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
        for model, result in zip(models, bench_onnx_models(models, threads, config)):
            results.append({**result, **counts[model.arch], "model": model.source})
        results.append({**bench_torch(torch_arch, threads, config), **counts[torch_arch], "model": "fresh"})
    add_ratios(results)
    return results
