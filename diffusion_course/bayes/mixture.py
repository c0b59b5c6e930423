"""Worked problem 1: Welling & Teh's two-parameter mixture posterior (their Sec. 5.1).

    theta_1 ~ N(0, 10),  theta_2 ~ N(0, 1),
    x_i ~ 1/2 N(theta_1, 2) + 1/2 N(theta_1 + theta_2, 2),   i = 1..100,

with data drawn at theta = (0, 1). The posterior is bimodal — the second mode
near (1, -1) swaps the two components — and two-dimensional, so the exact
posterior is a normalised grid and a sample histogram's total variation
against it is exact up to the grid. Parallel SGLD chains are one
``(chains, 2)`` parameter; each chain draws its own minibatch (with
replacement) every step.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

from ..metrics import density_grid, error_curve, grid_total_variation, histogram_grid
from ..optim import SGLD, ConstantStep, PolynomialDecay, ScheduleLR, minibatch_loss
from .collect import collect
from .config import check_positive, check_positive_int
from .report import plot_error_curves, plt, save_figure, write_json

PRIOR_VAR = (10.0, 1.0)
NOISE_VAR = 2.0
TRUE_THETA = (0.0, 1.0)


# ---------------------------------------------------------------------------
# The model


def make_data(num_data: int = 100, seed: int = 4, dtype=torch.float64) -> torch.Tensor:
    """``(num_data,)`` draws from the mixture at ``theta = (0, 1)``.

    Seed 4 gives a posterior with its two modes near (-0.3, 1.3) and
    (1.0, -1.3) (the paper's data had them near (0, 1) and (1, -1)), of masses
    0.51 and 0.49.
    """
    g = torch.Generator().manual_seed(seed)
    second = torch.rand(num_data, generator=g) < 0.5
    centre = torch.where(second, TRUE_THETA[0] + TRUE_THETA[1], TRUE_THETA[0]).to(dtype)
    return centre + math.sqrt(NOISE_VAR) * torch.randn(num_data, generator=g, dtype=dtype)


def log_likelihood(theta: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """``log p(x | theta)`` for ``theta (..., 2)`` and ``x (..., n)`` -> ``(..., n)``."""
    t1, t2 = theta[..., 0:1], theta[..., 1:2]
    const = -math.log(2.0) - 0.5 * math.log(2.0 * math.pi * NOISE_VAR)
    return torch.logaddexp(-(x - t1) ** 2 / (2 * NOISE_VAR),
                           -(x - t1 - t2) ** 2 / (2 * NOISE_VAR)) + const


def log_prior(theta: torch.Tensor) -> torch.Tensor:
    """``log p(theta)`` up to a constant, ``(..., 2)`` -> ``(...)``."""
    return -theta[..., 0] ** 2 / (2 * PRIOR_VAR[0]) - theta[..., 1] ** 2 / (2 * PRIOR_VAR[1])


def exact_cell_probs(x: torch.Tensor, box, resolution: int, subdivisions: int = 5) -> torch.Tensor:
    """Posterior mass of each cell of ``box = (a1, b1, a2, b2)``, ``(resolution, resolution)``.

    The shared ``density_grid`` on a grid ``subdivisions`` times finer (midpoint
    rule on the sub-cells), summed back to the coarse cells; normalised over
    the box (the mass outside is below 1e-6 for the default box).
    """
    r, s = resolution, subdivisions
    fine = density_grid(lambda t: log_likelihood(t, x).sum(-1) + log_prior(t), box, r * s,
                        dtype=x.dtype)
    return fine.reshape(r, s, r, s).sum((1, 3))


def sample_exact(x: torch.Tensor, num: int, generator: torch.Generator, box,
                 resolution: int = 400) -> torch.Tensor:
    """``(num, 2)`` exact draws from the grid posterior: a cell by its mass, then uniform in it.

    Exact up to the grid (cells of width ``(b - a) / resolution``).
    """
    probs = density_grid(lambda t: log_likelihood(t, x).sum(-1) + log_prior(t), box,
                         resolution, dtype=x.dtype)
    cell = torch.multinomial(probs.reshape(-1), num, replacement=True, generator=generator)
    ij = torch.stack([cell // resolution, cell % resolution], -1).to(x.dtype)
    lo = torch.tensor([box[0], box[2]], dtype=x.dtype)
    width = torch.tensor([box[1] - box[0], box[3] - box[2]], dtype=x.dtype) / resolution
    return lo + (ij + torch.rand(num, 2, generator=generator, dtype=x.dtype)) * width


def mode_a_mass(cell_probs: torch.Tensor) -> float:
    """Exact mass of mode A, ``theta_2 > 0`` (needs an even resolution on a box
    symmetric in theta_2)."""
    r2 = cell_probs.shape[1]
    if r2 % 2:
        raise ValueError(f"resolution must be even to split at theta_2 = 0, got {r2}")
    return float(cell_probs[:, r2 // 2:].sum())


# ---------------------------------------------------------------------------
# Sampling


def sgld_loss_fn(theta: torch.Tensor, x: torch.Tensor, batch_size: int, generator):
    """``() -> sum over chains of L~``, each chain with its own minibatch of ``x``."""
    num_data = x.shape[0]

    def loss():
        idx = torch.randint(0, num_data, (theta.shape[0], batch_size), generator=generator)
        batch = x[idx.to(x.device)]                                         # (chains, n)
        return minibatch_loss(log_likelihood(theta, batch), log_prior(theta), num_data).sum()

    return loss


@dataclass
class MixtureConfig:
    """Problem 1's settings (the paper: one example per step, step 0.01 -> 0.0001, gamma 0.55)."""

    problem: str = "mixture"
    data_seed: int = 4
    num_data: int = 100
    seed: int = 0
    chains: int = 100
    batch_size: int = 1
    num_steps: int = 10000
    burn_in: int = 500
    thin: int = 1
    lr_start: float = 0.01
    lr_end: float = 0.0001
    gamma: float = 0.55
    box: tuple[float, float, float, float] = (-1.5, 2.5, -3.0, 3.0)
    resolution: int = 40
    tv_target: float = 0.2
    temperature: float = 1.0  # 0: the same minibatch run without noise, i.e. SGD
    device: str = "cpu"

    def __post_init__(self):
        if self.problem != "mixture":
            raise ValueError(f"problem must be 'mixture', got {self.problem!r}")
        for name in ("num_data", "chains", "batch_size", "num_steps", "thin", "resolution"):
            check_positive_int(name, getattr(self, name))
        check_positive_int("burn_in", self.burn_in, minimum=0)
        for name in ("lr_start", "lr_end", "tv_target"):
            check_positive(name, getattr(self, name))
        check_positive("temperature", self.temperature, allow_zero=True)
        if self.lr_end > self.lr_start:
            raise ValueError(f"lr_end ({self.lr_end}) must be <= lr_start ({self.lr_start})")
        if self.box[0] >= self.box[1] or self.box[2] >= self.box[3]:
            raise ValueError(f"box must be (low1, high1, low2, high2) with low < high, got {self.box}")


def run_chains(cfg: MixtureConfig, x: torch.Tensor, init: torch.Tensor | None = None,
               progress: bool = False):
    """Run ``cfg.chains`` SGLD chains; return ``(trace, theta_final)``.

    Chains start from the prior unless ``init (chains, 2)`` is given.
    """
    device = torch.device(cfg.device)
    g = torch.Generator().manual_seed(cfg.seed)
    if init is None:
        scale = torch.tensor(PRIOR_VAR, dtype=x.dtype).sqrt()
        init = torch.randn(cfg.chains, 2, generator=g, dtype=x.dtype) * scale
    theta = torch.nn.Parameter(init.clone().to(device))
    opt = SGLD([theta], lr=cfg.lr_start, temperature=cfg.temperature, generator=g)
    schedule = (ConstantStep(cfg.lr_start) if cfg.lr_end == cfg.lr_start else
                PolynomialDecay.from_range(cfg.lr_start, cfg.lr_end, cfg.num_steps, cfg.gamma))
    trace = collect(opt, sgld_loss_fn(theta, x.to(device), cfg.batch_size, g), cfg.num_steps,
                    burn_in=cfg.burn_in, thin=cfg.thin, scheduler=ScheduleLR(opt, schedule),
                    progress=progress, desc="SGLD mixture")
    return trace, theta.detach()


def run(cfg: MixtureConfig, out_dir: str | Path | None = None, progress: bool = False,
        prefix: str = "") -> dict:
    """The worked problem: TV against wall time, mode masses, figures.

    Writes ``mixture.json``, ``mixture_tv.png`` and ``mixture_posterior.png``
    into ``out_dir`` when given. Returns the JSON's content.
    ``prefix`` is prepended to every file name.
    """
    start = time.perf_counter()
    x = make_data(cfg.num_data, cfg.data_seed)
    probs = exact_cell_probs(x, cfg.box, cfg.resolution)
    setup = time.perf_counter() - start
    trace, _ = run_chains(cfg, x, progress=progress)
    draws = trace.samples[0].cpu()                                          # (kept, chains, 2)
    curve = error_curve(draws, trace.times, lambda d: grid_total_variation(
        probs, histogram_grid(d, cfg.box, cfg.resolution), cfg.box, cfg.resolution),
        num_points=25, min_samples=1)
    curve = {"count": curve.num_samples.tolist(), "time": curve.time.tolist(),
             "error": curve.error.tolist()}
    hit = [t for t, e in zip(curve["time"], curve["error"]) if e <= cfg.tv_target]
    pooled = draws.reshape(-1, 2)
    result = {
        "config": asdict(cfg),
        "exact_mode_a_mass": mode_a_mass(probs),
        "sgld_mode_a_mass": float((pooled[:, 1] > 0).double().mean()),
        "final_tv": curve["error"][-1],
        "time_to_tv_target_s": hit[0] if hit else None,
        "sampling_time_s": float(trace.times[-1]),
        "exact_grid_time_s": setup,
        "tv_curve": curve,
    }
    if out_dir is not None:
        out = Path(out_dir)
        write_json(out / f"{prefix}mixture.json", result)
        plot_error_curves({f"SGLD, {cfg.chains} chains, batch {cfg.batch_size}": curve},
                          "total variation to the exact posterior",
                          "Mixture posterior (Welling & Teh 2011)", out / f"{prefix}mixture_tv.png",
                          hline=cfg.tv_target)
        _plot_posterior(probs, pooled, cfg, out / f"{prefix}mixture_posterior.png")
    return result


def _plot_posterior(probs, pooled, cfg, path):
    """Exact grid posterior beside the SGLD histogram on the same cells."""
    freq = histogram_grid(pooled, cfg.box, cfg.resolution)
    fig, axes = plt.subplots(1, 2, figsize=(8, 3.6), sharey=True)
    extent = (cfg.box[0], cfg.box[1], cfg.box[2], cfg.box[3])
    for ax, img, title in ((axes[0], probs, "exact posterior"), (axes[1], freq, "SGLD histogram")):
        ax.imshow(img.T.numpy(), origin="lower", extent=extent, aspect="auto", cmap="viridis")
        ax.set_title(title)
        ax.set_xlabel("theta_1")
    axes[0].set_ylabel("theta_2")
    return save_figure(fig, path)


__all__ = ["MixtureConfig", "make_data", "log_likelihood", "log_prior", "exact_cell_probs",
           "sample_exact", "mode_a_mass", "sgld_loss_fn", "run_chains", "run"]
