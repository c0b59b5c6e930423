"""Hamiltonian Monte Carlo with a (diagonal or dense) Euclidean metric.

The parts are separate and testable: the metric (momentum draws, kinetic
energy, velocity), the integrator (``integrators.leapfrog``) and the
Metropolis test on the total energy (``rules``). The proposal map
(x, p) -> leapfrog -> (x', -p') is an involution, which is what makes the
accept/reject exact.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass, field
from typing import Any

import torch

from .base import (Info, State, check_initial_log_prob, check_initial_score, check_positions,
                   check_step_size, divergence_mask, outside_support, standard_normal,
                   all_chains, own_chains, uniform)
from .integrators import leapfrog
from .rules import metropolis_accept, metropolis_log_ratio, select
from .targets import log_prob_and_score, require_log_prob, score
from .trajectory import QuarterPeriodRule

# A dense metric costs O(dim^2) per gradient and O(dim^3) per update: above this
# size (minutes per update at dim 10,000) a diagonal metric is the only sane choice.
DENSE_METRIC_MAX_DIM = 2048


class MetricSizeError(ValueError):
    """A dense metric asked for above ``DENSE_METRIC_MAX_DIM`` dimensions."""


class MetricPrecisionError(ValueError):
    """A dense metric whose condition number the chains' float type cannot represent."""


def check_dense_size(dim: int) -> None:
    """Raise ``MetricSizeError`` (suggesting the diagonal) above ``DENSE_METRIC_MAX_DIM``."""
    if dim > DENSE_METRIC_MAX_DIM:
        raise MetricSizeError(f"a dense metric in dim {dim} (> {DENSE_METRIC_MAX_DIM}) costs "
                              f"O(dim^2) per gradient and O(dim^3) per update; use a diagonal "
                              "metric (adapt={'mass': 'diag'})")

# ---------------------------------------------------------------------------
# The metric


class Metric:
    """Kinetic energy K(p) = p^T M^{-1} p / 2 for an inverse mass matrix M^{-1}.

    inverse_mass: ``None`` (identity), ``(dim,)`` (diagonal) or ``(dim, dim)`` (dense).
    """

    def __init__(self, inverse_mass=None):
        self.inverse_mass = inverse_mass
        if inverse_mass is None:
            self.kind = "identity"
            return
        m = torch.as_tensor(inverse_mass)
        if not torch.isfinite(m).all():
            raise ValueError("inverse_mass must be finite")
        if m.dim() == 1:
            if not (m > 0).all():
                raise ValueError("a diagonal inverse_mass must be positive")
            self.kind, self._inv, self._sqrt_mass = "diag", m, m.rsqrt()
        elif m.dim() == 2 and m.shape[0] == m.shape[1]:
            check_dense_size(m.shape[0])
            self.kind, self._inv = "dense", 0.5 * (m + m.T)
            inv64 = self._inv.to(torch.float64)
            try:
                # p ~ N(0, M) as p = C z with M = C C^T, C cached once: a
                # matrix product per draw instead of a triangular solve. Factored
                # in float64 whatever the chains' type, then stored in it.
                mass = torch.cholesky_inverse(torch.linalg.cholesky(inv64))
                self._chol_mass = torch.linalg.cholesky(0.5 * (mass + mass.T)).to(m.dtype)
            except RuntimeError as err:
                raise ValueError("a dense inverse_mass must be symmetric positive definite") from err
            if m.dtype != torch.float64:
                # M^{-1} p mixes directions: its error relative to the narrowest one is
                # ~ eps * cond, so beyond cond = 1/eps the narrow directions are noise.
                eig = torch.linalg.eigvalsh(inv64)
                cond, limit = (eig[-1] / eig[0]).item(), 1.0 / torch.finfo(m.dtype).eps
                if not cond <= limit:
                    raise MetricPrecisionError(
                        f"a dense metric with condition number {cond:.3g} cannot be represented "
                        f"in {m.dtype} (limit 1/eps = {limit:.3g}): run the chains in float64, "
                        "or use a diagonal metric")
        else:
            raise ValueError(f"inverse_mass must be (dim,) or (dim, dim); got {tuple(m.shape)}")

    def check_dim(self, dim: int) -> None:
        if self.kind != "identity" and self._inv.shape[0] != dim:
            raise ValueError(f"inverse_mass is for dim {self._inv.shape[0]}, but x has dim {dim}")

    def sample_momentum(self, x: torch.Tensor, generator):
        """p ~ N(0, M) and its kinetic energy K(p), shapes ``(chains, dim)``, ``(chains,)``.

        With p = C z (M = C C^T), K(p) = p^T M^{-1} p / 2 = |z|^2 / 2, so the
        kinetic energy of a fresh momentum costs no product with M^{-1}.
        """
        z = standard_normal(x, generator)
        kinetic = 0.5 * torch.linalg.vecdot(z, z)
        if self.kind == "identity":
            return z, kinetic
        if self.kind == "diag":
            return z * self._sqrt_mass.to(x), kinetic
        return z @ self._chol_mass.to(x).T, kinetic

    def drift(self, step_size, like: torch.Tensor):
        """``(x, p) -> x + h M^{-1} p`` as one fused op, ``h`` folded in once per trajectory.

        step_size: a float or ``(chains, 1)``; like: a tensor of the chains' dtype/device.
        """
        h = step_size
        if self.kind == "identity":
            return (lambda x, p: torch.addcmul(x, h, p)) if isinstance(h, torch.Tensor) \
                else (lambda x, p: torch.add(x, p, alpha=h))
        if self.kind == "diag":
            scaled = h * self._inv.to(like)  # (dim,) or (chains, dim)
            return lambda x, p: torch.addcmul(x, scaled, p)
        inv = self._inv.to(like)
        if isinstance(h, torch.Tensor):
            return lambda x, p: torch.addcmul(x, h, p @ inv)
        return lambda x, p: torch.addmm(x, p, inv, alpha=h)

    def velocity(self, p: torch.Tensor) -> torch.Tensor:
        """dK/dp = M^{-1} p, ``(chains, dim)``."""
        if self.kind == "identity":
            return p
        if self.kind == "diag":
            return p * self._inv.to(p)
        return p @ self._inv.to(p)

    def kinetic(self, p: torch.Tensor) -> torch.Tensor:
        """K(p), ``(chains,)``."""
        return 0.5 * torch.linalg.vecdot(p, self.velocity(p))


# ---------------------------------------------------------------------------
# The kernel


def copied_with(kernel, **changes):
    """A shallow copy of the frozen dataclass ``kernel`` with ``changes`` set.

    Skips ``__post_init__``, so the metric's factorization is not recomputed
    (the warm-up changes the step at every iteration); the caller checks the
    new values.
    """
    new = copy.copy(kernel)
    for name, value in changes.items():
        object.__setattr__(new, name, value)
    return new


def metric_start(x: torch.Tensor, target, metric: Metric, kernel: str) -> State:
    """The checked start of a kernel on ``metric``: log p and its score at ``x: (chains, dim)``.

    ``x`` must be finite with as many columns as the metric, and log p and its
    score finite there; ``kernel`` names the caller in the error for a target
    without ``log_prob``.
    """
    require_log_prob(target, kernel)
    check_positions(x, "x")
    metric.check_dim(x.shape[1])
    lp, s = log_prob_and_score(target, x)
    check_initial_log_prob(lp, "x")
    check_initial_score(s, "x")
    return State(x=x, log_prob=lp, score=s)


def one_leapfrog_hmc(step_size, inverse_mass, metric: Metric,
                     divergence_threshold: float = 1000.0) -> "HMC":
    """HMC with one unjittered leapfrog of ``step_size`` on an existing ``metric``.

    The trial of the step-size search, and ChEES's transition: it shares the
    metric (``inverse_mass`` its matrix) instead of factorizing it again.
    """
    hmc = HMC(step_size=step_size, num_leapfrog=1, jitter=0.0,
              divergence_threshold=divergence_threshold)
    object.__setattr__(hmc, "inverse_mass", inverse_mass)
    object.__setattr__(hmc, "metric", metric)
    return hmc


@dataclass(frozen=True)
class HMC:
    """Hamiltonian Monte Carlo with a fixed (or warm-up adapted) number of leapfrog steps.

    ``HMC()`` with no arguments is a complete sampler under ``sample``'s
    default adaptation:

    * ``step_size=0.1`` is only a start: warm-up finds and dual-averages it.
    * ``num_leapfrog=None``: warm-up runs ``warmup_leapfrog`` (10) steps, then
      sets ``num_leapfrog`` by the quarter-period rule
      (``trajectory.QuarterPeriodRule``): a quarter period of the widest
      direction in the adapted metric's units, from the last warm-up draws
      (``result.extra["trajectory"]`` records it). Without warm-up it stays
      at ``warmup_leapfrog``. A given ``num_leapfrog`` is kept as given.
    * ``jitter=0.5``: each chain's step is ``h * (1 + jitter * (2u - 1))``,
      ``u ~ U(0, 1)`` every iteration, so the trajectory length varies over
      ``[0.5, 1.5] * h * L`` and never locks onto a periodic orbit (Neal
      2011, Sec. 5.4.2): a fixed ``h L`` near a whitened period ``2 pi``
      returns every proposal to its start (ESS ~100 of 128,000 draws).
    * ``max_leapfrog=1024`` caps the adapted length (NUTS's 2^10).

    Args:
        step_size: leapfrog step h (float, or ``(chains, 1)`` during warm-up).
        num_leapfrog: leapfrog steps per proposal, >= 1, or ``None`` (adapted).
        inverse_mass: ``None``, ``(dim,)`` or ``(dim, dim)``; set by adaptation.
        jitter: in ``[0, 1)``; 0 turns it off.
        divergence_threshold: an energy error above this (or non-finite) is a
            divergence (Stan's 1000). A proposal whose log-density is ``-inf``
            (outside the support) is rejected but not counted as one.
        max_leapfrog, warmup_leapfrog: the adapted length's cap, and the
            length used before it is known.
    """

    step_size: Any = 0.1
    num_leapfrog: int | None = None
    inverse_mass: Any = None
    jitter: float = 0.5
    divergence_threshold: float = 1000.0
    max_leapfrog: int = 1024
    warmup_leapfrog: int = 10
    metric: Metric = field(init=False, repr=False, compare=False)
    target_accept = 0.8  # Stan's and NumPyro's default
    adaptable = True

    def __post_init__(self):
        check_step_size(self.step_size)
        for name in ("num_leapfrog", "max_leapfrog", "warmup_leapfrog"):
            v = getattr(self, name)
            if name == "num_leapfrog" and v is None:
                continue
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
                raise ValueError(f"{name} must be an int >= 1; got {v!r}")
        if not 0.0 <= self.jitter < 1.0:
            raise ValueError(f"jitter must be in [0, 1); got {self.jitter}")
        object.__setattr__(self, "metric", Metric(self.inverse_mass))

    @property
    def steps(self) -> int:
        """The number of leapfrog steps a transition takes now."""
        return self.warmup_leapfrog if self.num_leapfrog is None else self.num_leapfrog

    def with_step_size(self, step_size) -> "HMC":
        """A copy with another step (a float, or ``(chains, 1)`` during warm-up).

        Copies rather than re-constructs, so the metric's factorization is
        not recomputed at every warm-up iteration.
        """
        check_step_size(step_size)
        return copied_with(self, step_size=step_size)

    def with_num_leapfrog(self, num_leapfrog: int) -> "HMC":
        return copied_with(self, num_leapfrog=int(num_leapfrog))

    def with_inverse_mass(self, inverse_mass) -> "HMC":
        return dataclasses.replace(self, inverse_mass=inverse_mass)

    def trial_kernel(self) -> "HMC":
        """One unjittered leapfrog with this step and metric: the step-size search's trial."""
        return copied_with(self, num_leapfrog=1, jitter=0.0)

    def trajectory_adapter(self, num_warmup: int, windows):
        """The warm-up adapter for ``num_leapfrog=None`` (else ``None``)."""
        return QuarterPeriodRule(num_warmup, windows) if self.num_leapfrog is None else None

    def init(self, x: torch.Tensor, target) -> State:
        """Cache log p and its score at ``x: (chains, dim)``."""
        return metric_start(x, target, self.metric, type(self).__name__)

    def _step_sizes(self, x, generator):
        """h, or per chain ``h * (1 + jitter * (2u - 1))`` drawn directly as a uniform, ``(chains, 1)``."""
        if self.jitter == 0.0:
            return self.step_size
        j = self.jitter
        u = torch.empty(all_chains(x.shape[0]), 1, dtype=x.dtype, device=x.device)
        return own_chains(u.uniform_(1.0 - j, 1.0 + j, generator=generator)) * self.step_size

    def transition(self, state: State, target, generator, num_leapfrog: int, h):
        """An HMC transition of ``num_leapfrog`` steps of size ``h`` (float or ``(chains, 1)``).

        Returns ``(State, Info, proposal)`` with ``proposal = (y, p_y)``, the
        trajectory's end before the accept/reject (ChEES reads it).
        """
        x = state.x
        p0, k0 = self.metric.sample_momentum(x, generator)
        # Only the trajectory's end needs log p: interior points ask for the score alone.
        y, p1, lp_y, s_y = leapfrog(x, p0, lambda z: log_prob_and_score(target, z), h,
                                    num_leapfrog, self.metric.velocity,
                                    grad=(state.log_prob, state.score), drift=self.metric.drift(h, x),
                                    score_fn=lambda z: score(target, z))
        # The test on -H = log p - K; the flip p -> -p leaves K unchanged, so it is implicit.
        # A non-finite end has log ratio -inf, hence energy error +inf: rejected and divergent.
        k1 = self.metric.kinetic(p1)
        ### BEGIN SOLUTION hmc.3
        log_ratio = metropolis_log_ratio(lp_y - k1, state.log_prob - k0)
        ### END SOLUTION
        #: # TODO(hmc.3): the Metropolis log ratio on -H = log p(x) - K(p), end (y, k1 = K(p1))
        #: # against start (x, k0 = K(p0)).
        #: raise NotImplementedError("hmc.3")
        energy_error = -log_ratio  # H(end) - H(start)
        log_u = torch.log(uniform(x, generator))
        accepted, accept_prob = metropolis_accept(log_ratio, log_u)
        new = State(x=select(accepted, y, x), log_prob=torch.where(accepted, lp_y, state.log_prob),
                    score=select(accepted, s_y, state.score), step=state.step + 1)
        outside = outside_support(lp_y, y, s_y)
        divergent = divergence_mask(energy_error, self.divergence_threshold) & ~outside
        energy = torch.where(accepted, k1 - lp_y, k0 - state.log_prob)
        extra = {"energy": energy, "outside_support": outside}
        return new, Info(accept_prob, accepted, divergent, energy_error, num_leapfrog, extra), (y, p1)

    def step(self, state: State, target, generator=None):
        """One HMC transition for all chains; ``steps`` gradients per chain."""
        new, info, _ = self.transition(state, target, generator, self.steps,
                                       self._step_sizes(state.x, generator))
        return new, info


def hmc_proposal(x, p, grad_fn, step_size, num_steps, velocity=lambda p: p):
    """The deterministic HMC proposal map (x, p) -> (x', -p'), an involution.

    ``x, p: (chains, dim)``; ``grad_fn: x -> (log_prob, score)``. Exposed for
    tests and exercises; ``HMC.step`` uses the same leapfrog.
    """
    y, q, _, _ = leapfrog(x, p, grad_fn, step_size, num_steps, velocity)
    ### BEGIN SOLUTION hmc.2
    return y, -q
    ### END SOLUTION
    #: # TODO(hmc.2): return the end point and the momentum that makes the map its own inverse.
    #: raise NotImplementedError("hmc.2")


__all__ = ["HMC", "Metric", "hmc_proposal", "copied_with", "metric_start", "one_leapfrog_hmc", "MetricSizeError", "MetricPrecisionError",
           "DENSE_METRIC_MAX_DIM", "check_dense_size"]
