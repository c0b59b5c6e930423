"""Report of the samplers benchmark: goals checked, figures drawn, Markdown written.

Reads only the JSON-ready payload that ``samplers.py`` assembles, so the report
can be regenerated from ``benchmarks/samplers.json`` without sampling again.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import _samplers_report_sides as sides

from diffusion_course.atomic import atomic_save_figure

STIFF = "stiff Gaussian (100-d, cond 1e6)"
LOGREG = "logistic regression (1000 x 25)"
OVERHEAD_GOAL = 1.3
ESS_GOALS = {LOGREG: 80.0, STIFF: 50.0}

# ---------------------------------------------------------------------------
# Goals of the issue


def _ratio(ours: dict, theirs: dict, key: str) -> float:
    return ours[key] / theirs[key] if theirs.get(key) else math.nan


def goals(payload: dict) -> list[dict]:
    """Each goal with its measured value and whether it is met: ``[{goal, measured, met}]``."""
    out = []
    targets = payload["targets"]
    for name, row in targets.items():
        ratios = {m: row["kernels"][f"HMC {m}"]["overhead"] for m in ("diag", "dense")}
        out.append({"goal": f"HMC overhead <= {OVERHEAD_GOAL}x bare gradient: {name}",
                    "measured": f"diag {ratios['diag']:.2f}, dense {ratios['dense']:.2f}",
                    "met": " / ".join(f"{m} {'yes' if r <= OVERHEAD_GOAL else 'no'}"
                                      for m, r in ratios.items())})
    for name, need in ESS_GOALS.items():
        if name not in targets:
            continue
        k = targets[name]["kernels"]["HMC dense"]
        met = k["ess_per_1000_grads"] >= need and k["moments_correct"] and k["rhat_max"] < 1.01
        out.append({"goal": f">= {need:.0f} min-ESS/1000 grads, correct moments, R-hat < 1.01 "
                            f"(HMC dense): {name}",
                    "measured": f"{k['ess_per_1000_grads']:.1f} ESS/1000 grads, mean error "
                                f"{k['mean_error']:.3g} (tol {k['mean_error_tolerance']:.3g}), "
                                f"R-hat {k['rhat_max']:.4f}", "met": bool(met)})
    out += sides.compare_goals(payload)
    return out


# ---------------------------------------------------------------------------
# Figures


def _save(fig, path: Path) -> None:
    atomic_save_figure(fig, path, close=False, dpi=110, bbox_inches="tight")


def plot_errors(results: dict, out_dir: Path) -> list[str]:
    """One log-log panel per target of error against wall time, every kernel; returns file names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from matplotlib.ticker import NullFormatter

    kernels = _kernels(results)
    colours = {k: f"C{i}" for i, k in enumerate(kernels)}  # fixed, even when a line is skipped
    names = []
    for key, label in (("mean_error", "max standardized mean error"),
                       ("cov_error", "relative covariance error")):
        cols = 4
        rows = math.ceil(len(results) / cols)
        fig, axes = plt.subplots(rows, cols, figsize=(4.4 * cols, 3.6 * rows), squeeze=False)
        for ax, (tname, row) in zip(axes.flat, results.items()):
            for kname, k in row["kernels"].items():
                t, e = np.asarray(k["curve"]["time"], float), np.asarray(k["curve"][key], float)
                ok = np.isfinite(e) & (e > 0)
                if ok.any():
                    # A chain that ran off to 1e90 must not flatten the others: such errors are
                    # drawn at 100, the top edge (noted in the text).
                    ax.loglog(t[ok], np.minimum(e[ok], 1e2), marker=".", color=colours[kname],
                              label=kname)
            ax.xaxis.set_minor_formatter(NullFormatter())
            ax.set_title(tname, fontsize=9)
            ax.set_xlabel("wall time incl. warm-up [s]", fontsize=8)
            ax.set_ylabel(label, fontsize=8)
            ax.grid(True, which="both", alpha=0.3)
        for ax in list(axes.flat)[len(results):]:
            ax.axis("off")
        handles = [plt.Line2D([], [], color=colours[k], marker=".", label=k) for k in kernels]
        axes.flat[-1].legend(handles=handles, loc="center", fontsize=9)
        fig.suptitle(f"{label} against wall time, 64 chains", fontsize=11)
        fig.tight_layout()
        name = f"samplers_{key}_vs_time.png"
        _save(fig, out_dir / name)
        plt.close(fig)
        names.append(name)
    return names


# ---------------------------------------------------------------------------
# Markdown


_f = sides._f   # one number formatter for both halves of the report


def _load(payload: dict) -> str:
    loads = payload.get("load_average")
    if not loads:
        return "not recorded"
    return " -> ".join(f"{v:.1f}" for v in loads) + " (1-min, at start and end)"


def _met(met) -> str:
    if isinstance(met, str):
        return met.replace("no", "**no**")
    return "yes" if met else "**no**"


def _kernels(results: dict) -> list[str]:
    """Every kernel that ran on some target, in the order of the first target that ran it."""
    return list(dict.fromkeys(k for row in results.values() for k in row["kernels"]))


def _overhead_table(results: dict) -> list[str]:
    kernels = _kernels(results)
    lines = ["| target | bare log p + grad / grad alone, µs | " + " | ".join(kernels)
             + " | dense M^-1 product, µs |", "|---|---|" + "---|" * (len(kernels) + 1)]
    for tname, row in results.items():
        ks = row["kernels"]
        cells = [f"{_f(ks[k]['overhead'], '.2f')} / {_f(ks[k]['overhead_detail'].get('ratio_score'), '.2f')}"
                 if k in ks else "-" for k in kernels]
        bare = row["bare_time_s"]
        product = ks.get("HMC dense", {}).get("metric_product_s")
        lines.append(f"| {tname} | {1e6 * bare['log_prob_and_grad']:.0f} / "
                     f"{1e6 * bare.get('grad', math.nan):.0f} | " + " | ".join(cells)
                     + f" | {_f(None if product is None else 1e6 * product, '.0f')} |")
    return lines


def _table(results: dict) -> list[str]:
    lines = ["| target | kernel | min bulk / tail ESS | min bulk ESS/s, sampling (whole run) "
             "| min ESS/1000 grads, sampling (whole run) | grads (sampling / warm-up) "
             "| mean err (tol) | cov err | max R-hat | divergences (sampling / warm-up) "
             "| overhead paired (run) |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for tname, row in results.items():
        for kname, k in row["kernels"].items():
            mark = "" if k["moments_correct"] else " ✗"
            lines.append(
                f"| {tname} | {kname} | {_f(k['ess_bulk_min'], '.0f')} / {_f(k['ess_tail_min'], '.0f')} | "
                f"{_f(k['ess_per_s'])} ({_f(k.get('ess_per_s_whole'))}) | "
                f"{_f(k['ess_per_1000_grads'])} ({_f(k.get('ess_per_1000_grads_whole'))}) | "
                f"{k['grad_evals']:.3g} / {k['warmup_grad_evals']:.3g} | "
                f"{_f(k['mean_error'])} ({_f(k['mean_error_tolerance'], '.2g')}){mark} | "
                f"{_f(k['cov_error'])} | {_f(k['rhat_max'], '.4f')} | "
                f"{k['divergences']} / {k['warmup_divergences']} | {_f(k['overhead'], '.2f')} "
                f"({_f(k['overhead_run'], '.2f')}) |")
    return lines


def markdown(payload: dict, figures: list[str]) -> str:
    """The section for BENCHMARKS.md."""
    cfg, results = payload["config"], payload["targets"]
    lines = [
        "## Samplers", "",
        f"`python scripts/benchmark.py samplers{' --quick' if cfg['quick'] else ''}` "
        f"(torch {cfg['torch']}, {cfg['threads']} thread(s), {cfg['chains']} chains, "
        f"{cfg['warmup']} warm-up iterations, {cfg['samples']} draws per chain; "
        f"total {payload['total_time_s']:.0f} s, load average {_load(payload)}).", "",
        "Timings come from a shared 2-core machine: with a load average above 2 other jobs took "
        "most of the CPU, so absolute times are slower than on an idle machine by about the "
        "load / 2. Ratios taken within one run (overheads, ours / theirs) are the meaningful "
        "numbers.", "",
        "Every kernel warms up for the same number of iterations (dual-averaging step size for MH "
        "at 0.234 and MALA at 0.574 acceptance; HMC at 0.8 with Stan's windowed diagonal or "
        "dense metric). ULA has no acceptance rate to aim at and uses MALA's adapted step. "
        "Every row is the plain `sample(Kernel(), ...)` call. HMC() fixes its trajectory from "
        "warm-up information only: after warm-up with 10 leapfrog steps, L = ceil((pi/2) "
        "sqrt(lambda_max) / h), where lambda_max is the largest variance of the warm-up draws "
        "after the last metric update in the metric's whitened coordinates (a quarter period "
        f"of the widest direction; `samplers/trajectory.py`), capped at {cfg['max_leapfrog']}; "
        "step sizes are jittered by ±50%. NUTS() builds each trajectory itself (maximum tree "
        f"depth {cfg.get('max_tree_depth', 10)}; its gradient count is the batched steps, "
        "masked chains included); ChEESHMC() learns one jittered length for all chains "
        "(`samplers/chees.py`). ESS (rank-normalized bulk and tail, Vehtari et al. 2021) is the "
        "minimum over dimensions; rates are min bulk ESS per second and per 1000 gradient "
        "evaluations of the sampling phase (summed over chains; MH uses none), and in brackets "
        "of the whole run, warm-up's time and gradients counted. Mean error is the max over dimensions of "
        "|mean - true mean| / true sd; a ✗ marks a run whose mean error exceeds 5 Monte Carlo "
        "standard errors (5·sqrt(1/ESS + 1/reference ESS)). Overhead is the sampler's wall time "
        "per batched gradient (log-density for MH) over the bare batched "
        "`targets.log_prob_and_score` (`log_prob` for MH) on the same 64 chains. 'paired': "
        "after each run, 5 alternating blocks time `kernel.step` and the bare call on the chains' "
        "final positions and the median of the per-block ratios is reported (robust to a shared "
        "machine's load); '(run)': the sampling phase's own wall time per evaluation over the "
        "bare time measured once before the runs.", "",
    ]
    lines += _table(results)
    skipped = [f"{k} on the {t}" for t, ks in cfg.get("skip", {}).items() for k in ks]
    if skipped:
        lines += ["", f"Not run: {', '.join(skipped)} — every tree would reach the maximum depth "
                  "(2^10 - 1 gradients per iteration): the diagonal metric's failure there is the "
                  "HMC diag row's, at a hundredth of the cost."]
    lines += ["", "Ground truth:", ""]
    lines += [f"- {t}: {row['ground_truth']}" for t, row in results.items()]
    lines += ["", "HMC trajectories chosen:", ""]
    lines += [f"- {t}: diag {row['kernels']['HMC diag']['note']}; dense {row['kernels']['HMC dense']['note']}"
              for t, row in results.items()]
    lines += ["", "Bare batched cost per call (64 chains), log-density / log-density + gradient:", ""]
    lines += [f"- {t}: {1e6 * row['bare_time_s']['log_prob']:.0f} µs / "
              f"{1e6 * row['bare_time_s']['log_prob_and_grad']:.0f} µs" for t, row in results.items()]
    lines += ["", "### Sampler overhead (paired timing, per target evaluation over the bare call)", "",
              "Each cell: wall time per evaluation over the bare batched log p + gradient (the "
              "issue's yardstick) / over the bare gradient alone (the stricter one). HMC asks for "
              "log p only at a trajectory's end — the interior leapfrog points need the score "
              "alone, which analytic targets return without their log-density terms — so its "
              "time per gradient can fall below the first yardstick; the second counts only "
              "what the sampler adds. The dense metric costs L + 2 products with a dim x dim matrix "
              "per trajectory of L gradients (one per drift, one for the momentum draw p = C z, "
              "one for the final kinetic energy; last column: one such product): on the stiff "
              "Gaussian, whose own gradient is a single product of the same size, these alone "
              "cost more than the gradients, so dense HMC there cannot come near 1 whatever the "
              "bookkeeping — the ratio measures the metric's arithmetic, not overhead.", ""]
    lines += _overhead_table(results)
    lines += ["", "NUTS and ChEES settings reached (step h, ChEES's mean length T):", ""]
    lines += [f"- {t}: " + "; ".join(f"{k} {row['kernels'][k]['note']}" for k in row["kernels"]
                                      if k.startswith(("NUTS", "ChEES")))
              for t, row in results.items()]
    lines += ["", "### Like for like: NUTS, ChEES and HMC beside NumPyro NUTS and BlackJAX ChEES", ""]
    lines += sides.compare_table(payload)
    lines += ["", "### Where NUTS spends its gradients and time", ""] + sides.nuts_breakdown(payload)
    side = payload.get("sides", {})
    if "ring" in side:
        lines += [""] + sides.ring_section(side["ring"])
    if "distributed" in side:
        lines += [""] + sides.distributed_section(side["distributed"])
    if "compile" in side:
        lines += [""] + sides.compile_section(side["compile"])
    lines += ["", "### Goals", "", "| goal | measured | met |", "|---|---|---|"]
    lines += [f"| {g['goal']} | {_f(g['measured'], '.2f')} | {_met(g['met'])} |"
              for g in payload["goals"]]
    lines += ["", "### Figures", ""]
    for name in figures:
        what = "maximum standardized mean error" if "mean" in name else "relative covariance error"
        lines.append(
            f"- `{name}`: one log-log panel per target, the {what} of all chains' draws so far "
            "against wall time since the start of warm-up (so a kernel's line starts when its "
            "warm-up ends), one line per kernel. A kernel that mixes falls along a slope of -1/2 "
            "(the Monte Carlo rate) until it meets the ground truth's own error; a flat line "
            "is a kernel that is stuck or biased. Errors above 100 are drawn at 100: a line there "
            "is a run whose chains left the target (ULA on the banana, MH on kidiq); one missing "
            "altogether had non-finite draws (ULA on kidiq).")
    lines += ["", "Which kernels end within 5 standard errors of the true mean (what the figures "
              "show at their right end):", ""]
    for tname, row in results.items():
        good = [k for k, v in row["kernels"].items() if v["moments_correct"]]
        bad = [k for k, v in row["kernels"].items() if not v["moments_correct"]]
        lines.append(f"- {tname}: correct: {', '.join(good) or 'none'}; off: {', '.join(bad) or 'none'}")
    return "\n".join(lines) + "\n"


__all__ = ["goals", "plot_errors", "markdown"]
