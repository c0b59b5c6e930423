"""Table 1 as figures and a table: drawn from ``table1.measure``'s numbers.

``figures(payload)`` returns matplotlib figures (the report checks and saves
them; ``scripts/bench/table1.py`` saves them under ``benchmarks/``);
``table_rows(payload)`` returns the measured table, one row per aspect of the
course's Table 1; ``chapter(ctx)`` is the report's chapter.
"""

from __future__ import annotations

import math

from .plotting import figure, log_ticks, not_converged
from .results import ChapterResult, Measure, Table
from .table1 import KERNELS, THEORY_EXPONENT, Table1Config, measure

__all__ = ["figures", "table_rows", "chapter", "HEADER", "config_for"]

HEADER = ["aspect", "measured as", "MH (random walk)", "LMC (MALA)", "HMC", "the course says"]
COLORS = {"MH": "tab:blue", "MALA": "tab:orange", "HMC": "tab:green"}


def config_for(budget: str) -> Table1Config:
    """The report's sizes for a budget (``make bench`` uses its own, larger ones)."""
    if budget == "tiny":
        return Table1Config(dims=[2, 16], chains=4, warmup=100, draws=120, acf_dim=16,
                            acf_lags=20, far_steps=60, far_chains=64, far_tol=0.5, ring_steps=200, separations=[3.0],
                            mix_steps=200, step_factors=[0.5, 1.0, 2.0])
    if budget == "full":
        return Table1Config(dims=[2, 10, 100, 1000], chains=8, warmup=500, draws=1000,
                            ring_steps=4000, separations=[2.0, 4.0, 6.0, 8.0], mix_steps=4000)
    return Table1Config()


def _first_below(curve: dict, level: float):
    for t, e in zip(curve["time"], curve["error"]):
        if e < level:
            return t
    return None


def _tau(acf: list[float]) -> float:
    """Integrated autocorrelation time, 1 + 2 sum of the ACF up to its first negative value."""
    s = 0.0
    for r in acf[1:]:
        if r < 0:
            break
        s += r
    return 1 + 2 * s


def table_rows(p: dict) -> list[list[str]]:
    """One row per aspect of the course's Table 1, each cell a measured number."""
    iso, ill = p["efficiency"]["isotropic"], p["efficiency"]["ill-conditioned"]
    dmax = p["config"]["dims"][-1]
    tol = p["config"]["far_tol"]
    cells = lambda f: [f(k) for k in KERNELS]
    g = lambda x: f"{x:.3g}" if isinstance(x, float) and math.isfinite(x) else str(x)
    rows = [
        ["efficiency", f"min-ESS per gradient at d = {dmax} (isotropic); fitted exponent vs theory",
         *cells(lambda k: f"{g(iso[k][-1]['ess_per_eval'])}; d^{p['exponents']['isotropic'][k]:.2f} "
                          f"(theory d^{THEORY_EXPONENT[k]:.2f})"),
         "MH poor in high dimension; LMC better; HMC best"],
        ["scalability", f"min-ESS per gradient at d = {dmax}, condition number "
                        f"{p['config']['condition_number']:g}",
         *cells(lambda k: f"{g(ill[k][-1]['ess_per_eval'])}; d^{p['exponents']['ill-conditioned'][k]:.2f}"),
         "MH poor, LMC moderate, HMC good"],
        ["gradient usage", "gradients per iteration and chain",
         *cells(lambda k: g(p["cost"][k]["evals_per_iter"]) if k != "MH" else "0"),
         "MH none; LMC and HMC need them"],
        ["autocorrelation", f"lag-1 ACF; integrated time (d = {p['config']['acf_dim']})",
         *cells(lambda k: f"{p['acf'][k][1]:.2f}; {_tau(p['acf'][k]):.1f}"),
         "MH high, LMC lower, HMC very low"],
        ["cost per step", "milliseconds per iteration (all chains)",
         *cells(lambda k: g(1e3 * p["cost"][k]["s_per_iter"])),
         "MH low, LMC moderate, HMC high"],
        ["convergence", f"seconds until the largest ensemble-mean error < {tol:g} sd from x0 = "
                        f"{p['config']['far_start']:g}",
         *cells(lambda k: g(_first_below(p["far_start"][k], tol))
                if _first_below(p["far_start"][k], tol) is not None
                else f"not within {p['config']['far_steps']} steps"),
         "MH slow, LMC faster, HMC fast but sensitive"],
        ["multimodality", "8-mode ring: hops per 1000 steps and chain (modes visited); "
                          f"two modes {p['config']['separations'][-1]:g} sd apart: hops",
         *cells(lambda k: f"{p['ring'][k]['hops_per_1000']:.2f} ({p['ring'][k]['modes_visited']}/8); "
                          f"{p['mixture'][k][-1]['hops_per_1000']:.2f}"),
         "MH decent but slow; LMC struggles; HMC poor"],
        ["tuning", "best / adapted min-ESS per gradient over step x " +
                   ", ".join(f"{f:g}" for f in p["config"]["step_factors"]),
         *cells(lambda k: g(max(r["ess_per_eval"] for r in p["tuning"][k]) /
                            max(next(r["ess_per_eval"] for r in p["tuning"][k] if r["factor"] == 1.0), 1e-300))),
         "all need tuning; HMC the most (step and length)"],
    ]
    return rows


def figures(p: dict) -> list[tuple[str, object, str]]:
    """``[(file name, figure, caption)]`` for the measured Table 1."""
    out = []
    fig, axes = figure(3, width=4.2, height=3.6)
    for ax, tname in zip(axes[:2], ("isotropic", "ill-conditioned")):
        for k in KERNELS:
            rows = p["efficiency"][tname][k]
            d = [r["dim"] for r in rows]
            e = [r["ess_per_eval"] for r in rows]
            slope = p["exponents"][tname][k]
            ax.loglog(d, e, "o-", color=COLORS[k], label=f"{k}: fit d^{slope:.2f}")
            if tname == "isotropic" and e[0] > 0:
                ax.loglog(d, [e[0] * (x / d[0]) ** THEORY_EXPONENT[k] for x in d], ":",
                          color=COLORS[k], lw=1)
        ax.set(xlabel="dimension d", ylabel="min-ESS per gradient (MH: per density)",
               title=f"{tname} Gaussian" + (" (dotted: theory)" if tname == "isotropic" else ""))
        log_ticks(ax, p["config"]["dims"])
        ax.legend(fontsize=7)
    for k in KERNELS:
        rows = p["efficiency"]["isotropic"][k]
        axes[2].loglog([r["dim"] for r in rows], [r["ess_per_s"] for r in rows], "o-",
                       color=COLORS[k], label=k)
    axes[2].set(xlabel="dimension d", ylabel="min-ESS per second", title="isotropic, per second")
    log_ticks(axes[2], p["config"]["dims"])
    axes[2].legend(fontsize=7)
    out.append(("table1_efficiency.png", fig, "Efficiency against dimension: min-ESS per "
                "gradient on the isotropic and the ill-conditioned Gaussian with fitted exponents "
                "(dotted: the optimal-scaling theory), and per second."))
    fig, axes = figure(3, 2, width=4.2, height=3.3)
    for k in KERNELS:
        acf = p["acf"][k]
        axes[0].plot(range(len(acf)), acf, ".-", color=COLORS[k], label=k)
    axes[0].axhline(0, color="gray", lw=0.6)
    axes[0].set(xlabel="lag", ylabel="autocorrelation of x_1",
                title=f"autocorrelation, d = {p['config']['acf_dim']}")
    axes[0].legend(fontsize=7)
    axes[1].bar(KERNELS, [1e3 * p["cost"][k]["s_per_iter"] for k in KERNELS],
                color=[COLORS[k] for k in KERNELS])
    for i, k in enumerate(KERNELS):
        axes[1].text(i, 1e3 * p["cost"][k]["s_per_iter"], f"{p['cost'][k]['evals_per_iter']:.0f} "
                     "grad" if k != "MH" else "0 grad", ha="center", va="bottom", fontsize=8)
    axes[1].set(xlabel="kernel", ylabel="ms per iteration", title="cost per step")
    for k in KERNELS:
        c = p["far_start"][k]
        axes[2].loglog([t for t in c["time"]], [max(e, 1e-3) for e in c["error"]], "-",
                       color=COLORS[k], label=k)
    axes[2].axhline(p["config"]["far_tol"], color="gray", ls=":", lw=0.8)
    axes[2].set(xlabel="wall-clock seconds", ylabel="max |ensemble mean| / sd",
                title=f"from a far start x0 = {p['config']['far_start']:g}")
    log_ticks(axes[2])
    axes[2].legend(fontsize=7)
    axes[3].bar(KERNELS, [p["ring"][k]["hops_per_1000"] for k in KERNELS],
                color=[COLORS[k] for k in KERNELS])
    axes[3].set(xlabel="kernel", ylabel="mode hops per 1000 steps", title="8-mode ring")
    for k in KERNELS:
        rows = p["mixture"][k]
        axes[4].semilogy([r["separation"] for r in rows], [max(r["hops_per_1000"], 1e-2) for r in rows],
                         "o-", color=COLORS[k], label=k)
    axes[4].set(xlabel="separation of the two modes [sd]", ylabel="hops per 1000 steps (floor 0.01)",
                title="two modes, growing separation")
    axes[4].legend(fontsize=7)
    for k in KERNELS:
        rows = p["tuning"][k]
        axes[5].loglog([r["factor"] for r in rows], [r["ess_per_eval"] for r in rows], "o-",
                       color=COLORS[k], label=f"{k}, step")
    if p.get("tuning_length"):
        rows = p["tuning_length"]
        axes[5].loglog([r["factor"] for r in rows], [r["ess_per_eval"] for r in rows], "s--",
                       color=COLORS["HMC"], label="HMC, length L")
    axes[5].set(xlabel="factor on the adapted value", ylabel="min-ESS per gradient",
                title="tuning around the adapted step")
    log_ticks(axes[5], p["config"]["step_factors"])
    axes[5].legend(fontsize=7)
    out.append(("table1_rows.png", fig, "The other rows of Table 1: autocorrelation, cost per "
                "step, convergence from a far start against wall time, mode hopping on the ring "
                "and on two modes at growing separation, and efficiency around the adapted step."))
    return out


def _summary(p: dict) -> str:
    """What this run measured, in one sentence per claim (numbers, not adjectives)."""
    iso = p["efficiency"]["isotropic"]
    best = max(KERNELS, key=lambda k: iso[k][-1]["ess_per_eval"])
    sep = p["config"]["separations"][-1]
    hops = {k: p["mixture"][k][-1]["hops_per_1000"] for k in KERNELS}
    hopper = max(KERNELS, key=hops.get)
    cost = max(KERNELS, key=lambda k: p["cost"][k]["s_per_iter"])
    return (f"Where the measurement and the course's words differ, the measurement is what this "
            f"code does. In this run {best} has the most effective samples per gradient at "
            f"d = {p['config']['dims'][-1]}; {cost} costs the most per iteration; between two modes "
            f"{sep:g} sd apart {hopper} hops most often ({hops[hopper]:.2f} per 1000 steps, "
            + ", ".join(f"{k} {hops[k]:.2f}" for k in KERNELS if k != hopper) + ").")


def chapter(ctx) -> ChapterResult:
    """Measure Table 1 at the budget's size and show it."""
    cfg = config_for(ctx.budget)
    with ctx.clock() as c:
        payload = measure(cfg, log=lambda s: None)
    made = figures(payload)
    bad = [f"{k} d={r['dim']} ({t})" for t, v in payload["efficiency"].items() for k, rows in v.items()
           for r in rows if r["max_rhat"] > 1.1]
    warnings = []
    if bad:
        stamp = not_converged(made[0][1], f"R-hat > 1.1 in {len(bad)} of "
                                          f"{2 * len(KERNELS) * len(cfg.dims)} runs")
        warnings.append(stamp + " Those runs: " + ", ".join(bad) + ". Run dcourse demo --chapter "
                        "table1 --full for longer chains.")
    figs = [ctx.figure(fig, name, caption) for name, fig, caption in made]
    numbers = [Measure(f"{k}: fitted exponent of min-ESS per gradient (theory {THEORY_EXPONENT[k]:.2f})",
                       payload["exponents"]["isotropic"][k]) for k in KERNELS]
    numbers.append(Measure("every row, one run", len(KERNELS), "kernels", c.seconds))
    return ChapterResult(
        text=["The course compares MH, Langevin and Hamiltonian Monte Carlo in words. Here every "
              "row is measured, on the same targets and in the same run: each kernel adapts its "
              "step on the same warm-up, HMC integrates for a fixed time, and efficiency is the "
              "worst coordinate's effective sample size per gradient. The fitted exponents stand "
              "beside the optimal-scaling theory; with short chains they are rough, and the "
              "longer runs of make bench (benchmarks/table1.md) tighten them.",
              _summary(payload)],
        equation=["min-ESS per gradient ∝ d^(-1) (MH, per density), d^(-1/3) (MALA), "
                  "d^(-1/4) (HMC, fixed integration time)"],
        figures=figs, numbers=numbers,
        tables=[Table(f"Table 1, measured ({ctx.budget} budget, {c.seconds:.0f} s)", HEADER,
                      table_rows(payload))],
        warnings=warnings)
