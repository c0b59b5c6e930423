"""Headline numbers of stochastic benchmarks: medians over seeds with their spread.

One run's final value of a noisy curve is the luck of where the last
evaluation fell, and one seed's value the luck of the seed. A headline is
therefore (1) per run, the median of its last ``tail`` evaluations, and (2)
over runs with different seeds (at least five), the median with the range and
the interquartile range beside it.
"""

from __future__ import annotations

import math
import statistics

__all__ = ["tail_median", "over_seeds", "fmt_spread"]


def tail_median(curve: list[float], tail: int = 5) -> float:
    """Median of the last ``tail`` finite values of ``curve`` (nan if none)."""
    finite = [v for v in curve if v is not None and math.isfinite(v)]
    return statistics.median(finite[-tail:]) if finite else math.nan


def over_seeds(values: list[float]) -> dict:
    """``{"median", "q25", "q75", "min", "max", "n", "values"}`` of per-seed values."""
    finite = sorted(v for v in values if v is not None and math.isfinite(v))
    if not finite:
        return {"median": math.nan, "q25": math.nan, "q75": math.nan, "min": math.nan,
                "max": math.nan, "n": 0, "values": list(values)}
    q = statistics.quantiles(finite, n=4, method="inclusive") if len(finite) > 1 else finite * 3
    return {"median": statistics.median(finite), "q25": q[0], "q75": q[2], "min": finite[0],
            "max": finite[-1], "n": len(finite), "values": list(values)}


def fmt_spread(s: dict, digits: int = 3) -> str:
    """``0.141 [0.120, 0.160] (n = 5)``: median [min, max] over seeds."""
    if not s["n"]:
        return "n/a"
    return (f"{s['median']:.{digits}f} [{s['min']:.{digits}f}, {s['max']:.{digits}f}] "
            f"(n = {s['n']})")
