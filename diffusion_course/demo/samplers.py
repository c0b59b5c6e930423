"""The sampler tour of ``make demo``: the course's pictures of MCMC, and an error table.

Four pictures and one table, all from ``diffusion_course.samplers``:

1. a Markov chain growing toward its target: 4096 MALA chains started near
   the origin of the 8-mode ring, histograms after 0, 3, 15, 60 and 300
   steps beside the target, with the grid total variation to it;
2. Brownian motion, free (``integrators.brownian_motion``) and guided by the
   target (``integrators.euler_maruyama`` with the Langevin drift
   grad log p and diffusion sqrt(2), whose stationary law is the target);
3. random-walk MH, MALA and HMC paths from one start on a banana;
4. error against wall time of every kernel on that banana (exact moments),
   as a log-log figure, a CSV and a Markdown table.

Everything is seeded and runs in well under a minute on two CPU cores.
This file draws and tabulates; the kernels and integrators live in
``samplers/``.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import torch

from ..atomic import atomic_save_figure, atomic_write_text
from ..metrics import (
    cov_error,
    density_grid,
    error_curve,
    grid_total_variation,
    histogram_grid,
    mean_error,
)
from ..samplers import HMC, MALA, ULA, RandomWalkMH, brownian_motion, euler_maruyama, sample
from ..samplers.diagnostics import ess, rhat
from ..samplers.targets import GaussianMixture, Rosenbrock, score

RING_BOX = (-4.0, 4.0, -4.0, 4.0)
BANANA_BOX = (-2.5, 4.5, -2.0, 12.0)
# A wider banana than the benchmark's (x2 | x1 sd 0.5, not 0.1), so that every kernel's path is
# visible in 150 steps; its moments are as exact.
BANANA_SCALE = 0.5
GROWTH_STEPS = (0, 3, 15, 60, 300)

# ---------------------------------------------------------------------------
# Helpers


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def matplotlib_ticker():
    import matplotlib.ticker

    return matplotlib.ticker


def _save_fig(fig, path: Path) -> None:
    """Write a figure atomically and close it."""
    atomic_save_figure(fig, path, dpi=110, bbox_inches="tight")


def _save_text(text: str, path: Path) -> None:
    atomic_write_text(path, text)


def _contours(ax, target, box, resolution: int = 160) -> None:
    """Target density as filled contours over ``box``."""
    p = density_grid(target.log_prob, box, resolution, dtype=torch.float64)
    ax.imshow(p.T.numpy(), origin="lower", extent=box, aspect="auto", cmap="Greys")


def _generator(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


# ---------------------------------------------------------------------------
# 1. A chain growing toward its target


def chain_growth(out_dir: Path) -> str:
    """Histograms of 4096 MALA chains at increasing step counts against the ring's density."""
    plt = _plt()
    target = GaussianMixture.ring()
    g = _generator(0)
    x = 0.3 * torch.randn(4096, 2, generator=g, dtype=torch.float64)
    kernel = MALA(step_size=0.05)  # acceptance about 0.9 on modes of sd 0.35
    state = kernel.init(x, target)
    snapshots, done = {}, 0
    for steps in GROWTH_STEPS:
        for _ in range(steps - done):
            state, _ = kernel.step(state, target, g)
        done = steps
        snapshots[steps] = state.x.clone()
    p = density_grid(target.log_prob, RING_BOX, 60, dtype=torch.float64)
    fig, axes = plt.subplots(1, len(GROWTH_STEPS) + 1, figsize=(3.0 * (len(GROWTH_STEPS) + 1), 3.2))
    tvs = []
    for ax, (steps, xs) in zip(axes, snapshots.items()):
        h = histogram_grid(xs, RING_BOX, 60)
        tvs.append(grid_total_variation(p, h, RING_BOX, 60))
        ax.imshow(h.T.numpy(), origin="lower", extent=RING_BOX, cmap="viridis")
        ax.set_title(f"step {steps}: TV {tvs[-1]:.2f}", fontsize=9)
    axes[-1].imshow(p.T.numpy(), origin="lower", extent=RING_BOX, cmap="viridis")
    axes[-1].set_title("target density", fontsize=9)
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle("4096 MALA chains (h = 0.05) growing toward the 8-mode ring", fontsize=10)
    _save_fig(fig, out_dir / "chain_growth.png")
    return (f"chain_growth.png: 4096 MALA chains on the 8-mode ring after {list(GROWTH_STEPS)} "
            f"steps beside the target; grid total variation {tvs[0]:.2f} -> {tvs[-1]:.2f} "
            "(its floor is the histogram's own noise)")


# ---------------------------------------------------------------------------
# 2. Brownian motion, free and guided


def brownian(out_dir: Path) -> str:
    """Free Brownian paths and Langevin-diffusion paths (Euler–Maruyama) on the ring."""
    plt = _plt()
    target = GaussianMixture.ring()
    times = torch.linspace(0.0, 4.0, 801, dtype=torch.float64)
    g = _generator(1)
    x0 = torch.zeros(2000, 2, dtype=torch.float64)
    free = brownian_motion(x0, times, generator=g)  # (steps + 1, chains, 2)
    # dx = grad log p(x) dt + sqrt(2) dW: the Langevin diffusion, stationary at the target.
    guided = euler_maruyama(x0, lambda x, t: score(target, x), math.sqrt(2.0), times, generator=g)
    fig, axes = plt.subplots(1, 2, figsize=(9.5, 4.6))
    for ax, paths, title in ((axes[0], free, "free Brownian motion W(t)"),
                             (axes[1], guided, "guided: dx = grad log p dt + sqrt(2) dW")):
        _contours(ax, target, RING_BOX)
        end = paths[-1]
        ax.scatter(end[:, 0], end[:, 1], s=2, color="tab:orange", alpha=0.4, label="2000 endpoints, t = 4")
        for c in range(6):
            ax.plot(paths[:, c, 0], paths[:, c, 1], lw=0.7)
        ax.set_xlim(*RING_BOX[:2])
        ax.set_ylim(*RING_BOX[2:])
        ax.set_title(title, fontsize=10)
    axes[0].legend(fontsize=8, loc="lower left")
    # Free endpoints: Var W(4) = 4 per coordinate (exact); guided: the ring's variance.
    free_var = free[-1].var(0).mean().item()
    guided_var = guided[-1].var(0).mean().item()
    _save_fig(fig, out_dir / "brownian.png")
    return (f"brownian.png: 6 paths and 2000 endpoints of Brownian motion (endpoint variance "
            f"{free_var:.2f}, exact 4) and of the Langevin diffusion toward the ring (variance "
            f"{guided_var:.2f}, target {target.cov.diagonal().mean().item():.2f}), Euler–Maruyama, dt = 0.005")


# ---------------------------------------------------------------------------
# 3. MH, Langevin and HMC paths on one target


def _tuned(kernel, target, seed: int):
    """The kernel with step size (and HMC metric) adapted on 32 warm-up chains."""
    x0 = torch.tensor([[0.0, 0.5]], dtype=torch.float64) + 0.1 * torch.randn(
        32, 2, generator=_generator(seed), dtype=torch.float64)
    return sample(kernel, target, x0, 1, warmup=400, seed=seed).kernel


def paths(out_dir: Path) -> str:
    """One chain of each kernel from the same start, 150 steps, over the banana's density."""
    plt = _plt()
    target = Rosenbrock(scale=BANANA_SCALE)
    start = torch.tensor([[-1.5, 2.2]], dtype=torch.float64)
    kernels = {"random-walk MH": _tuned(RandomWalkMH(0.5), target, 2),
               "MALA (Langevin)": _tuned(MALA(0.01), target, 3),
               "HMC (20 leapfrog steps)": _tuned(HMC(0.05, 20, jitter=0.5), target, 4)}
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.4))
    lines = []
    for ax, (name, kernel) in zip(axes, kernels.items()):
        res = sample(kernel, target, start, 150, adapt=None, seed=5)
        xs = torch.cat([start, res.samples[:, 0]]).numpy()
        _contours(ax, target, BANANA_BOX)
        ax.plot(xs[:, 0], xs[:, 1], "-o", ms=2.5, lw=0.8, color="tab:red")
        ax.plot(*xs[0], "s", color="black", ms=6)
        ax.set_xlim(*BANANA_BOX[:2])
        ax.set_ylim(*BANANA_BOX[2:])
        h = float(torch.as_tensor(kernel.step_size).double().mean())
        ax.set_title(f"{name}: h = {h:.3g}, acceptance {res.accept_rate:.2f}", fontsize=9)
        lines.append(f"{name} acceptance {res.accept_rate:.2f}")
    fig.suptitle("150 steps from the same start (black square) on the banana", fontsize=10)
    _save_fig(fig, out_dir / "paths.png")
    return "paths.png: MH, MALA and HMC paths on the banana (" + ", ".join(lines) + ")"


# ---------------------------------------------------------------------------
# 4. Error against time


def error_table(out_dir: Path) -> list[str]:
    """Every kernel on the banana, 64 chains: error against wall time (PNG, CSV, Markdown)."""
    plt = _plt()
    target = Rosenbrock(scale=BANANA_SCALE)
    x0 = torch.tensor([1.0, 2.0], dtype=torch.float64) + torch.randn(
        64, 2, generator=_generator(6), dtype=torch.float64)
    runs = {}
    for name, kernel, adapt in (("RandomWalkMH", RandomWalkMH(0.5), "auto"),
                                ("MALA", MALA(0.01), "auto"),
                                ("HMC", HMC(0.05, 10, jitter=0.5), "auto")):
        runs[name] = sample(kernel, target, x0, 2000, warmup=300, adapt=adapt, seed=7)
    # ULA has no acceptance to tune against. An explicit Langevin step is stable only where
    # h * curvature < 2, and the banana's curvature 4 x1^2 / s^2 grows in its tails: a tenth of
    # MALA's adapted step keeps |x1| < 4 (3 sd) stable; what is left is ULA's O(h) bias.
    h = 0.1 * float(torch.as_tensor(runs["MALA"].kernel.step_size, dtype=torch.float64).median())
    runs["ULA"] = sample(ULA(h), target, x0, 2000, warmup=300, adapt=None, seed=7)
    rows, table = [], ["| kernel | wall s (warm-up + sampling) | grads / chain | mean error | "
                       "cov error | min bulk ESS | max R-hat |", "|---|---|---|---|---|---|---|"]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for name, res in runs.items():
        t = res.timestamps + res.warmup_time
        m = error_curve(res.samples, t, lambda d: mean_error(d, target.mean, target.cov), 12)
        c = error_curve(res.samples, t, lambda d: cov_error(d, target.cov), 12)
        per_chain_grads = (res.warmup_grad_evals + res.grad_evals_at) / x0.shape[0]
        for k, tk, me, ce in zip(m.num_samples, m.time, m.error, c.error):
            rows.append([name, int(k), f"{tk:.4f}", int(per_chain_grads[k - 1]), f"{me:.4g}", f"{ce:.4g}"])
        axes[0].loglog(m.time, m.error, ".-", label=name)
        axes[1].loglog(c.time, c.error, ".-", label=name)
        table.append(f"| {name} | {t[-1]:.2f} | {int(per_chain_grads[-1])} | {m.error[-1]:.3g} | "
                     f"{c.error[-1]:.3g} | {float(ess(res.samples).min()):.0f} | "
                     f"{float(rhat(res.samples).max()):.3f} |")
    for ax, label in zip(axes, ("max standardized mean error", "relative covariance error")):
        ax.set_ylim(top=min(ax.get_ylim()[1], 1e2))  # a blown-up chain must not flatten the rest
        ax.xaxis.set_minor_formatter(matplotlib_ticker().NullFormatter())
        ax.set_xlabel("wall time incl. warm-up [s]")
        ax.set_ylabel(label)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("Banana, 64 chains: error of the draws so far against wall time", fontsize=10)
    _save_fig(fig, out_dir / "error_vs_time.png")
    buf = io.StringIO()
    writer = csv.writer(buf)
    writer.writerow(["kernel", "draws_per_chain", "wall_time_s", "grads_per_chain", "mean_error",
                     "cov_error"])
    writer.writerows(rows)
    _save_text(buf.getvalue(), out_dir / "error_vs_time.csv")
    note = (f"\nBanana x1 ~ N(1, 1), x2 | x1 ~ N(x1^2, s^2), s = {BANANA_SCALE} (exact moments), 64 chains, "
            f"300 warm-up iterations, 2000 draws; HMC takes 10 jittered leapfrog steps; ULA uses a "
            f"tenth of MALA's adapted step, h = {h:.3g}. Mean error: max over coordinates of |mean - true| / true sd; "
            "cov error: relative Frobenius.\n")
    if not math.isfinite(cov_error(runs["ULA"].samples, target.cov)) or \
            mean_error(runs["ULA"].samples, target.mean, target.cov) > 10:
        note += ("\nULA has no accept/reject step: where the curvature 4 x1^2 / s^2 exceeds 2 / h "
                 "an explicit Langevin step is unstable, and chains that reach it run off to huge "
                 "values. MALA's Metropolis test rejects exactly those steps.\n")
    _save_text("\n".join(table) + "\n" + note, out_dir / "error_vs_time.md")
    best = min(runs, key=lambda n: float(mean_error(runs[n].samples, target.mean, target.cov)))
    return ["error_vs_time.png: log-log error of the moments against wall time, every kernel on the banana",
            "error_vs_time.csv: the same curves as numbers (kernel, draws, time, grads, errors)",
            f"error_vs_time.md: final error, ESS and R-hat per kernel (lowest mean error: {best})"]


# ---------------------------------------------------------------------------
# Entry point


def run(out_dir: Path) -> list[str]:
    """Write the tour's figures and tables into ``out_dir``; return one line per file."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with torch.no_grad():
        lines = [chain_growth(out_dir), brownian(out_dir), paths(out_dir)]
        lines += error_table(out_dir)
    return [f"{out_dir / line.split(':', 1)[0]}:{line.split(':', 1)[1]}" for line in lines]


__all__ = ["run", "chain_growth", "brownian", "paths", "error_table"]
