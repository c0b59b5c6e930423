"""Metropolis–Hastings with a proposal object, and the random walk as one such proposal.

``MetropolisHastings(proposal)`` is the gradient-free kernel of the core. A
proposal is any object with ``sample(x, generator) -> y`` and, when it is not
symmetric, ``log_density(to, from) -> log q(to | from)``; the kernel then
applies the Hastings correction q(x | y) / q(y | x), so asymmetric proposals
such as an independence sampler stay exact. The accept/reject test and the
per-chain select are the rules of ``rules.py``; the kernel never asks the
target for a gradient. Proposals defined elsewhere (the renderer's
primary-sample-space mutation) plug in here unchanged.

``RandomWalkMH(scale)`` is the kernel with the proposal ``GaussianRandomWalk``
(``y = x + scale * xi``, symmetric), kept as its own class because its scale is
the step size that adaptation tunes.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import torch

from .base import (Info, State, check_initial_log_prob, check_positions, check_step_size,
                   standard_normal, uniform)
from .compiled import check_compile, compiled, step_tensor
from .rules import metropolis_accept, metropolis_log_ratio, select
from .targets import require_log_prob

# ---------------------------------------------------------------------------
# Proposals


@dataclass(frozen=True)
class GaussianRandomWalk:
    """``y = x + scale * xi``, ``xi ~ N(0, I)``: symmetric, so it has no ``log_density``.

    scale: a float or a ``(dim,)`` tensor.
    """

    scale: Any = 1.0

    def __post_init__(self):
        check_step_size(self.scale, "scale")

    def sample(self, x: torch.Tensor, generator=None) -> torch.Tensor:
        """``(chains, dim) -> (chains, dim)``."""
        scale = torch.as_tensor(self.scale, dtype=x.dtype, device=x.device)
        return x + scale * standard_normal(x, generator)


def proposal_log_density(proposal):
    """The proposal's ``log q(to | from)`` as a function, or ``None`` if it is symmetric.

    ``log_density(to, from)`` is the name the core uses; ``log_prob(to, from)``
    is accepted as its older spelling. Raises ``ValueError`` naming ``proposal``
    unless it has a callable ``sample``.
    """
    if not callable(getattr(proposal, "sample", None)):
        raise ValueError(f"proposal: expected an object with sample(x, generator); got "
                         f"{type(proposal).__name__}")
    for name in ("log_density", "log_prob"):
        fn = getattr(proposal, name, None)
        if fn is not None:
            if not callable(fn):
                raise ValueError(f"proposal.{name}: expected a method (to, from) -> (chains,)")
            return fn
    return None


# ---------------------------------------------------------------------------
# The shared step


def _mh_test(state: State, target, y, log_u, log_q):
    """The step after its proposal ``y`` and coin ``log u`` are drawn: new point and test, per chain."""
    x = state.x
    lp_y = target.log_prob(y)
    if log_q is None:       # symmetric: q(x | y) = q(y | x) cancels
        log_ratio = metropolis_log_ratio(lp_y, state.log_prob)
    else:                   # Hastings: log q(x | y) - log q(y | x)
        log_ratio = metropolis_log_ratio(lp_y, state.log_prob, log_q(x, y), log_q(y, x))
    accepted, accept_prob = metropolis_accept(log_ratio, log_u)
    divergent = torch.isnan(lp_y) | (lp_y == float("inf")) | ~torch.isfinite(y).all(-1)
    return (select(accepted, y, x), torch.where(accepted, lp_y, state.log_prob), accepted,
            accept_prob, -log_ratio, divergent)


def _random_walk_test(state: State, target, scale, z, u):
    """The random walk's move and test after its float32 noise ``z`` and coin ``u`` are drawn."""
    x = state.x
    y = x + scale * z.to(x.dtype)
    return _mh_test(state, target, y, torch.log(u), None)


def _mh_step(proposal, log_q, state: State, target, generator, fused: bool = False):
    """One MH transition of all chains with ``proposal`` (``log_q``: its density or None).

    ``fused``: the test runs compiled (``samplers.compiled``); a given
    proposal's own draw stays eager, the random walk's move is fused too.
    """
    x = state.x
    if fused and isinstance(proposal, _RandomWalkScale):  # the same draws as its sample()
        z, u = standard_normal(x, generator, widen=False), uniform(x, generator)
        scale = step_tensor(proposal.scale, x)
        x_new, lp_new, accepted, accept_prob, energy_error, divergent = compiled(_random_walk_test)(
            state, target, scale, z, u)
        return (State(x=x_new, log_prob=lp_new, step=state.step + 1),
                Info(accept_prob, accepted, divergent, energy_error, grad_evals=0))
    y = proposal.sample(x, generator)
    if not isinstance(y, torch.Tensor) or y.shape != x.shape:
        raise ValueError(f"proposal.sample: expected a tensor of shape {tuple(x.shape)}, got "
                         f"{tuple(y.shape) if isinstance(y, torch.Tensor) else type(y).__name__}")
    log_u = torch.log(uniform(x, generator))
    test = compiled(_mh_test) if fused else _mh_test
    x_new, lp_new, accepted, accept_prob, energy_error, divergent = test(state, target, y, log_u, log_q)
    new = State(x=x_new, log_prob=lp_new, step=state.step + 1)
    return new, Info(accept_prob, accepted, divergent, energy_error, grad_evals=0)


def _mh_init(x: torch.Tensor, target, name: str) -> State:
    require_log_prob(target, name)
    check_positions(x, "x")
    lp = target.log_prob(x)
    check_initial_log_prob(lp, "x")
    return State(x=x, log_prob=lp)


# ---------------------------------------------------------------------------
# Kernels


@dataclass(frozen=True)
class MetropolisHastings:
    """Metropolis–Hastings with any proposal object.

    Args:
        proposal: ``sample(x, generator) -> y``, ``(chains, dim) -> (chains, dim)``,
            and optionally ``log_density(to, from) -> (chains,)``, the log of
            q(to | from) up to a constant (absent: symmetric, the ratio is
            p(y) / p(x)).

        compile: run the test (target included) through ``torch.compile``
            (``samplers.compiled``); the proposal draws eagerly.
    ``Info.accept_prob`` is each chain's min(1, ratio): what an expected-value
    estimator weights the proposal by.
    """

    proposal: Any
    compile: bool = False
    target_accept = 0.234  # Roberts, Gelman & Gilks (1997), for random walks
    adaptable = False

    def __post_init__(self):
        proposal_log_density(self.proposal)  # validates
        check_compile(self.compile, "MetropolisHastings")

    def init(self, x: torch.Tensor, target) -> State:
        """Cache log p(x) for ``x: (chains, dim)``; no gradient."""
        return _mh_init(x, target, "MetropolisHastings")

    def step(self, state: State, target, generator: torch.Generator | None = None):
        """One MH step for all chains; returns ``(State, Info)``."""
        return _mh_step(self.proposal, proposal_log_density(self.proposal), state, target, generator,
                        self.compile)


@dataclass(frozen=True)
class RandomWalkMH:
    """Metropolis–Hastings with a Gaussian random walk, or with a given proposal.

    Args:
        scale: random-walk standard deviation, a float or ``(dim,)`` tensor
            (the kernel's step size, tuned by adaptation).
        proposal: optional proposal object (see :class:`MetropolisHastings`)
            that replaces the random walk; it must give its density
            (``log_density(to, from)``, or ``log_prob(to, from)``), and the
            kernel adds the Hastings term.
        compile: as for :class:`MetropolisHastings`.
    """

    scale: Any = 1.0
    proposal: Any = None
    compile: bool = False
    target_accept = 0.234  # Roberts, Gelman & Gilks (1997)

    def __post_init__(self):
        check_compile(self.compile, "RandomWalkMH")
        if self.proposal is None:
            check_step_size(self.scale, "scale")
        elif proposal_log_density(self.proposal) is None:
            raise ValueError("proposal: RandomWalkMH needs its log_density(to, from) (or "
                             "log_prob(to, from)); use MetropolisHastings for a symmetric one")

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
        return _mh_init(x, target, "RandomWalkMH")

    def step(self, state: State, target, generator: torch.Generator | None = None):
        """One MH step for all chains; returns ``(State, Info)``."""
        if self.proposal is None:
            return _mh_step(_RandomWalkScale(self.scale), None, state, target, generator, self.compile)
        return _mh_step(self.proposal, proposal_log_density(self.proposal), state, target, generator,
                        self.compile)


class _RandomWalkScale:
    """``GaussianRandomWalk`` without its check: adaptation hands ``(chains, 1)`` scales
    every warm-up step, already checked by ``with_step_size``'s caller."""

    __slots__ = ("scale",)

    def __init__(self, scale):
        self.scale = scale

    sample = GaussianRandomWalk.sample


__all__ = ["MetropolisHastings", "RandomWalkMH", "GaussianRandomWalk", "proposal_log_density"]
