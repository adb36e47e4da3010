"""Small statistics helpers."""

from __future__ import annotations


def percentile(values, q: float):
    """Nearest-rank percentile (q in 0..100); None for no values."""
    v = sorted(values)
    if not v:
        return None
    k = max(0, min(len(v) - 1, int(round(q / 100.0 * len(v) + 0.5)) - 1))
    return v[k]


def summary_us(values_s) -> dict:
    us = [x * 1e6 for x in values_s]
    return {"n": len(us), "p50_us": percentile(us, 50), "p99_us": percentile(us, 99),
            "max_us": max(us) if us else None}
