"""Repeated timing (with a progress bar where labelled) and the summary every benchmark reports:
the one timing loop of the bench, the model summary, the evaluation and the export checks."""
from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np


def summarize(samples_ms) -> dict:
    """median, p90, p99, mean, min, max (ms) and the number of samples."""
    values = np.asarray(samples_ms, dtype=np.float64)
    if values.size == 0:
        raise ValueError("no samples to summarize")
    p50, p90, p99 = np.percentile(values, [50, 90, 99])
    return {"n": int(values.size), "median_ms": float(p50), "p90_ms": float(p90), "p99_ms": float(p99),
            "mean_ms": float(values.mean()), "min_ms": float(values.min()), "max_ms": float(values.max())}


def time_calls(fn: Callable[[], object], runs: int, warmup: int, label: str | None = None) -> list[float]:
    """Milliseconds of each of ``runs`` calls of ``fn`` after ``warmup`` untimed ones (a progress
    bar named ``label`` where one is given)."""
    for _ in range(warmup):
        fn()
    samples = []
    for _ in _progress(range(runs), label, "run"):
        start = time.perf_counter()
        fn()
        samples.append((time.perf_counter() - start) * 1000)
    return samples


def median_ms(fn: Callable[[], object], runs: int, warmup: int = 3) -> float:
    """The median milliseconds of ``runs`` calls of ``fn`` after ``warmup`` untimed ones."""
    return float(np.median(time_calls(fn, runs, warmup)))


def time_for(fn: Callable[[], object], seconds: float, min_calls: int, label: str) -> list[float]:
    """Milliseconds of each call of ``fn``, repeated for ``seconds`` and at least ``min_calls`` times
    (after one untimed warm-up call)."""
    fn()
    samples = []
    deadline = time.perf_counter() + seconds
    with _progress(None, label, "call") as bar:
        while len(samples) < min_calls or time.perf_counter() < deadline:
            start = time.perf_counter()
            fn()
            samples.append((time.perf_counter() - start) * 1000)
            bar.update()
    return samples


def _progress(iterable, label: str | None, unit: str):
    # tqdm only where a bar is shown: the service's dependency set (which imports grasp) has no tqdm.
    if label is None:
        return iterable
    from tqdm import tqdm
    return tqdm(iterable, desc=label, unit=unit, leave=False)
