"""Benchmark section ``table1``: the course's Table 1 measured with long runs.

The same measurement as the report's Table 1 chapter (``diffusion_course.demo.table1``),
with d = 2 ... 1000 and longer chains: min-ESS per gradient and per second against
dimension on an isotropic and an ill-conditioned Gaussian with fitted scaling
exponents, autocorrelation, cost per step, error against wall time from a far start,
mode hopping on the 8-mode ring and on two modes at growing separation, and
efficiency around the adapted step. Writes ``table1.json`` and two figures.

The size is ``full`` (d up to 1000) unless the environment variable
``DC_TABLE1_SIZE`` names another entry of ``SIZES`` (``medium``: d up to 316, the
same chain lengths; ``tiny``: the report's smoke size, which ``--quick`` uses):

    DC_TABLE1_SIZE=medium python scripts/benchmark.py table1
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import replace
from pathlib import Path

import torch

from diffusion_course.atomic import atomic_save_figure, atomic_write_text
from diffusion_course.demo.figcheck import check_figure
from diffusion_course.demo.table1 import KERNELS, THEORY_EXPONENT, Table1Config, measure
from diffusion_course.demo.table1_report import HEADER, config_for, figures, table_rows

FULL = Table1Config(dims=[2, 10, 100, 1000], chains=8, warmup=1000, draws=2000,
                    ring_steps=10000, separations=[2.0, 4.0, 6.0, 8.0], mix_steps=10000)
SIZES = {"full": FULL, "medium": replace(FULL, dims=[2, 10, 100, 316]),
         "tiny": config_for("tiny")}


def _size(quick: bool) -> str:
    size = "tiny" if quick else os.environ.get("DC_TABLE1_SIZE", "full")
    if size not in SIZES:
        raise ValueError(f"DC_TABLE1_SIZE must be one of {sorted(SIZES)}, got {size!r}")
    return size


def run(out_dir: Path, quick: bool = False) -> str:
    """Measure, write ``table1.json`` and the figures into ``out_dir``; return the Markdown."""
    size = _size(quick)
    cfg = SIZES[size]
    load0 = os.getloadavg()[0]
    start = time.perf_counter()
    payload = measure(cfg)
    payload.update(size=size, wall_seconds=time.perf_counter() - start,
                   load_average=[load0, os.getloadavg()[0]], threads=torch.get_num_threads(),
                   torch=torch.__version__)
    return write(Path(out_dir), payload)


def _slope(rows: list[dict], a: int, b: int) -> float:
    """Local exponent of min-ESS per gradient between the a-th and b-th dimension."""
    ya, yb = rows[a]["ess_per_eval"], rows[b]["ess_per_eval"]
    if not (ya > 0 and yb > 0):
        return float("nan")
    return math.log(yb / ya) / math.log(rows[b]["dim"] / rows[a]["dim"])


def _exponent_lines(p: dict) -> list[str]:
    """The fitted exponents next to theory, with the local exponent at the two largest d,
    and why they can differ (numbers from this run)."""
    dims = p["config"]["dims"]
    lines = ["### Scaling exponents", "",
             f"Least-squares slope of log min-ESS per gradient against log d over d = {dims} "
             f"(\"all d\") and the local slope between the two largest dimensions "
             f"(d = {dims[-2]} -> {dims[-1]}), next to the optimal-scaling theory.", "",
             "| kernel | theory | isotropic, all d | isotropic, largest d | "
             "ill-conditioned, all d | ill-conditioned, largest d |", "|---|---|---|---|---|---|"]
    for k in KERNELS:
        iso, ill = p["efficiency"]["isotropic"][k], p["efficiency"]["ill-conditioned"][k]
        lines.append(f"| {k} | {THEORY_EXPONENT[k]:.2f} | {p['exponents']['isotropic'][k]:.2f} | "
                     f"{_slope(iso, -2, -1):.2f} | {p['exponents']['ill-conditioned'][k]:.2f} | "
                     f"{_slope(ill, -2, -1):.2f} |")
    iso = p["efficiency"]["isotropic"]
    hmc_L = [r["num_leapfrog"] for r in iso["HMC"]]
    mh_acc = [r["accept"] for r in iso["MH"]]
    floor = [f"{k} at d = {r['dim']} ({t}: min-ESS {r['min_ess']:.0f}, R-hat {r['max_rhat']:.2f})"
             for t, v in p["efficiency"].items() for k in KERNELS for r in v[k]
             if r["max_rhat"] > 1.05 or r["min_ess"] < 5 * p["config"]["chains"]]
    anti = [f"{k} at d = {r['dim']} ({r['ess_per_eval'] * r['evals_per_iter']:.2f} per iteration)"
            for k in KERNELS for r in iso[k] if r["ess_per_eval"] * r["evals_per_iter"] > 1]
    lines += ["", "Why the fits can differ from theory:", ""]
    if floor:
        lines.append("* Some chains did not mix within the draws, so their min-ESS sits at the "
                     "estimator's floor (about one per chain) rather than measuring efficiency: "
                     + "; ".join(floor) + ". A slope through such points is flattened (the "
                     "true efficiency there is lower than shown); these runs need far more "
                     "draws." + (" This is why random-walk MH's local slope is far from "
                                 "its theory's here." if any(f.startswith("MH") for f in floor)
                                 else ""))
    if anti:
        lines.append("* Short HMC trajectories can be antithetic, with more than one effective "
                     "sample per iteration: " + "; ".join(anti) + ". This lifts the smallest-d "
                     "point above the asymptotic line and steepens the all-d fit.")
    lines += [
              "* The theory is asymptotic (d -> infinity, with the proposal variance scaled as "
              "d^(-1) for MH, the step as d^(-1/3) for MALA and d^(-1/4) for HMC at a fixed "
              f"integration time, each at its optimal acceptance rate). At d = {dims[0]} and "
              f"{dims[1]} the "
              "targets 0.234 / 0.574 / 0.8 are not the optimal rates (random-walk MH's optimum "
              f"in d = 2 is near 0.44; its measured acceptances here: "
              f"{', '.join(f'{a:.2f}' for a in mh_acc)}), so the small-d points sit off the "
              "asymptotic line and bend the all-d fit; the largest-d local slope is the better "
              "estimate.",
              "* HMC's trajectory has L = ceil(T / h) leapfrog steps, an integer: in this run "
              f"L = {hmc_L} on the isotropic Gaussian. At small d, L is 1-3 steps and the "
              "rounding changes gradients per iteration by tens of percent, so the gradient "
              "count does not follow h ∝ d^(-1/4) there.",
              "* Min-ESS is the minimum over d coordinates of a noisy estimate "
              f"({p['config']['chains']} chains): the "
              "minimum of more estimates is smaller even at the same true efficiency, which "
              "steepens every fitted slope a little as d grows (roughly like the spread of "
              "the estimator times sqrt(2 log d)). This is one seed; the spread over seeds "
              "was not measured here.",
              "* On the ill-conditioned Gaussian (variances log-spaced from 1/"
              f"{p['config']['condition_number']:g} to 1, no mass matrix) the step is limited "
              "by the narrowest directions and the ESS by the widest one, so the condition "
              "number, not d, dominates at small d: with only a few narrow directions "
              "(d = 2, 10) the adapted step can exceed the narrowest sd, while at large d many "
              "directions are narrow. The d-dependence therefore mixes with a "
              "conditioning effect that itself changes with d, and the fitted slope is not "
              "the isotropic theory's.", ""]
    return lines


def _efficiency_lines(p: dict) -> list[str]:
    lines = ["### Efficiency against dimension", "",
             "| target | kernel | d | step | L | accept | min-ESS | per gradient | per second | "
             "ms / iteration | max R-hat |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for tname, v in p["efficiency"].items():
        for k in KERNELS:
            for r in v[k]:
                lines.append(f"| {tname} | {k} | {r['dim']} | {r['step_size']:.3g} | "
                             f"{r['num_leapfrog']} | {r['accept']:.2f} | {r['min_ess']:.0f} | "
                             f"{r['ess_per_eval']:.3g} | {r['ess_per_s']:.3g} | "
                             f"{1e3 * r['s_per_iter']:.3g} | {r['max_rhat']:.3f} |")
    return lines + ["", "(per gradient: per log-density evaluation for MH, which takes none.)", ""]


def _rows_lines(p: dict) -> list[str]:
    lines = ["### Mode hopping and tuning", "",
             "| kernel | ring: hops / 1000 steps | ring: modes visited | " +
             " | ".join(f"two modes {r['separation']:g} sd: hops" for r in p["mixture"][KERNELS[0]]) +
             " |", "|---" * (3 + len(p["mixture"][KERNELS[0]])) + "|"]
    for k in KERNELS:
        lines.append(f"| {k} | {p['ring'][k]['hops_per_1000']:.2f} | "
                     f"{p['ring'][k]['modes_visited']}/8 | " +
                     " | ".join(f"{r['hops_per_1000']:.2f}" for r in p["mixture"][k]) + " |")
    factors = p["config"]["step_factors"]
    lines += ["", "min-ESS per gradient at the adapted step times a factor (HMC: L scaled by "
              "1/factor, so the integration time stays fixed; last row: HMC's L times the "
              "factor at the adapted step):", "",
              "| kernel | " + " | ".join(f"x{f:g}" for f in factors) + " |",
              "|---" * (1 + len(factors)) + "|"]
    for k in KERNELS:
        lines.append(f"| {k} step | " + " | ".join(
            f"{r['ess_per_eval']:.3g} (acc {r['accept']:.2f})" for r in p["tuning"][k]) + " |")
    if p.get("tuning_length"):
        lines.append("| HMC length | " + " | ".join(
            f"{r['ess_per_eval']:.3g} (L = {r['num_leapfrog']})" for r in p["tuning_length"]) + " |")
    return lines + [""]


def write(out_dir: Path, payload: dict) -> str:
    """Write ``table1.json`` and the figures of a measured ``payload`` into ``out_dir``;
    return the Markdown section."""
    cfg = payload["config"]
    atomic_write_text(out_dir / "table1.json", json.dumps(payload, indent=1))
    made = []
    for name, fig, caption in figures(payload):
        problems = check_figure(fig)
        if problems:
            raise ValueError(f"{name}: " + "; ".join(problems))
        atomic_save_figure(fig, out_dir / name, dpi=100)
        made.append((name, caption))
    load = payload["load_average"]
    command = {"full": "python scripts/benchmark.py table1",
               "tiny": "python scripts/benchmark.py table1 --quick"}.get(
        payload["size"], f"DC_TABLE1_SIZE={payload['size']} python scripts/benchmark.py table1")
    lines = ["## Table 1, measured", "",
             f"`{command}` (size `{payload['size']}`: "
             f"d = {cfg['dims']}, {cfg['chains']} chains, {cfg['warmup']} warm-up iterations, "
             f"{cfg['draws']} draws, ring and two-mode runs of {cfg['ring_steps']} / "
             f"{cfg['mix_steps']} steps; torch {payload['torch']}, {payload['threads']} thread(s); "
             f"{payload['wall_seconds']:.0f} s on a shared 2-core machine, load average "
             f"{load[0]:.1f} at the start, {load[1]:.1f} at the end). One seed: per-second "
             "numbers depend on the load, per-gradient numbers do not. The autocorrelation "
             f"and cost-per-step rows, the far start and the tuning sweep run on the "
             f"{cfg['acf_dim']}-dimensional isotropic Gaussian.", ""]
    if payload["size"] == "tiny":
        lines += ["This is the smoke-test size: too short for the numbers to mean much.", ""]
    elif payload["size"] != "full":
        lines += [f"The `full` size (d up to {FULL.dims[-1]}) did not fit the time available on "
                  f"the shared machine; this is the `{payload['size']}` size, with the same chain "
                  "lengths and the largest d reduced.", ""]
    lines += ["The protocol is in `diffusion_course/demo/table1.py`'s docstring: the same warm-up "
              "adapts every kernel's step; HMC integrates for a fixed time; efficiency is the "
              "worst coordinate's bulk ESS per gradient (per log-density evaluation for MH).", "",
              "| " + " | ".join(HEADER) + " |", "|" + "---|" * len(HEADER)]
    lines += ["| " + " | ".join(r) + " |" for r in table_rows(payload)]
    lines += [""] + _exponent_lines(payload) + _efficiency_lines(payload) + _rows_lines(payload)
    for name, caption in made:
        lines += [f"![{name}]({name})", "", f"*{name}*: {caption} " + _describe(name, payload), ""]
    return "\n".join(lines) + "\n"


def _describe(name: str, p: dict) -> str:
    """What each figure's panels show, axes and scales included."""
    if name == "table1_efficiency.png":
        return ("Left and middle: min-ESS per gradient (log) against d (log) on the isotropic "
                "and the ill-conditioned Gaussian, one line per kernel with its fitted exponent "
                "in the legend; dotted lines on the left are the theory's slopes through the "
                "d = 2 point. Right: min-ESS per second of sampling wall time on the isotropic "
                "Gaussian (load-dependent).")
    return (f"Top row: the autocorrelation of x_1 against lag on the {p['config']['acf_dim']}-"
            "dimensional isotropic Gaussian; milliseconds per iteration of all chains with the "
            "gradients per iteration printed on each bar; the largest |ensemble mean| of "
            f"{p['config']['far_chains']} chains started at x0 = {p['config']['far_start']:g} "
            "against wall-clock seconds (log-log; dotted: the error level of the table's "
            "convergence row). Bottom row: mode hops per 1000 steps and chain on the 8-mode "
            "ring; hops against the separation of two unit-variance modes (log, floored at "
            "0.01 so that zero shows); min-ESS per gradient against the factor on the adapted "
            "step (and on HMC's L), log-log.")
