"""Worked problem 4: escaping local minima — SGD stays in its basin, SGLD visits the others.

The loss is the tilted double well

    U(theta) = a (theta^2 - 1)^2 + b theta,

with a shallow minimum near +1 and a deeper one near -1 (for b > 0), separated
by a barrier of about ``a - b`` at 0. Gradient descent started right of the
barrier converges to the shallow minimum and stays; SGLD at temperature ``T``
samples ``exp(-U / T)`` and crosses the barrier at Kramers' rate
``~ exp(-(a - b) / T)``, spending the exact Boltzmann fraction of its time in
each basin. Both runs get the same noisy gradient (Gaussian noise of sd
``grad_noise`` stands in for minibatch noise), so the difference is SGLD's
injected noise alone.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

from ..optim import SGLD
from .collect import collect
from .config import check_positive, check_positive_int
from .report import log_axes, plt, save_figure, write_json


def loss(theta: torch.Tensor, a: float, b: float) -> torch.Tensor:
    """``U(theta)``, elementwise: any shape -> same shape."""
    return a * (theta * theta - 1.0) ** 2 + b * theta


def deep_basin_mass(a: float, b: float, temperature: float = 1.0, box=(-3.0, 3.0),
                    resolution: int = 20000) -> float:
    """Exact Boltzmann mass of ``theta < theta_barrier`` under ``exp(-U / T)`` (midpoint rule).

    The barrier top is the middle root of ``U'(theta) = 4a theta (theta^2 - 1) + b = 0``.
    """
    roots = torch.tensor([4 * a, 0.0, -4 * a, b], dtype=torch.float64)
    barrier = _middle_root(roots)
    h = (box[1] - box[0]) / resolution
    t = box[0] + h * (torch.arange(resolution, dtype=torch.float64) + 0.5)
    w = torch.softmax(-loss(t, a, b) / temperature, 0)
    return float(w[t < barrier].sum())


def _middle_root(coeffs: torch.Tensor) -> float:
    """Middle real root of the cubic ``c0 x^3 + c1 x^2 + c2 x + c3`` (three real roots)."""
    c = coeffs / coeffs[0]
    companion = torch.zeros(3, 3, dtype=torch.float64)
    companion[0] = -c[1:]
    companion[1, 0] = companion[2, 1] = 1.0
    roots = torch.linalg.eigvals(companion)
    real = roots.real[roots.imag.abs() < 1e-9].sort().values
    if len(real) != 3:
        raise ValueError("the loss has a single well for these a, b (need |b| < 8a / (3 sqrt 3))")
    return float(real[1])


def barrier(a: float, b: float) -> float:
    """Position of the barrier top between the two wells."""
    return _middle_root(torch.tensor([4 * a, 0.0, -4 * a, b], dtype=torch.float64))


@dataclass
class WellsConfig:
    """Problem 4's settings."""

    problem: str = "wells"
    a: float = 2.0
    b: float = 0.5
    start: float = 1.2
    chains: int = 500
    num_steps: int = 4000
    lr: float = 0.01
    temperature: float = 1.0
    grad_noise: float = 1.0
    seed: int = 0
    device: str = "cpu"

    def __post_init__(self):
        if self.problem != "wells":
            raise ValueError(f"problem must be 'wells', got {self.problem!r}")
        check_positive_int("chains", self.chains)
        check_positive_int("num_steps", self.num_steps)
        for name in ("a", "lr", "temperature"):
            check_positive(name, getattr(self, name))
        check_positive("grad_noise", self.grad_noise, allow_zero=True)
        if abs(self.b) >= 8 * self.a / (3 * math.sqrt(3)):
            raise ValueError(f"b must satisfy |b| < 8a / (3 sqrt 3) for two wells, got {self.b}")


def run_chains(cfg: WellsConfig, temperature: float, progress: bool = False):
    """SGLD (``temperature > 0``) or gradient descent (``0``) chains from ``cfg.start``.

    Both see ``grad U + grad_noise * N(0, 1)``, drawn from the same seed.
    Returns the trace (every step kept): ``samples[0]`` is ``(num_steps, chains)``.
    """
    g = torch.Generator().manual_seed(cfg.seed)
    theta = torch.nn.Parameter(torch.full((cfg.chains,), cfg.start, dtype=torch.float64,
                                          device=torch.device(cfg.device)))
    opt = SGLD([theta], lr=cfg.lr, temperature=temperature, generator=g)
    grad_gen = torch.Generator().manual_seed(cfg.seed + 1)

    def loss_fn():
        noise = torch.randn(cfg.chains, generator=grad_gen, dtype=theta.dtype).to(theta.device)
        # sum(theta * noise) adds `noise` to each chain's gradient: the stochastic-gradient part.
        return loss(theta, cfg.a, cfg.b).sum() + cfg.grad_noise * (
            theta * noise).sum()

    return collect(opt, loss_fn, cfg.num_steps, progress=progress,
                   desc=f"wells T={temperature:g}")


def run(cfg: WellsConfig, out_dir: str | Path | None = None, progress: bool = False,
        prefix: str = "") -> dict:
    """Deep-basin occupancy against time, SGD vs SGLD; writes ``wells.json``, ``wells.png``.

    ``prefix`` is prepended to every file name.
    """
    exact = deep_basin_mass(cfg.a, cfg.b, cfg.temperature)
    top = barrier(cfg.a, cfg.b)
    result = {"config": asdict(cfg), "barrier": top, "exact_deep_mass": exact, "runs": {}}
    traces = {}
    for label, temp in (("SGD", 0.0), (f"SGLD T={cfg.temperature:g}", cfg.temperature)):
        trace = run_chains(cfg, temp, progress)
        draws = trace.samples[0].cpu()                               # (steps, chains)
        deep = (draws < top).double()
        occupancy = deep.mean(1)                                             # per step
        ever = (deep.cummax(0).values).mean(1)                               # visited by then
        half = draws.shape[0] // 2
        # Error against run time: |occupancy - exact mass| at log-spaced steps.
        idx = torch.unique(torch.logspace(0, math.log10(len(occupancy)), 30).long()) - 1
        result["runs"][label] = {
            "error_curve": {"step": (idx + 1).tolist(), "time": trace.times[idx].tolist(),
                            "error": (occupancy[idx] - exact).abs().tolist()},
            "final_deep_fraction": float(occupancy[-1]),
            "time_average_deep_fraction": float(deep[half:].mean()),
            "fraction_of_chains_that_visited_deep_well": float(ever[-1]),
            "wall_time_s": float(trace.times[-1]),
            "occupancy_every_100_steps": occupancy[99::100].tolist(),
        }
        traces[label] = (draws, occupancy, result["runs"][label]["error_curve"])
    if out_dir is not None:
        out = Path(out_dir)
        write_json(out / f"{prefix}wells.json", result)
        _plot(cfg, traces, exact, top, out / f"{prefix}wells.png")
    return result


def _plot(cfg, traces, exact, top, path):
    fig, axes = plt.subplots(1, 3, figsize=(14, 3.8), gridspec_kw={"wspace": 0.45})
    t = torch.linspace(-2.0, 2.0, 400, dtype=torch.float64)
    u = loss(t, cfg.a, cfg.b)
    ax = axes[0]
    ax.plot(t, u, color="k", label="loss U")
    ax2 = ax.twinx()
    for label, (draws, _, _) in traces.items():
        half = draws[draws.shape[0] // 2:].reshape(-1)
        ax2.hist(half.clamp(-2, 2).numpy(), bins=80, density=True, alpha=0.5, label=label)
    boltz = torch.exp(-u / cfg.temperature)
    density = boltz / (boltz.sum() * (t[1] - t[0]))
    ax2.plot(t, density, "r--", lw=1, label="exp(-U/T), normalised")
    # SGD's histogram is a spike at the shallow minimum: cut it to keep SGLD's readable.
    ax2.set_ylim(0, 1.6 * float(density.max()))
    ax2.set_ylabel("density of positions")
    ax.set_ylabel("loss U")
    ax.set_xlabel("theta")
    ax.set_title("where the chains are (second half)")
    ax2.legend(fontsize=7)
    ax = axes[1]
    for label, (_, occ, _) in traces.items():
        ax.plot(torch.arange(1, len(occ) + 1), occ, label=label)
    ax.axhline(exact, color="r", ls="--", lw=1, label="exact deep-well mass")
    ax.set_xlabel("step")
    ax.set_ylabel(f"fraction of chains left of theta={top:.2f}")
    ax.set_title("deep-well occupancy")
    ax.legend(fontsize=7)
    ax = axes[2]
    for label, (_, _, curve) in traces.items():
        ax.plot(curve["time"], curve["error"], marker=".", label=label)
    log_axes(ax)
    ax.set_xlabel("wall-clock time (s)")
    ax.set_ylabel("|occupancy - exact mass|")
    ax.set_title("error against time")
    ax.legend(fontsize=7)
    return save_figure(fig, path)


__all__ = ["loss", "deep_basin_mass", "barrier", "WellsConfig", "run_chains", "run"]
