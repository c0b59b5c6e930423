"""Writing results: atomic JSON and PNG files, and the error-against-time figure.

Every file is written to a temporary name in the same folder and moved into
place with ``os.replace``, so a reader never sees half a file.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def _atomic_path(path: Path):
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=path.suffix)
    os.close(fd)
    return tmp


def write_json(path: str | Path, obj) -> Path:
    """Write ``obj`` as indented JSON, atomically. Returns the path."""
    path = Path(path)
    tmp = _atomic_path(path)
    try:
        with open(tmp, "w") as fh:
            json.dump(obj, fh, indent=2)
            fh.write("\n")
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    return path


def save_figure(fig, path: str | Path, dpi: int = 110) -> Path:
    """Save a matplotlib figure as PNG, atomically, and close it. Returns the path."""
    path = Path(path)
    tmp = _atomic_path(path)
    try:
        fig.savefig(tmp, dpi=dpi, bbox_inches="tight", format="png")
        os.replace(tmp, path)
    finally:
        plt.close(fig)
        if os.path.exists(tmp):
            os.remove(tmp)
    return path


def log_axes(ax, logx: bool = True, logy: bool = True) -> None:
    """Log scales without the crowded minor-tick labels matplotlib puts on short decades."""
    from matplotlib.ticker import NullFormatter

    for on, axis, set_scale in ((logx, ax.xaxis, ax.set_xscale), (logy, ax.yaxis, ax.set_yscale)):
        if on:
            set_scale("log")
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
