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


def plot_curves(run_dir: str | Path, records: list[dict], title: str = "") -> None:
    """Plot every logged metric against wall time into ``run_dir/curve.png``."""
    if not records:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metrics = [c for c in _columns(records) if c not in ("step", "wall_time")]
    fig, axes = plt.subplots(1, len(metrics), figsize=(3.6 * len(metrics), 3.0), squeeze=False)
    for ax, name in zip(axes[0], metrics):
        pts = [(r["wall_time"], r[name]) for r in records
               if isinstance(r.get(name), (int, float)) and math.isfinite(r[name])]
        if pts:
            ax.plot(*zip(*pts), marker="o", ms=3)
        ax.set_xlabel("training wall time (s)")
        ax.set_title(name)
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.18, top=0.8, wspace=0.35)
    atomic_save_figure(fig, Path(run_dir) / "curve.png", dpi=90)
