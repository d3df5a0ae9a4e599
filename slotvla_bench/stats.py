"""Percentiles of millisecond samples, as every benchmark's JSON reports them."""

from __future__ import annotations

import numpy as np


def percentiles(values_ms, qs=(50, 90, 99)) -> dict[str, float]:
    """{"p50": ..., "p90": ..., "p99": ..., "mean": ...} of a list of milliseconds."""
    arr = np.asarray(values_ms, dtype=np.float64)
    out = {f"p{q}": round(float(np.percentile(arr, q)), 3) for q in qs}
    out["mean"] = round(float(arr.mean()), 3)
    return out


def p50(values_ms) -> float:
    """The median, rounded as `percentiles` rounds."""
    return round(float(np.percentile(values_ms, 50)), 3)
