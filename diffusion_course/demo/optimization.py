"""Report chapters of the course's optimization part: SGD, SGLD, Bayesian inference with
SGD (course Sections 4.2-4.4), from the worked problems in ``diffusion_course.bayes``.

The problems compute; this file shortens them to the budget and draws. The SGLD
chapter does not show a short run as a result: when its chains have not mixed
(split R-hat above 1.01) or its mode masses are off by more than their noise, the
figure is stamped and the page says so (``mixture_problems``).
"""

from __future__ import annotations

import math

import torch

from ..bayes import linreg, mixture, wells
from ..metrics import error_curve, grid_total_variation, histogram_grid
from ..samplers.diagnostics import rhat
from .plotting import figure, log_ticks, not_converged
from .results import ChapterResult, Measure

__all__ = ["sgd", "sgld", "bayes_sgd", "mixture_problems"]

RHAT_MAX = 1.01  # split R-hat above this: the chains have not mixed (Vehtari et al. 2021)


def mixture_problems(draws: torch.Tensor, exact_a: float) -> list[str]:
    """Why an SGLD run on the two-mode mixture is not a converged result (may be empty).

    ``draws``: ``(num_samples, chains, 2)`` kept iterates; ``exact_a``: the exact
    mass of mode A (theta_2 > 0). Flags unmixed chains (largest split R-hat above
    ``RHAT_MAX``), a mode that holds under 1% of the pooled draws, and a mode-A
    mass more than three standard errors from the exact one, counting each chain
    as one draw (chains switch modes rarely, so their draws are not independent).
    """
    problems = []
    r = float(rhat(draws).max())
    if not r <= RHAT_MAX:  # NaN counts as unmixed
        problems.append(f"chains unmixed (R-hat {r:.2f} > {RHAT_MAX})")
    mass_a = float((draws[..., 1] > 0).double().mean())
    chains = draws.shape[1]
    if min(mass_a, 1 - mass_a) < 0.01:
        problems.append(f"a mode missed (mode-A mass {mass_a:.3f}, exact {exact_a:.3f})")
    elif abs(mass_a - exact_a) > 3 * math.sqrt(exact_a * (1 - exact_a) / chains):
        problems.append(f"mode-A mass {mass_a:.2f} against exact {exact_a:.2f}, beyond 3 standard "
                        f"errors of {chains} chains")
    return problems


def sgd(ctx) -> ChapterResult:
    """A double-well loss: SGD stays in the shallow well it starts in, SGLD visits the deep one."""
    cfg = wells.WellsConfig(chains=ctx.size(50, 200, 500), num_steps=ctx.size(200, 1500, 4000))
    with ctx.clock() as c:
        res = wells.run(cfg)
    fig, axes = figure(3, width=3.9, height=3.4)
    th = torch.linspace(-1.8, 1.8, 300, dtype=torch.float64)
    axes[0].plot(th, wells.loss(th, cfg.a, cfg.b), color="black")
    axes[0].axvline(cfg.start, color="tab:red", ls=":", label=f"start θ = {cfg.start}")
    axes[0].axvline(res["barrier"], color="gray", ls="--", label="barrier")
    axes[0].set(xlabel="θ", ylabel="loss U(θ)", title="a deep and a shallow well")
    axes[0].legend(fontsize=8)
    numbers = [Measure("exact deep-well mass of exp(-U / T)", res["exact_deep_mass"])]
    for label, run in res["runs"].items():
        occ = run["occupancy_every_100_steps"]
        axes[1].plot([100 * (i + 1) for i in range(len(occ))], occ, "o-", ms=3, label=label)
        curve = run["error_curve"]
        axes[2].loglog(curve["time"], [max(e, 1e-4) for e in curve["error"]], ".-", label=label)
        numbers += [Measure(f"{label}: final deep-well fraction", run["final_deep_fraction"], "",
                            run["wall_time_s"]),
                    Measure(f"{label}: chains that ever visited the deep well",
                            run["fraction_of_chains_that_visited_deep_well"])]
    axes[1].axhline(res["exact_deep_mass"], color="gray", ls=":", label="exact")
    axes[1].set(xlabel="step", ylabel="fraction of chains in the deep well",
                title=f"{cfg.chains} chains, lr {cfg.lr}")
    axes[1].legend(fontsize=8)
    axes[2].set(xlabel="wall-clock seconds", ylabel="|deep fraction - exact|",
                title="error against time")
    log_ticks(axes[2])
    axes[2].legend(fontsize=8)
    numbers.append(Measure("both runs", len(res["runs"]), "runs", c.seconds))
    return ChapterResult(
        text=["Stochastic gradient descent follows a noisy estimate of the loss's gradient from a "
              "minibatch. Read as a Markov chain, it is a Langevin step whose noise is whatever the "
              "minibatch gives and whose temperature nobody set: it settles in the minimum it "
              "falls into. Both runs below see the same gradient noise; only SGLD adds the "
              "injected Gaussian noise of the Langevin rule, and only it crosses the barrier."],
        equation=["θ_{k+1} = θ_k - η ∇L̃(θ_k),   L̃ = minibatch estimate of L"],
        figures=[ctx.figure(fig, "wells.png", "The double-well loss, the fraction of chains in its "
                            "deep well, and that fraction's error against time.")],
        numbers=numbers)


def sgld(ctx) -> ChapterResult:
    """Welling & Teh's two-mode posterior: SGLD's histogram against the exact grid posterior."""
    cfg = mixture.MixtureConfig(chains=ctx.size(50, 100, 400), num_steps=ctx.size(300, 2000, 8000),
                                burn_in=ctx.size(50, 200))
    x = mixture.make_data(cfg.num_data, cfg.data_seed)
    probs = mixture.exact_cell_probs(x, cfg.box, cfg.resolution)
    with ctx.clock() as c:
        trace, _ = mixture.run_chains(cfg, x)
    draws = trace.samples[0].cpu()
    tv = lambda d: grid_total_variation(probs, histogram_grid(d, cfg.box, cfg.resolution), cfg.box,
                                        cfg.resolution)
    curve = error_curve(draws, trace.times, tv, num_points=15, min_samples=1)
    pooled = draws.reshape(-1, 2)
    fig, axes = figure(3, width=3.8, height=3.4)
    extent = tuple(cfg.box)
    for ax, img, title in ((axes[0], probs, "exact posterior"),
                           (axes[1], histogram_grid(pooled, cfg.box, cfg.resolution),
                            "SGLD histogram")):
        ax.imshow(img.T.numpy(), origin="lower", extent=extent, aspect="auto", cmap="viridis")
        ax.set(title=title, xlabel="θ1", ylabel="θ2")
    axes[2].loglog(curve.time, curve.error, "o-", label=f"SGLD, {cfg.chains} chains")
    axes[2].set(xlabel="wall-clock seconds", ylabel="total variation to the exact posterior",
                title="error against time")
    log_ticks(axes[2])
    log_ticks(axes[2], axis="y")
    axes[2].legend(fontsize=8)
    mass_a = float((pooled[:, 1] > 0).double().mean())
    exact_a = mixture.mode_a_mass(probs)
    numbers = [Measure("final grid total variation", float(curve.error[-1]), "", c.seconds),
               Measure("mode-A mass, SGLD", mass_a),
               Measure("mode-A mass, exact", exact_a),
               Measure(f"largest split R-hat of the {cfg.chains} chains", float(rhat(draws).max()))]
    problems = mixture_problems(draws, exact_a)
    warnings = [not_converged(fig, "; ".join(problems))] if problems else []
    outcome = ("here both modes of Welling and Teh's mixture, in roughly their exact proportions."
               if not problems else "that is the aim; this short run has not got there yet (see "
               "the warning).")
    return ChapterResult(
        text=["Stochastic gradient Langevin dynamics adds Gaussian noise of variance η to a "
              "stochastic-gradient step of size η/2 on the negative log posterior. As the step "
              "shrinks, the injected noise dominates the minibatch noise and the iterates "
              "sample the posterior instead of collapsing onto its mode: " + outcome],
        equation=["θ_{k+1} = θ_k - (η/2) ∇L̃(θ_k) + √η ξ_k,   "
                  "L̃(θ) = -log p(θ) - (N/n) Σ_{i∈batch} log p(x_i | θ)"],
        figures=[ctx.figure(fig, "mixture.png", "The exact posterior of the two-mode mixture, the "
                            "SGLD histogram on the same cells, and its total variation against "
                            "time.")],
        numbers=numbers, warnings=warnings)


def bayes_sgd(ctx) -> ChapterResult:
    """Linear regression: SGLD's covariance against the exact posterior, per step size."""
    cfg = linreg.LinRegConfig(chains=ctx.size(200, 1000, 2000), num_steps=ctx.size(250, 1500, 4000),
                              burn_in=ctx.size(50, 200))
    with ctx.clock() as c:
        res = linreg.run(cfg)
    fig, axes = figure(2, width=4.6, height=3.6)
    numbers = []
    for label, run in res["runs"].items():
        axes[0].loglog(run["time"], run["cov_error"], ".-", label=label)
        ratio = run["final_variance_ratio"][0]
        pred = run.get("predicted_ratio_with_minibatch")
        numbers.append(Measure(f"{label}: variance ratio SGLD / exact (first coordinate)"
                               + (f", predicted {pred[0]:.3f}" if pred else ""), ratio))
    labels = [k for k in res["runs"] if "predicted_ratio_with_minibatch" in res["runs"][k]]
    lrs = [float(k.split("=")[1]) for k in labels]
    axes[1].semilogx(lrs, [res["runs"][k]["final_variance_ratio"][0] for k in labels], "o",
                     label="measured")
    axes[1].semilogx(lrs, [res["runs"][k]["predicted_ratio_with_minibatch"][0] for k in labels],
                     "k--", label="predicted (discretization + minibatch)")
    axes[1].axhline(1.0, color="gray", ls=":", label="exact posterior")
    axes[1].set(xlabel="constant step size η", ylabel="variance ratio SGLD / exact",
                title="the price of a constant step")
    log_ticks(axes[1], lrs)
    axes[1].legend(fontsize=8)
    axes[0].set(xlabel="wall-clock seconds", ylabel="relative covariance error",
                title=f"{cfg.chains} chains, batch {cfg.batch_size} of {cfg.num_data}")
    log_ticks(axes[0])
    axes[0].legend(fontsize=7)
    numbers.append(Measure("all step sizes", len(res["runs"]), "runs", c.seconds))
    return ChapterResult(
        text=["Bayesian inference asks for the whole posterior, not its mode. With SGLD the "
              "optimizer's iterates are the posterior draws, at the cost of an error that grows "
              "with the step: a constant step inflates the covariance by a predictable factor "
              "(the discretization and the minibatch noise both add to it); a decaying step "
              "removes it slowly. Linear regression with a Gaussian prior has an exact "
              "posterior, so the inflation is measured, not guessed."],
        equation=["p(θ | x) ∝ p(θ) Π_i p(x_i | θ)",
                  "E[f(θ) | x] ≈ (1/K) Σ_k f(θ_k),   θ_k from SGLD"],
        figures=[ctx.figure(fig, "linreg.png", "Covariance error against time for each step size, "
                            "and the measured against the predicted variance inflation.")],
        numbers=numbers)
