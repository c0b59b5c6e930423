"""Benchmark section ``table1``: the course's Table 1 measured with long runs.

The same measurement as the report's Table 1 chapter (``diffusion_course.demo.table1``),
with d = 2 ... 1000 and longer chains: min-ESS per gradient and per second against
dimension on an isotropic and an ill-conditioned Gaussian with fitted scaling
exponents, autocorrelation, cost per step, error against wall time from a far start,
mode hopping on the 8-mode ring and on two modes at growing separation, and
efficiency around the adapted step. Writes ``table1.json`` and two figures.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import torch

from diffusion_course.atomic import atomic_save_figure, atomic_write_text
from diffusion_course.demo.figcheck import check_figure
from diffusion_course.demo.table1 import Table1Config, measure
from diffusion_course.demo.table1_report import HEADER, config_for, figures, table_rows

FULL = Table1Config(dims=[2, 10, 100, 1000], chains=8, warmup=1000, draws=2000,
                    ring_steps=10000, separations=[2.0, 4.0, 6.0, 8.0], mix_steps=10000)


def run(out_dir: Path, quick: bool = False) -> str:
    """Measure, write ``table1.json`` and the figures into ``out_dir``; return the Markdown."""
    out_dir = Path(out_dir)
    cfg = config_for("tiny") if quick else FULL
    load0 = os.getloadavg()[0]
    start = time.perf_counter()
    payload = measure(cfg)
    payload["load_average"] = [load0, os.getloadavg()[0]]
    payload["threads"] = torch.get_num_threads()
    atomic_write_text(out_dir / "table1.json", json.dumps(payload, indent=1))
    names = []
    for name, fig, _ in figures(payload):
        problems = check_figure(fig)
        if problems:
            raise ValueError(f"{name}: " + "; ".join(problems))
        atomic_save_figure(fig, out_dir / name, dpi=100)
        names.append(name)
    rows = table_rows(payload)
    lines = ["## Table 1, measured", "",
             f"`python scripts/benchmark.py table1` ({'quick' if quick else 'full'} sizes: "
             f"d = {cfg.dims}, {cfg.chains} chains, {cfg.warmup} warm-up iterations, "
             f"{cfg.draws} draws; torch {torch.__version__}, {payload['threads']} thread(s); "
             f"{time.perf_counter() - start:.0f} s, load average {load0:.1f} -> "
             f"{payload['load_average'][1]:.1f}).", "",
             "The protocol is in `diffusion_course/demo/table1.py`'s docstring: the same warm-up "
             "adapts every kernel's step; HMC integrates for a fixed time; efficiency is the "
             "worst coordinate's bulk ESS per gradient (per log-density evaluation for MH).", "",
             "| " + " | ".join(HEADER) + " |", "|" + "---|" * len(HEADER)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    lines += [""] + [f"![{n}]({n})" for n in names]
    return "\n".join(lines) + "\n"
