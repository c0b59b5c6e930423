"""Writing results: atomic JSON and PNG files, and the error-against-time figure.

Every file is written to a temporary name in the same folder and moved into
place with ``os.replace``, so a reader never sees half a file.
"""

from __future__ import annotations

import math

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from ..atomic import atomic_save_figure, atomic_write_json  # noqa: E402


def write_json(path: str | Path, obj) -> Path:
    """Write ``obj`` as indented JSON, atomically. Returns the path."""
    return atomic_write_json(path, obj)


def save_figure(fig, path: str | Path, dpi: int = 110) -> Path:
    """Save a matplotlib figure as PNG, atomically, and close it. Returns the path."""
    return atomic_save_figure(fig, path, dpi=dpi, bbox_inches="tight")


def log_axes(ax, logx: bool = True, logy: bool = True) -> None:
    """Log scales without the crowded minor-tick labels matplotlib puts on short decades.

    Minor labels are dropped only where the data span two powers of ten (two labelled
    major ticks); on a narrower range they are the axis' only labels and stay.
    """
    from matplotlib.ticker import NullFormatter

    for on, axis, set_scale, lim in ((logx, ax.xaxis, ax.set_xscale, ax.dataLim.intervalx),
                                     (logy, ax.yaxis, ax.set_yscale, ax.dataLim.intervaly)):
        if on:
            set_scale("log")
            lo, hi = max(min(lim), 1e-300), max(max(lim), 1e-300)
            if math.floor(math.log10(hi)) - math.ceil(math.log10(lo)) >= 1:
                axis.set_minor_formatter(NullFormatter())


def plot_error_curves(curves: dict, ylabel: str, title: str, path: str | Path,
                      logy: bool = True, hline: float | None = None) -> Path:
    """Error against wall-clock time, one line per method, log-log.

    Args:
        curves: ``{label: {"time": [...], "error": [...]}}``.
        hline: optional horizontal reference (a target error, an exact value).
    """
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    for label, c in curves.items():
        ax.plot(c["time"], c["error"], marker=".", label=label)
    if hline is not None:
        ax.axhline(hline, color="gray", ls="--", lw=1)
    log_axes(ax, logy=logy)
    ax.set_xlabel("wall-clock time (s)")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend()
    ax.grid(alpha=0.3, which="both")
    return save_figure(fig, path)


__all__ = ["write_json", "save_figure", "log_axes", "plot_error_curves", "plt"]
