"""Random-walk and general Metropolis–Hastings: the gradient-free kernel.

``RandomWalkMH(scale)`` proposes ``x + scale * xi``; given a proposal object
instead (anything with ``sample(x, generator)`` and ``log_prob(y, x)`` for
log q(y | x)), it applies the Hastings correction, so asymmetric proposals such
as an independence sampler stay exact. It never asks the target for a gradient.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import torch

from .base import (Info, State, check_initial_log_prob, check_positions, check_step_size,
                   standard_normal)
from .rules import metropolis_accept, metropolis_log_ratio, select
from .targets import require_log_prob


@dataclass(frozen=True)
class RandomWalkMH:
    """Metropolis–Hastings with a Gaussian random walk or a given proposal.

    Args:
        scale: random-walk standard deviation, a float or ``(dim,)`` tensor
            (the kernel's step size, tuned by adaptation).
        proposal: optional object with ``sample(x, generator) -> y`` and
            ``log_prob(y, x) -> log q(y | x)``, ``(chains, dim) -> (chains,)``;
            replaces the random walk and adds the Hastings term.
    """

    scale: Any = 1.0
    proposal: Any = None
    target_accept = 0.234  # Roberts, Gelman & Gilks (1997)

    def __post_init__(self):
        if self.proposal is None:
            check_step_size(self.scale, "scale")
        elif not (callable(getattr(self.proposal, "sample", None))
                  and callable(getattr(self.proposal, "log_prob", None))):
            raise ValueError("proposal must have sample(x, generator) and log_prob(y, x)")

    @property
    def step_size(self):
        return self.scale

    def with_step_size(self, step_size) -> "RandomWalkMH":
        return dataclasses.replace(self, scale=step_size)

    @property
    def adaptable(self) -> bool:
        return self.proposal is None

    def init(self, x: torch.Tensor, target) -> State:
        """Cache log p(x) for ``x: (chains, dim)``; no gradient."""
        require_log_prob(target, "RandomWalkMH")
        check_positions(x, "x")
        lp = target.log_prob(x)
        check_initial_log_prob(lp, "x")
        return State(x=x, log_prob=lp)

    def step(self, state: State, target, generator: torch.Generator | None = None):
        """One MH step for all chains; returns ``(State, Info)``."""
        x = state.x
        if self.proposal is None:
            scale = torch.as_tensor(self.scale, dtype=x.dtype, device=x.device)
            y = x + scale * standard_normal(x, generator)
            lp_y = target.log_prob(y)
            log_ratio = metropolis_log_ratio(lp_y, state.log_prob)
        else:
            y = self.proposal.sample(x, generator)
            lp_y = target.log_prob(y)
            log_ratio = metropolis_log_ratio(lp_y, state.log_prob,
                                             self.proposal.log_prob(x, y), self.proposal.log_prob(y, x))
        log_u = torch.log(torch.rand(x.shape[0], generator=generator, dtype=x.dtype, device=x.device))
        accepted, accept_prob = metropolis_accept(log_ratio, log_u)
        new = State(x=select(accepted, y, x), log_prob=torch.where(accepted, lp_y, state.log_prob),
                    step=state.step + 1)
        divergent = torch.isnan(lp_y) | (lp_y == float("inf")) | ~torch.isfinite(y).all(-1)
        return new, Info(accept_prob, accepted, divergent, -log_ratio, grad_evals=0)


__all__ = ["RandomWalkMH"]
