"""The run's metric log: held-out metrics against wall-clock training time.

Each evaluation appends one record ``{"step", "wall_time", "train_loss",
<model metrics>}``; ``wall_time`` counts seconds spent in training steps only
(evaluation, sampling and checkpointing excluded), summed across resumed
sessions. The log is written as ``metrics.csv`` and ``metrics.json`` (both
atomic) and plotted as ``curve.png``, one panel per metric.
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

from diffusion_course.atomic import atomic_save_figure, atomic_write_text

__all__ = ["write_metrics", "plot_curves"]

_FIXED = ("step", "wall_time", "train_loss")
_MIN_LOG_SPAN = math.log10(4.0) + 0.01   # decades; any factor-4 range holds two of 1, 2, 3, 5 x 10^k


def _columns(records: list[dict]) -> list[str]:
    extra: list[str] = []
    for rec in records:
        extra += [k for k in rec if k not in _FIXED and k not in extra]
    return [*_FIXED, *extra]


def write_metrics(run_dir: str | Path, records: list[dict]) -> None:
    """Write ``metrics.csv`` and ``metrics.json`` into ``run_dir``."""
    run_dir = Path(run_dir)
    cols = _columns(records)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=cols, restval="", lineterminator="\n")
    writer.writeheader()
    writer.writerows(records)
    atomic_write_text(run_dir / "metrics.csv", buf.getvalue())
    clean = [{k: (None if isinstance(v, float) and not math.isfinite(v) else v)
              for k, v in rec.items()} for rec in records]
    atomic_write_text(run_dir / "metrics.json", json.dumps(clean, indent=1) + "\n")


def _y_scale(values: list[float]) -> tuple[str, dict]:
    """``(scale, kwargs)`` for ``ax.set_yscale`` that shows ``values`` readably.

    Positive values spanning a factor of 4 or more (a loss falling from its first
    evaluation), or so small that linear ticks would need an offset (the DDPM's
    reconstruction and prior terms near 1e-11 and 1e-8), go on a log axis. Values that
    change sign, or are all negative, and span two decades in magnitude go on a symlog
    axis, linear within the smallest nonzero magnitude. Everything else stays linear.
    """
    if not values:
        return "linear", {}
    lo, hi = min(values), max(values)
    if lo > 0:
        return ("log", {}) if hi / lo >= 4 or hi < 1e-3 else ("linear", {})
    mags = [abs(v) for v in values if v != 0]
    if not mags:
        return "linear", {}
    small, big = min(mags), max(mags)
    if big / small >= 100:
        return "symlog", {"linthresh": small}
    return "linear", {}


def _limits(ys: list[float], scale: str) -> tuple[float, float] | None:
    """y limits for the panel, or ``None`` for matplotlib's own.

    A log axis covers at least a factor of 4 (so two of ``_log_ticks``' labels are
    in view and a flat curve looks flat, not magnified noise). When the first evaluation lies far outside the later ones (more
    than three times their spread away, as a loss at initialisation does) the limits
    follow the later ones, and the first is marked at the panel's edge instead of
    squeezing the rest of the curve into a line.
    """
    fwd, inv = ((math.log10, lambda v: 10.0 ** v) if scale == "log" else
                (lambda v: v, lambda v: v))
    if scale == "symlog":
        return None
    t = [fwd(v) for v in ys]
    lo, hi = min(t), max(t)
    rest = t[1:]
    if len(t) >= 3 and max(rest) > min(rest):
        r_lo, r_hi = min(rest), max(rest)
        gap = max(t[0] - r_hi, r_lo - t[0])
        if gap > 3 * (r_hi - r_lo):
            lo, hi = r_lo, r_hi
    pad = 0.08 * (hi - lo)
    lo, hi = lo - pad, hi + pad
    if scale == "log" and hi - lo < _MIN_LOG_SPAN:
        mid = 0.5 * (lo + hi)
        lo, hi = mid - 0.5 * _MIN_LOG_SPAN, mid + 0.5 * _MIN_LOG_SPAN
    if hi <= lo:
        return None
    return inv(lo), inv(hi)


def _log_ticks(ax) -> None:
    """Plain labels on a log axis: 1, 2, 3 and 5 times powers of ten on a range of one
    or two decades (matplotlib labels only the powers there), powers only on a wider one."""
    import matplotlib.ticker as mt

    lo, hi = sorted(ax.get_ylim())
    subs = (1.0, 2.0, 3.0, 5.0) if math.log10(hi / lo) < 2.5 else (1.0,)
    ax.yaxis.set_major_locator(mt.LogLocator(base=10, subs=subs, numticks=8))
    ax.yaxis.set_major_formatter(mt.FuncFormatter(lambda v, _: f"{v:.3g}"))
    ax.yaxis.set_minor_formatter(mt.NullFormatter())


def _panel(ax, name: str, pts: list[tuple[float, float]]) -> None:
    """One metric's curve on ``ax``: scale, limits, ticks, labels."""
    import matplotlib.ticker as mt

    ax.set(xlabel="training wall time (s)", ylabel=name)
    ax.xaxis.set_major_locator(mt.MaxNLocator(5))
    ax.grid(alpha=0.3)
    if not pts:
        ax.set_title(f"{name}, not logged")
        return
    ys = [p[1] for p in pts]
    scale, kw = _y_scale(ys)
    ax.set_yscale(scale, **kw)
    ax.plot(*zip(*pts), marker="o", ms=3)
    title = name if scale == "linear" else f"{name}, {scale} scale"
    if len(pts) > 1 and min(ys) == max(ys):
        title = f"{name}, constant {ys[0]:.4g}"
    limits = _limits(ys, scale)
    if limits is not None:
        ax.set_ylim(*limits)
        first = pts[0][1]
        if not limits[0] <= first <= limits[1]:
            # Off scale: a marker on the edge it lies beyond, with its value.
            above = first > limits[1]
            edge = limits[1] if above else limits[0]
            ax.plot([pts[0][0]], [edge], marker="^" if above else "v", ms=8, color="C3",
                    clip_on=False, linestyle="none")
            # Its value goes in the title: text beside the marker would sit on the steep
            # segment that leaves it.
            title = f"{title}, first {first:.4g} off scale"
    if scale == "linear":
        ax.ticklabel_format(axis="y", useOffset=False)
    elif scale == "log":
        _log_ticks(ax)
    elif scale == "symlog":
        ax.yaxis.set_major_locator(mt.SymmetricalLogLocator(linthresh=kw["linthresh"], base=10,
                                                            subs=[1.0]))
        ax.yaxis.set_major_formatter(mt.FuncFormatter(lambda v, _: f"{v:.3g}"))
        ax.yaxis.set_minor_formatter(mt.NullFormatter())
    ax.set_title(title)


def plot_curves(run_dir: str | Path, records: list[dict], title: str = "") -> None:
    """Plot every logged metric against wall time into ``run_dir/curve.png``.

    One panel per metric, at most three to a row, each 4 x 3.2 inches with labelled
    axes; each panel's y scale and limits follow its values (``_y_scale``, ``_limits``).
    """
    if not records:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metrics = [c for c in _columns(records) if c not in ("step", "wall_time")]
    ncols = min(3, len(metrics))
    nrows = math.ceil(len(metrics) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.0 * ncols, 3.2 * nrows + 0.4),
                             squeeze=False, layout="constrained")
    for ax in axes.ravel()[len(metrics):]:
        ax.set_visible(False)
    for ax, name in zip(axes.ravel(), metrics):
        _panel(ax, name, [(r["wall_time"], r[name]) for r in records
                          if isinstance(r.get(name), (int, float)) and math.isfinite(r[name])])
    if title:
        fig.suptitle(title)
    atomic_save_figure(fig, Path(run_dir) / "curve.png", dpi=100)
