"""Replica exchange (parallel tempering) over any kernel of this package.

A ladder of inverse temperatures 1 = beta_0 > beta_1 > ... > beta_{R-1} is a
tensor dimension: every chain carries R replicas, replica r targeting
p(x)^beta_r, all R * chains rows stepped by the one base kernel in a single
batched call (row ``r * chains + c`` is replica r of chain c; the cold
replica's rows come first and are the draws). After each move, neighbours
(r, r+1) propose to exchange their states — the even pairs at even
iterations, the odd pairs at odd ones (the deterministic even-odd scheme of
Okabe et al. 2001 / Syed et al. 2021) — accepted with the exact Metropolis
ratio of the joint law prod_r p(x_r)^beta_r,

    log a = (beta_r - beta_{r+1}) (log p(x_{r+1}) - log p(x_r)),

through ``rules.metropolis_log_ratio`` and ``rules.metropolis_accept``.
Cached log-densities and scores move with the states, rescaled by the
ratio of the temperatures (p^beta's log-density and score are beta times
p's), so a swap costs no evaluation.

Warm-up (driven by ``sample``'s adapter hook) tunes, per temperature, the
base kernel's step by dual averaging toward its own target acceptance, and
the ladder toward equal swap rates: after each round (10, 20, 40, ...
iterations) the pairs' mean rejection probabilities r_k give the cumulative
barrier Lambda(beta) = sum of r_k below beta, and the new ladder puts its
points at equal steps of Lambda (Syed et al. 2021, Sec. 5.1), endpoints fixed.
Per-pair swap probabilities are recorded (``extra["swap_prob"]``).

A target given only by its score can be tempered (``tempered``: the score
of p^beta is beta * score), which serves ULA and annealed Langevin at one
temperature. It cannot be swapped: the ratio needs log p(x_j) - log p(x_i),
which a score determines only up to a line integral along a path —
estimating it would make the exchange inexact — so ``ReplicaExchange``
raises for such targets.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, replace
from typing import Any

import torch

from .adaptation import DualAveraging
from .base import Info, State, check_positions
from .rules import metropolis_accept, metropolis_log_ratio
from .targets import has_log_prob, log_prob_and_score

# ---------------------------------------------------------------------------
# Tempered targets


class TemperedScore:
    """The score of p^beta: ``beta * score``. ``beta``: a float or ``(rows,)`` matching x's rows."""

    def __init__(self, target, beta):
        self.target, self.beta = target, beta

    def _b(self, x):
        b = torch.as_tensor(self.beta, dtype=x.dtype, device=x.device)
        return b if b.dim() == 0 else b.reshape(x.shape[:-1])

    def grad_log_prob(self, x):
        """``(rows, dim) -> (rows, dim)``."""
        _, s = log_prob_and_score(self.target, x, need_log_prob=False)
        return self._b(x).unsqueeze(-1) * s if self._b(x).dim() else self._b(x) * s


class Tempered(TemperedScore):
    """p^beta with its log-density: ``beta * log p`` and ``beta * score``."""

    def log_prob_and_grad(self, x, need_log_prob: bool = True):
        lp, s = log_prob_and_score(self.target, x, need_log_prob)
        b = self._b(x)
        s = b.unsqueeze(-1) * s if b.dim() else b * s
        return (None if lp is None else b * lp), s

    def log_prob(self, x):
        return self._b(x) * self.target.log_prob(x)


def tempered(target, beta):
    """p^beta for any target: with ``log_prob`` when the target has one, else score-only."""
    return Tempered(target, beta) if has_log_prob(target) else TemperedScore(target, beta)


def geometric_ladder(num_temperatures: int, max_temperature: float) -> torch.Tensor:
    """``(R,)`` inverse temperatures 1 = beta_0 > ... > beta_{R-1} = 1 / max_temperature."""
    if num_temperatures < 2 or not max_temperature > 1:
        raise ValueError("need num_temperatures >= 2 and max_temperature > 1; got "
                         f"{num_temperatures}, {max_temperature}")
    r = torch.arange(num_temperatures, dtype=torch.float64) / (num_temperatures - 1)
    return max_temperature ** (-r)


def equal_rejection_ladder(betas: torch.Tensor, rejection: torch.Tensor) -> torch.Tensor:
    """New ladder with equal cumulative rejection between neighbours (Syed et al. 2021).

    betas: ``(R,)`` descending from 1; rejection: ``(R - 1,)`` mean rejection
    probability of each pair (r, r+1). Lambda is piecewise linear in beta
    between the old points; the new points sit at equal steps of it.
    """
    b = betas.flip(0)  # ascending
    rej = rejection.flip(0).clamp_min(1e-3)  # a floor keeps Lambda strictly increasing
    lam = torch.cat([rej.new_zeros(1), rej.cumsum(0)])
    goal = torch.linspace(0.0, float(lam[-1]), b.numel(), dtype=lam.dtype)
    k = torch.searchsorted(lam, goal).clamp(1, b.numel() - 1)
    frac = (goal - lam[k - 1]) / (lam[k] - lam[k - 1])
    new = b[k - 1] + frac * (b[k] - b[k - 1])
    new[0], new[-1] = b[0], b[-1]
    return new.flip(0)


# ---------------------------------------------------------------------------
# The kernel


@dataclass(frozen=True)
class TemperedState(State):
    """A ``State`` whose ``x`` is the cold replicas ``(chains, dim)``; ``replicas`` holds all
    ``R * chains`` rows of the base kernel's state, ``raw_log_prob`` their untempered log p,
    ``betas`` the ladder their cached (tempered) values belong to."""

    replicas: State | None = None
    raw_log_prob: torch.Tensor | None = None
    betas: torch.Tensor | None = None


@dataclass(frozen=True)
class ReplicaExchange:
    """Parallel tempering around ``kernel`` (any kernel of this package).

    Args:
        kernel: the base kernel, run at every temperature (its step is
            scaled per temperature by ``step_factors``).
        num_temperatures, max_temperature: a geometric ladder, unless
            ``betas`` ``(R,)`` (descending, ``betas[0] == 1``) is given.
        step_factors: ``(R,)`` factors on the base step per temperature
            (default ``beta^-1/2``, the scaling of a Gaussian's width).
        adapt_ladder: move the ladder toward equal swap rates in warm-up.
    Draws are the cold replicas; ``Info`` is theirs, except ``divergent``
    (any replica of the chain) and ``grad_evals`` (all R replicas' work).
    """

    kernel: Any
    num_temperatures: int = 8
    max_temperature: float = 10.0
    betas: Any = None
    step_factors: Any = None
    adapt_ladder: bool = True
    adaptable = True
    target_accept = None  # the loop adapts nothing itself; the adapter below does

    def __post_init__(self):
        if not (callable(getattr(self.kernel, "init", None)) and callable(getattr(self.kernel, "step", None))):
            raise ValueError("kernel must be a kernel of this package (init and step)")
        betas = geometric_ladder(self.num_temperatures, self.max_temperature) if self.betas is None \
            else torch.as_tensor(self.betas, dtype=torch.float64).reshape(-1)
        if betas.numel() < 2 or betas[0] != 1.0 or not (betas[1:] < betas[:-1]).all() or betas[-1] <= 0:
            raise ValueError("betas must start at 1 and decrease strictly to a positive value")
        object.__setattr__(self, "betas", betas)
        object.__setattr__(self, "num_temperatures", betas.numel())
        factors = betas.rsqrt() if self.step_factors is None \
            else torch.as_tensor(self.step_factors, dtype=torch.float64).reshape(-1)
        if factors.shape != betas.shape or not (factors > 0).all():
            raise ValueError(f"step_factors must be ({betas.numel()},) positive numbers")
        object.__setattr__(self, "step_factors", factors)

    @property
    def max_tree_depth(self):  # read by the run's checks when the base kernel is NUTS
        return getattr(self.kernel, "max_tree_depth", None)

    @property
    def divergence_threshold(self):
        return getattr(self.kernel, "divergence_threshold", 1000.0)

    @property
    def step_size(self):
        return getattr(self.kernel, "step_size", None)

    def with_ladder(self, betas=None, step_factors=None) -> "ReplicaExchange":
        new = copy.copy(self)
        if betas is not None:
            object.__setattr__(new, "betas", betas)
        if step_factors is not None:
            object.__setattr__(new, "step_factors", step_factors)
        return new

    def trajectory_adapter(self, num_warmup: int, windows):
        return LadderAdapter(num_warmup, self)

    # -- the pieces ----------------------------------------------------------

    def _rows(self, chains, like):
        return self.betas.to(like).repeat_interleave(chains)

    def _base(self, chains, like):
        """The base kernel with one step per row (its step times the temperature's factor)."""
        if not hasattr(self.kernel, "with_step_size"):
            return self.kernel
        f = self.step_factors.to(like).repeat_interleave(chains).unsqueeze(-1)
        return self.kernel.with_step_size(f * self.kernel.step_size)

    def _wrap(self, replicas: State, raw_lp, chains, step) -> TemperedState:
        return TemperedState(x=replicas.x[:chains], step=step, replicas=replicas, raw_log_prob=raw_lp,
                             betas=self.betas)

    def init(self, x: torch.Tensor, target) -> TemperedState:
        """Start every replica of chain c at ``x[c]``: ``x: (chains, dim)``."""
        if not has_log_prob(target):
            raise ValueError("ReplicaExchange needs target.log_prob: a swap's Metropolis ratio "
                             "(beta_i - beta_j)(log p(x_j) - log p(x_i)) cannot be computed from a "
                             "score, which fixes log p only up to a line integral (use "
                             "samplers.tempering.tempered(target, beta) with ULA at one temperature)")
        check_positions(x, "x")
        chains, R = x.shape[0], self.num_temperatures
        rows = x.repeat(R, 1)
        replicas = self._base(chains, x).init(rows, tempered(target, self._rows(chains, x)))
        return self._wrap(replicas, self._raw_log_prob(replicas, target, chains, x), chains, 0)

    def _raw_log_prob(self, replicas: State, target, chains, like):
        if replicas.log_prob is not None:
            return replicas.log_prob / self._rows(chains, like)
        return target.log_prob(replicas.x)  # kernels that cache none (ULA): one evaluation

    def rescale(self, state: TemperedState) -> TemperedState:
        """The state's cached values moved to this kernel's ladder: beta_new / beta_old times
        the old ones (exact: p^beta's log-density and score are linear in beta)."""
        if state.betas is None or torch.equal(state.betas, self.betas):
            return state
        rep, chains = state.replicas, state.x.shape[0]
        ratio = (self.betas / state.betas).to(rep.x).repeat_interleave(chains)
        rep = replace(rep, log_prob=None if rep.log_prob is None else rep.log_prob * ratio,
                      score=None if rep.score is None else rep.score * ratio.unsqueeze(-1))
        return replace(state, replicas=rep, betas=self.betas)

    def _swap(self, state: TemperedState, chains, generator):
        """Exchange neighbours (r, r+1) of the pairs of this iteration's parity."""
        rep, R = state.replicas, self.num_temperatures
        x = rep.x
        b = self.betas.to(x)
        lp = state.raw_log_prob.reshape(R, chains)
        # Probabilities of every pair, for the record and the ladder's adaptation.
        new = b[:-1, None] * lp[1:] + b[1:, None] * lp[:-1]
        old = b[:-1, None] * lp[:-1] + b[1:, None] * lp[1:]
        log_ratio = metropolis_log_ratio(new, old)  # (R - 1, chains)
        log_u = torch.log(torch.rand(R - 1, chains, generator=generator, dtype=x.dtype, device=x.device))
        accepted, prob = metropolis_accept(log_ratio, log_u)
        parity = state.step % 2
        pairs = (torch.arange(R - 1, device=x.device) % 2 == parity).unsqueeze(-1)
        accepted = accepted & pairs
        # Permutation per chain: replica r takes r+1's state where pair r swaps, and back.
        perm = torch.arange(R, device=x.device).unsqueeze(-1).expand(R, chains).clone()
        up, down = torch.zeros_like(perm, dtype=torch.bool), torch.zeros_like(perm, dtype=torch.bool)
        up[:-1], down[1:] = accepted, accepted
        perm = torch.where(up, perm + 1, torch.where(down, perm - 1, perm))
        index = (perm * chains + torch.arange(chains, device=x.device)).reshape(-1)
        raw = state.raw_log_prob[index]
        ratio = b.repeat_interleave(chains) / b[perm.reshape(-1)]  # beta_new / beta_of_origin
        rep = replace(rep, x=x[index],
                      log_prob=None if rep.log_prob is None else rep.log_prob[index] * ratio,
                      score=None if rep.score is None else rep.score[index] * ratio.unsqueeze(-1))
        return self._wrap(rep, raw, chains, state.step), prob

    def step(self, state: TemperedState, target, generator=None):
        """Move every replica with the base kernel, then swap neighbours."""
        chains, R = state.x.shape[0], self.num_temperatures
        state = self.rescale(state)  # warm-up may have moved the ladder since the last step
        base = self._base(chains, state.x)
        rep, info = base.step(state.replicas, tempered(target, self._rows(chains, state.x)), generator)
        moved = self._wrap(rep, self._raw_log_prob(rep, target, chains, rep.x), chains,
                           state.step + 1)
        swapped, prob = self._swap(moved, chains, generator)
        by_temp = info.accept_prob.reshape(R, chains)
        extra = {k: v[:chains] for k, v in (info.extra or {}).items()
                 if isinstance(v, torch.Tensor) and v.shape[:1] == (R * chains,)}
        extra.pop("lipschitz", None)
        extra.update({"swap_prob": prob.mean(-1), "replica_accept": torch.nan_to_num(by_temp).mean(-1)})
        divergent = info.divergent.reshape(R, chains).any(0)
        return swapped, Info(info.accept_prob[:chains], info.accepted[:chains], divergent,
                             info.energy_error[:chains], info.grad_evals * R, extra)


class LadderAdapter:
    """Warm-up adapter: per-temperature step sizes (dual averaging) and the ladder's spacing."""

    def __init__(self, num_warmup: int, kernel: ReplicaExchange):
        base_accept = getattr(kernel.kernel, "target_accept", None)
        tunable = base_accept is not None and hasattr(kernel.kernel, "with_step_size")
        self.da = DualAveraging(base_accept, kernel.step_factors.clone()) if tunable else None
        self.adapt_ladder = kernel.adapt_ladder
        self.stop = int(0.8 * num_warmup)
        self.round, self.next_update, self.rejections, self.count = 10, 10, None, 0
        self.record: dict = {}

    def observe(self, i: int, kernel, previous, state, info):
        if self.da is not None:
            kernel = kernel.with_ladder(step_factors=self.da.update(info.extra["replica_accept"].cpu()))
        rej = (1.0 - info.extra["swap_prob"]).detach().to("cpu", torch.float64)
        self.rejections = rej if self.rejections is None else self.rejections + rej
        self.count += 1
        if self.adapt_ladder and i + 1 == self.next_update and i + 1 <= self.stop:
            # The state's cached values follow at the next step (ReplicaExchange.rescale).
            kernel = kernel.with_ladder(betas=equal_rejection_ladder(kernel.betas,
                                                                     self.rejections / self.count))
            self.rejections, self.count = None, 0
            self.round *= 2
            self.next_update = i + 1 + self.round
            if self.da is not None:
                self.da.restart(self.da.final)
        return kernel

    def finish(self, kernel):
        if self.da is not None:
            kernel = kernel.with_ladder(step_factors=self.da.final)
        self.record = {"rule": "replica exchange", "betas": kernel.betas.tolist(),
                       "step_factors": kernel.step_factors.tolist()}
        return kernel


__all__ = ["ReplicaExchange", "TemperedState", "LadderAdapter", "tempered", "Tempered",
           "TemperedScore", "geometric_ladder", "equal_rejection_ladder"]
