"""The one summary-statistics helper of the project: figures of a sample by name, rounded, for
JSON lines (benchmarks, evaluation, latency reports); and the one even subsample of rows."""
from __future__ import annotations

from typing import Iterable, Sequence

import numpy as np

#: the latency figures (ms) every report gives
LATENCY_KEYS = ("n", "p50", "p95", "p99", "max")


def summary(values: Iterable[float], keys: Sequence[str] = LATENCY_KEYS, digits: int = 3) -> dict:
    """{key: figure} of a sample in its own unit. Keys: ``n``, ``mean``, ``median``, ``min``, ``max``
    and ``pNN`` (the NN-th percentile, e.g. ``p95``, ``p99.9``). An empty sample gives n = 0 and None."""
    a = np.asarray(list(values) if not isinstance(values, np.ndarray) else values, dtype=float).ravel()
    out: dict = {}
    for k in keys:
        if k == "n":
            out[k] = int(a.size)
        elif a.size == 0:
            out[k] = None
        elif k == "mean":
            out[k] = round(float(a.mean()), digits)
        elif k == "median":
            out[k] = round(float(np.median(a)), digits)
        elif k == "min":
            out[k] = round(float(a.min()), digits)
        elif k == "max":
            out[k] = round(float(a.max()), digits)
        elif k.startswith("p"):
            out[k] = round(float(np.percentile(a, float(k[1:]))), digits)
        else:
            raise ValueError(f"unknown statistic '{k}'")
    return out


def evenly(rows: np.ndarray, n: int) -> np.ndarray:
    """At most ``n`` rows, evenly spaced (deterministic: the same points every call)."""
    if len(rows) <= n:
        return rows
    return rows[np.linspace(0, len(rows) - 1, n).astype(int)]
