"""95 % confidence intervals for an accuracy: Wilson, and a cluster bootstrap by object.

The Wilson interval treats the images as independent trials. Views of one object are not: a
model that fails an object tends to fail all its views, so where object ids are known the
cluster bootstrap resamples whole objects (with replacement) and takes the 2.5 and 97.5
percentiles of the pooled accuracy; it is the wider, honest one when objects are few.
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

Z95 = 1.959963984540054
RESAMPLES = 10_000


def wilson_interval(correct: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of ``correct`` successes in ``n`` trials; (0, 1) when ``n`` is 0."""
    if n <= 0:
        return 0.0, 1.0
    p = correct / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


def per_cluster_counts(correct: Sequence[bool], clusters: Sequence[str]) -> dict[str, tuple[int, int]]:
    """Cluster -> (correct, n), in order of first appearance."""
    counts: dict[str, list[int]] = {}
    for ok, cluster in zip(correct, clusters, strict=True):
        c = counts.setdefault(cluster, [0, 0])
        c[0] += int(bool(ok))
        c[1] += 1
    return {k: (v[0], v[1]) for k, v in counts.items()}


def _bootstrap_ratio(sums: dict[str, tuple[float, int]], resamples: int, seed: int) -> tuple[float, float]:
    """Percentile interval of sum(value) / sum(n) over draws of whole clusters with replacement.

    Clusters are taken in sorted order, so the same data gives the same interval in any image order.
    """
    if not sums:
        return 0.0, 1.0
    table = np.array([sums[k] for k in sorted(sums)], dtype=np.float64)
    rng = np.random.default_rng(seed)
    m = len(table)
    draws = rng.multinomial(m, np.full(m, 1.0 / m), size=resamples).astype(np.float64)
    low, high = np.percentile((draws @ table[:, 0]) / (draws @ table[:, 1]), [2.5, 97.5])
    return float(low), float(high)


def cluster_bootstrap_interval(correct: Sequence[bool], clusters: Sequence[str],
                               resamples: int = RESAMPLES, seed: int = 0) -> tuple[float, float]:
    """Percentile interval of the pooled accuracy over ``resamples`` draws of whole clusters."""
    return _bootstrap_ratio(per_cluster_counts(correct, clusters), resamples, seed)


def paired_difference(before: Sequence[bool], after: Sequence[bool], clusters: Sequence[str],
                      resamples: int = RESAMPLES, seed: int = 0) -> dict:
    """Accuracy of ``after`` minus ``before`` on the same images: the images it fixes and breaks, and
    a by-cluster bootstrap interval of the difference (paired: both are resampled together)."""
    sums: dict[str, list[int]] = {}
    for a, b, cluster in zip(before, after, clusters, strict=True):
        s = sums.setdefault(cluster, [0, 0])
        s[0] += int(bool(b)) - int(bool(a))
        s[1] += 1
    n = len(clusters)
    return {"difference": sum(v[0] for v in sums.values()) / n if n else 0.0,
            "fixed": sum(bool(b) and not a for a, b in zip(before, after)),
            "broken": sum(bool(a) and not b for a, b in zip(before, after)),
            "bootstrap": list(_bootstrap_ratio({k: tuple(v) for k, v in sums.items()}, resamples, seed))}


def accuracy_summary(correct: Sequence[bool], clusters: Sequence[str | None] | None = None) -> dict:
    """Accuracy, counts, the Wilson interval and, where every item has a cluster, the cluster bootstrap."""
    correct = [bool(c) for c in correct]
    k, n = sum(correct), len(correct)
    known = clusters is not None and len(clusters) == n and n > 0 and all(c is not None for c in clusters)
    return {
        "accuracy": k / n if n else 0.0,
        "correct": k,
        "n": n,
        "wilson": list(wilson_interval(k, n)),
        "objects": len(set(clusters)) if known else None,
        "bootstrap": list(cluster_bootstrap_interval(correct, clusters)) if known else None,
    }


def format_summary(summary: dict) -> str:
    """``65.3 % (32/49; Wilson 51.3-77.1 %, by object 45.0-82.1 %)``: the figure with its intervals."""
    text = f"{100 * summary['accuracy']:.1f} % ({summary['correct']}/{summary['n']}; " \
           f"Wilson {_range(summary['wilson'])}"
    if summary.get("bootstrap"):
        text += f", by object {_range(summary['bootstrap'])}"
    return text + ")"


def _range(interval: Sequence[float]) -> str:
    return f"{100 * interval[0]:.1f}-{100 * interval[1]:.1f} %"
