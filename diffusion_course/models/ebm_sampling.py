"""Negative samples for the energy-based model, drawn with the sampler core's kernels.

The EBM passes itself to the kernels as a target: ``EnergyTarget.log_prob(x)``
is f_theta(x) on flattened inputs ``(chains, dim)``. Its score grad_x f is
taken by the core (``samplers.targets.log_prob_and_score``) with autograd on
``x`` only: the network's parameters are never touched and nothing here
re-implements a Langevin or Metropolis step.

Samplers, by config name:

- ``"ula"``:  ``samplers.ULA(h)``, x' = x + h grad f + sqrt(2h) xi (biased for finite h).
- ``"mala"``: ``samplers.MALA(h)``, the same proposal plus the MH test (exact).
- ``"mh"``:   ``samplers.RandomWalkMH(h)``, proposal x + h xi, no gradient.
- ``"decoupled_noise"``: the heuristic of many EBM papers,
  x' = x + a grad f + sigma xi with a (``step_size``) and sigma (``noise_scale``)
  chosen independently. **This is not ULA** unless sigma = sqrt(2a). It *is*
  ULA on the tempered density p^(1/T) with T = sigma^2 / (2a) and step
  h = sigma^2 / 2 (course's tempered update), so it is run as the core's
  ``AnnealedLangevin`` with a constant temperature; typical settings
  (a = 10, sigma = 0.005) put T near 1e-6: almost noiseless gradient ascent.

``score_clip > 0`` clips the per-chain norm of grad f (Du & Mordatch 2019).
With MALA the chain stays exact (the clipped drift enters both proposal
densities of the Hastings ratio); with ULA it changes the dynamics.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from diffusion_course.samplers import MALA, ULA, AnnealedLangevin, AnnealingSchedule, RandomWalkMH
from diffusion_course.samplers.targets import score as core_score

__all__ = ["EnergyTarget", "ClippedScore", "build_kernel", "run_chains", "ChainReport"]


class EnergyTarget:
    """A sampler target over flattened inputs: ``log_prob(x) = f(x)``, ``(..., dim) -> (...)``.

    ``energy_fn`` maps ``(..., dim)`` to ``(...)``. No gradient method is
    offered, so kernels take the score with autograd on ``x`` alone.
    """

    def __init__(self, energy_fn) -> None:
        self.energy_fn = energy_fn

    def log_prob(self, x: torch.Tensor) -> torch.Tensor:
        """f(x): ``(..., dim) -> (...)``."""
        return self.energy_fn(x)


class ClippedScore:
    """A target whose score is clipped to norm ``max_norm`` per chain; log_prob unchanged.

    ``grad_log_prob(x) = s * min(1, max_norm / ||s||)`` with s the core's score
    of ``inner`` at ``x: (chains, dim)``.
    """

    def __init__(self, inner, max_norm: float) -> None:
        if not max_norm > 0:
            raise ValueError(f"max_norm must be > 0, got {max_norm}")
        self.inner, self.max_norm = inner, float(max_norm)

    def log_prob(self, x: torch.Tensor) -> torch.Tensor:
        return self.inner.log_prob(x)

    def grad_log_prob(self, x: torch.Tensor) -> torch.Tensor:
        s = core_score(self.inner, x)
        norm = s.norm(dim=-1, keepdim=True)
        return s * torch.clamp(self.max_norm / norm.clamp_min(1e-30), max=1.0)


def build_kernel(name: str, step_size: float, noise_scale: float = 0.0):
    """The core kernel for a config's ``sampler`` name (see the module docstring).

    Raises ``ValueError`` naming ``sampler`` / ``step_size`` / ``noise_scale``.
    """
    if not step_size > 0:
        raise ValueError(f"step_size must be > 0, got {step_size}")
    if name == "ula":
        return ULA(step_size=step_size)
    if name == "mala":
        return MALA(step_size=step_size)
    if name == "mh":
        return RandomWalkMH(scale=step_size)
    if name == "decoupled_noise":
        if not noise_scale > 0:
            raise ValueError(f"noise_scale must be > 0 for sampler decoupled_noise, got {noise_scale}")
        temperature = noise_scale * noise_scale / (2.0 * step_size)
        level = torch.tensor([temperature], dtype=torch.float64)
        schedule = AnnealingSchedule(level, torch.ones_like(level), "temperature")
        return AnnealedLangevin(step_size=0.5 * noise_scale * noise_scale, schedule=schedule)
    raise ValueError(f"sampler must be one of ula, mala, mh, decoupled_noise; got {name!r}")


@dataclass(frozen=True)
class ChainReport:
    """What a batch of negative chains did: mean acceptance probability over
    steps and chains, the fraction of chains that hit at least one divergence,
    and the gradient evaluations spent per chain."""

    accept_rate: float
    divergent_frac: float
    grad_evals: int


def run_chains(kernel, target, x0: torch.Tensor, num_steps: int,
               generator: torch.Generator | None = None):
    """Run ``num_steps`` steps of ``kernel`` on ``target`` from ``x0: (chains, dim)``.

    ``init`` is called on ``x0`` first, so cached log-probs and scores belong
    to the current target (the EBM changes between calls). Returns
    ``(x, report)``: the final positions ``(chains, dim)``, detached, and a
    ``ChainReport``.
    """
    if not (isinstance(num_steps, int) and num_steps >= 1):
        raise ValueError(f"num_steps must be an int >= 1, got {num_steps!r}")
    state = kernel.init(x0.detach(), target)
    accept = torch.zeros((), dtype=x0.dtype, device=x0.device)
    divergent = torch.zeros(x0.shape[0], dtype=torch.bool, device=x0.device)
    grads = 0
    for _ in range(num_steps):
        state, info = kernel.step(state, target, generator)
        accept = accept + torch.nan_to_num(info.accept_prob, nan=0.0).mean()
        divergent |= info.divergent
        grads += info.grad_evals
    report = ChainReport(accept_rate=(accept / num_steps).item(),
                         divergent_frac=divergent.float().mean().item(), grad_evals=grads)
    return state.x.detach(), report
