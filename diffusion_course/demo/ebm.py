"""Report chapter on energy-based models (course Section 5.2): contrastive divergence on
8 Gaussians.

Trains ``configs/ebm_toy2d.yaml`` (shortened to the budget) through the shared
training loop, then draws the learned density exp(f) beside the true one and
samples the model with two kernels of the sampler core, ULA and MALA (ULA has
no accept/reject step, so no acceptance is shown for it). The relative
importance exp(f(x) - f(x')) of a mode centre against the origin needs no
partition function.

A short run is not shown as a result: when the learned density misses a mode
(``missed_modes``) or the sampling chains on the model have not mixed (split
R-hat above 1.01), the figure is stamped and the page says so.
"""

from __future__ import annotations

import math
from pathlib import Path

import torch

from ..data import toy_density
from ..metrics import density_grid, grid_mode_mass
from ..samplers import MALA, ULA
from ..samplers.diagnostics import rhat
from .plotting import figure, not_converged
from .results import ChapterResult, Measure
from .trained import trained_model

__all__ = ["chapter", "missed_modes", "short_run_problems"]

_CONFIG = Path(__file__).resolve().parents[2] / "configs" / "ebm_toy2d.yaml"
RHAT_MAX = 1.01  # split R-hat above this: the chains have not mixed (Vehtari et al. 2021)
HELD = 0.75  # a mode is held when the model keeps this share of its true mass near its centre


def missed_modes(grid: torch.Tensor, box) -> tuple[int, float]:
    """Modes of 8 Gaussians that a learned grid density misses, and its mass near the modes.

    ``grid``: ``(r, r)`` cell probabilities over ``box`` (``density_grid``). Per
    mode, the mass within two standard deviations of its centre, where the true
    density holds (1 - e^-2)/8; the mode is missed when the model keeps less
    than ``HELD`` of that (a ring through the centres keeps 0.63 of it).
    Returns ``(missed, mass in all 8 disks)``; the truth's disk mass is 1 - e^-2.
    """
    truth = toy_density("eight_gaussians")
    mass = grid_mode_mass(grid, truth.centers(dtype=torch.float64), 2 * truth.std, box)
    target = (1 - math.exp(-2.0)) / 8
    return int((mass < HELD * target).sum()), float(mass.sum())


def short_run_problems(grid: torch.Tensor, box, rhats: dict[str, float]) -> list[str]:
    """Why this run is not a converged result: missed modes, unmixed chains (may be empty).

    ``rhats``: kernel name -> the largest split R-hat of its chains on the model.
    """
    problems = []
    missed, disk = missed_modes(grid, box)
    if missed:
        problems.append(f"the learned density holds {8 - missed} of 8 modes (mass within 2 sd of "
                        f"the centres {disk:.2f}, true {1 - math.exp(-2.0):.2f})")
    for name, value in rhats.items():
        if not value <= RHAT_MAX:  # NaN counts as unmixed
            problems.append(f"{name} chains on the model unmixed (R-hat {value:.2f} > {RHAT_MAX})")
    return problems


def chapter(ctx) -> ChapterResult:
    """Train the EBM, plot true vs learned density and ULA / MALA samples, grid KL vs time."""
    from ..train import load_config

    steps = ctx.size(40, 250, 1500)
    overrides = [f"train.steps={steps}", f"train.eval_every={ctx.size(steps // 2, steps // 5)}",
                 f"train.checkpoint_every={steps}", "model.hidden=[64, 64]",
                 "model.grid_resolution=100", "train.batch_size=128", "train.progress=false",
                 f"out_dir={ctx.out_dir / 'run'}"]
    t = trained_model(ctx, "ebm_toy2d", lambda: load_config(_CONFIG, overrides))
    model = t.model
    first, last = t.records[0], t.records[-1]
    box = model.grid_box
    true = density_grid(lambda x: toy_density("eight_gaussians").log_prob(x).double(), box, 100)
    fig, axes = figure(5, width=2.9, height=3.1)
    learned = model.density_grid(100)
    for ax, (title, grid) in zip(axes[:2], [("true density", true), ("learned exp(f)", learned)]):
        ax.imshow(grid.T.numpy(), origin="lower", extent=box)
        ax.set(title=title, xlabel="x1", ylabel="x2")
    g = torch.Generator().manual_seed(0)
    numbers = t.numbers + [Measure("grid KL(true ‖ model) at the start", first["grid_kl"]),
                           Measure(f"grid KL(true ‖ model) after {last['step']} CD steps",
                                   last["grid_kl"])]
    rhats = {}
    for ax, kernel in zip(axes[2:4], [ULA(step_size=0.02), MALA(step_size=0.05)]):
        name = type(kernel).__name__
        with ctx.clock() as k:
            # the last half of the steps kept as draws, for R-hat
            res = model.sample_with(kernel, n=ctx.size(300, 1000), warmup=ctx.size(50, 150),
                                    num_samples=ctx.size(50, 150), adapt=None, generator=g)
        rhats[name] = float(rhat(res.samples).max())
        numbers.append(Measure(f"{name} chains on the model: largest split R-hat", rhats[name]))
        x = res.final_state.x.numpy()
        ax.scatter(x[:, 0], x[:, 1], s=1, alpha=0.5)
        ax.set(xlim=box[:2], ylim=box[2:], xlabel="x1", ylabel="x2")
        if getattr(kernel, "target_accept", None) is None:
            ax.set_title(f"{name} samples (no accept/reject)")
            numbers.append(Measure(f"{name} sampling of the model", "done", "", k.seconds))
        else:
            ax.set_title(f"{name} samples, accept {res.accept_rate:.2f}")
            numbers.append(Measure(f"{name} acceptance on the model", res.accept_rate, "", k.seconds))
    kl = [(r["wall_time"], r["grid_kl"]) for r in t.records
          if r.get("grid_kl") is not None and r.get("wall_time", 0) > 0]
    if kl:
        axes[4].plot(*zip(*kl), "o-")
    axes[4].set(xscale="log", yscale="log", xlabel="training seconds", ylabel="grid KL(true ‖ model)",
                title="error against time")
    from .plotting import log_ticks

    log_ticks(axes[4])
    log_ticks(axes[4], axis="y")
    for ax in axes[:4]:
        ax.set_aspect("equal")
    centre = torch.tensor([[4.0 / math.sqrt(2.0), 0.0]])
    ratio = model.relative_importance(centre, torch.zeros(1, 2)).item()
    numbers.append(Measure("relative importance p(mode centre) / p(origin) = exp(f(x) - f(x'))",
                           ratio))
    missed, _ = missed_modes(learned, box)
    numbers.append(Measure("modes of the 8 that the learned density holds", 8 - missed, "of 8"))
    problems = short_run_problems(learned, box, rhats)
    warnings = [not_converged(fig, "; ".join(problems))] if problems else []
    return ChapterResult(
        text=["An energy-based model is an unnormalized density exp(f_θ(x)): any network can be "
              "the energy, at the price of a partition function nobody can compute. Its gradient "
              "is the data's average of ∇f minus the model's average, and the model's average "
              "is taken over MCMC samples of the model itself (contrastive divergence), here "
              "persistent Langevin chains. Ratios of densities need no partition function.",
              f"The model shown is {t.source}."],
        equation=["p_θ(x) = exp(f_θ(x)) / Z(θ)",
                  "∇_θ log p_θ(x) = ∇_θ f_θ(x) - E_{x' ~ p_θ}[∇_θ f_θ(x')]"],
        figures=[ctx.figure(fig, "ebm_density.png", "True and learned densities on 8 Gaussians, "
                            "samples of the learned model by ULA and MALA, and the grid KL "
                            "against training time.")],
        numbers=numbers, warnings=warnings)
