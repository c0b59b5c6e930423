"""The No-U-Turn Sampler, batched over chains: every chain grows its own tree, under masks.

Hoffman & Gelman (2014) with the multinomial sampling and the generalised
U-turn criterion of Betancourt (2017), as Stan and NumPyro run it:

* The tree doubles: at depth j a subtree of 2^j leapfrog steps grows from
  the left or right edge (a fair coin per chain and depth).
* Within a subtree the candidate is drawn with probability proportional to
  exp(-H) (done progressively, leaf by leaf); the new subtree's candidate
  replaces the tree's with probability min(1, W_subtree / W_tree) — the
  "biased progressive" step that favours the far end.
* A (sub)tree with summed momentum rho and velocities p#_- , p#_+ = M^{-1} p
  at its two ends has turned back when rho . p#_- <= 0 or rho . p#_+ <= 0
  (Betancourt 2017, Sec. A.4.2). Every binary subtree of the new subtree
  is checked, then the whole tree. Stan's two additional checks across the
  boundary of a merge are not made (NumPyro does not make them either).
* A leaf whose energy error exceeds ``divergence_threshold`` (HMC's 1000),
  or is NaN, is a divergence: the subtree is discarded and the tree stops.
  A leaf outside the support (log p = -inf at a finite point) stops the tree
  the same way but is counted as ``outside_support``, not as a divergence.

Batching: all chains take their leapfrog steps together, so chains whose tree
has stopped ride along under a mask (their positions are frozen) until the
last chain stops. The gradient count ``Info.grad_evals`` is therefore the
number of batched steps of the iteration — the work really done, masked
chains included — while ``extra["num_steps"]`` holds each chain's own count
and ``extra["tree_depth"]`` its depth (Stan's ``n_leapfrog__``,
``treedepth__``). The adaptation statistic is Stan's: the mean over the
tree's leaves of min(1, exp(H0 - H)).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import torch

from .base import (Info, State, check_step_size, outside_support)
from .hmc import HMC, Metric, copied_with, metric_start, one_leapfrog_hmc
from .integrators import leapfrog
from .targets import log_prob_and_score

# ---------------------------------------------------------------------------
# The tree


class Tree(NamedTuple):
    """One NUTS transition per chain. All ``(chains, ...)``.

    x, log_prob, score: the selected point; energy: H there; energy_error:
    H(selected) - H0; accept_stat: mean min(1, exp(H0 - H)) over the leaves;
    depth, num_steps: int; divergent, outside_support: bool; left, right: the
    tree's two end positions; grad_evals: batched leapfrog steps (an int).
    """

    x: torch.Tensor
    log_prob: torch.Tensor
    score: torch.Tensor
    energy: torch.Tensor
    energy_error: torch.Tensor
    accept_stat: torch.Tensor
    depth: torch.Tensor
    num_steps: torch.Tensor
    divergent: torch.Tensor
    outside_support: torch.Tensor
    left: torch.Tensor
    right: torch.Tensor
    grad_evals: int


def _dot(a, b):
    return torch.linalg.vecdot(a, b)


def _pick(mask, new, old):
    return torch.where(mask.unsqueeze(-1) if new.dim() > mask.dim() else mask, new, old)


def _pack(x, score, log_prob, energy):
    """``[x | score | log p | H]``, ``(chains, 2 dim + 2)``."""
    return torch.cat([x, score, log_prob.unsqueeze(-1), energy.unsqueeze(-1)], dim=-1)


def _turned(rho, v_a, v_b):
    """The generalised U-turn criterion, ``(chains,)`` bool (Betancourt 2017, Eq. in A.4.2)."""
    return (_dot(rho, v_a) <= 0) | (_dot(rho, v_b) <= 0)


def nuts_trajectory(x, log_prob, score, p0, step_size, metric: Metric, grad_fn, directions,
                    generator=None, max_tree_depth: int = 10,
                    divergence_threshold: float = 1000.0) -> Tree:
    """Build every chain's tree from ``(x, p0)`` and select a point; see the module docstring.

    Args:
        x, score, p0: ``(chains, dim)``; log_prob: ``(chains,)`` at ``x``.
        step_size: float or ``(chains, 1)``.
        metric: the ``Metric`` (velocity ``M^{-1} p``, kinetic energy, drift).
        grad_fn: ``x -> (log_prob, score)``.
        directions: ``(max_tree_depth, chains)`` of +1 / -1: the side each
            depth grows on (drawn by the kernel; given here for exact tests).
        generator: source of the uniforms of the multinomial selection.
    Returns:
        A ``Tree``.
    """
    chains, dim = x.shape
    opts = dict(dtype=x.dtype, device=x.device)
    h = step_size if isinstance(step_size, torch.Tensor) else torch.full((chains, 1), step_size, **opts)
    v0 = metric.velocity(p0)
    h0 = 0.5 * _dot(p0, v0) - log_prob
    left = [x, p0, score, v0]   # position, momentum, score, velocity at each end
    right = [x, p0, score, v0]
    rho = p0.clone()
    # The candidate point is kept packed as one row per chain, [x | score | log p | H],
    # so that choosing it costs one select per leaf rather than four.
    selected = _pack(x, score, log_prob, h0)
    log_w = torch.zeros(chains, **opts)  # log sum exp(H0 - H) over the tree
    active = torch.ones(chains, dtype=torch.bool, device=x.device)
    depth = torch.zeros(chains, dtype=torch.long, device=x.device)
    num_steps = torch.zeros_like(depth)
    divergent = torch.zeros_like(active)
    outside = torch.zeros_like(active)
    sum_accept = torch.zeros(chains, **opts)
    grads = 0
    for j in range(max_tree_depth):
        forward = directions[j] > 0
        xc, pc, sc = (_pick(forward, r, l) for r, l in zip(right[:3], left[:3]))
        hv = h * directions[j].to(h).unsqueeze(-1)
        drift = metric.drift(hv, x)
        live = active.clone()
        subtree_sum = torch.zeros_like(p0)
        log_w_sub = torch.full((chains,), -math.inf, **opts)
        candidate = selected
        checkpoints: dict[int, tuple[torch.Tensor, torch.Tensor]] = {}
        log_us = torch.log(torch.rand(2 ** j, chains, generator=generator, **opts))
        stopped_bad = None  # chains whose subtree hit a divergence or the support's edge
        vn = None
        for n in range(2 ** j):
            xn, pn, lpn, sn = leapfrog(xc, pc, grad_fn, hv, 1, metric.velocity, grad=(None, sc),
                                       drift=drift)
            grads += 1
            vn = metric.velocity(pn)
            hn = 0.5 * _dot(pn, vn) - lpn
            err = torch.nan_to_num(hn - h0, nan=math.inf)
            live_f = live.to(err)
            num_steps += live
            sum_accept.addcmul_(torch.exp(-err).clamp_(max=1.0), live_f)
            good = live & (err <= divergence_threshold)
            if not torch.equal(good, live):  # rare: classify, and freeze those chains
                bad = live & ~good
                off = bad & outside_support(lpn, xn, sn)
                divergent |= bad & ~off
                outside |= off
                stopped_bad = bad if stopped_bad is None else stopped_bad | bad
            # Multinomial selection within the subtree, progressively: leaf n replaces the
            # candidate with probability w_n / (w_0 + ... + w_n), w = exp(H0 - H).
            new_log_w_sub = torch.logaddexp(log_w_sub, -err)
            take = good & (log_us[n] < -err - new_log_w_sub)
            candidate = torch.where(take.unsqueeze(-1), _pack(xn, sn, lpn, hn), candidate)
            log_w_sub = torch.where(good, new_log_w_sub, log_w_sub)
            live = good
            previous_sum = subtree_sum
            subtree_sum = torch.addcmul(subtree_sum, pn, live.unsqueeze(-1).to(pn))
            # Every binary subtree of 2^k leaves that ends at leaf n is checked; its
            # first leaf left a checkpoint (momentum sum before it, its velocity).
            for k in range(1, j + 1):
                size = 2 ** k
                if n % size == 0:
                    checkpoints[k] = (previous_sum, vn)
                elif (n + 1) % size == 0:
                    before, v_first = checkpoints[k]
                    live = live & ~_turned(subtree_sum - before, v_first, vn)
            # Chains that stopped on a U-turn ride along harmlessly; those that diverged
            # are frozen so that no non-finite point is fed to the target.
            if stopped_bad is None:
                xc, pc, sc = xn, pn, sn
            else:
                keep = ~stopped_bad
                xc, pc, sc = _pick(keep, xn, xc), _pick(keep, pn, pc), _pick(keep, sn, sc)
            if not live.any():
                break
        ok = live  # this chain's subtree is complete, without divergence or U-turn
        vc = vn if stopped_bad is None else metric.velocity(pc)
        for end, side in ((right, ok & forward), (left, ok & ~forward)):
            end[:] = [_pick(side, new, old) for new, old in zip((xc, pc, sc, vc), end)]
        # Biased progressive sampling between the tree and the new subtree.
        log_u = torch.log(torch.rand(chains, generator=generator, **opts))
        swap = ok & (log_u < log_w_sub - log_w)
        selected = torch.where(swap.unsqueeze(-1), candidate, selected)
        log_w = torch.where(ok, torch.logaddexp(log_w, log_w_sub), log_w)
        rho = torch.addcmul(rho, subtree_sum, ok.unsqueeze(-1).to(rho))
        depth += ok
        active = ok & ~_turned(rho, left[3], right[3])
        if not active.any():
            break
    accept_stat = sum_accept / num_steps.clamp_min(1).to(sum_accept)
    sel_x, sel_s = selected[:, :dim], selected[:, dim:2 * dim]
    sel_lp, sel_h = selected[:, 2 * dim], selected[:, 2 * dim + 1]
    return Tree(sel_x, sel_lp, sel_s, sel_h, sel_h - h0, accept_stat, depth, num_steps, divergent,
                outside, left[0], right[0], grads)


# ---------------------------------------------------------------------------
# The kernel


@dataclass(frozen=True)
class NUTS:
    """The No-U-Turn Sampler (multinomial, generalised U-turn), batched over chains.

    Same contract as ``HMC``: ``init``/``step``, and under ``sample`` the
    step size is dual-averaged toward ``target_accept`` and the metric adapted
    in Stan's windows. ``NUTS()`` needs no tuning. Unlike HMC's warm-up, one
    step is adapted for all chains (from their mean acceptance statistic) once
    Stan's initial fast interval is over: in a batched tree every chain pays
    for the deepest one, and a chain tuned to a small step alone would set
    that depth. Through that first interval each chain has its own step, so
    that one started far from the bulk, where it needs a much smaller step,
    can walk in rather than diverge at the bulk's step on every iteration.

    Args:
        step_size: leapfrog step (a start; adapted by warm-up).
        inverse_mass: ``None``, ``(dim,)`` or ``(dim, dim)``.
        max_tree_depth: at most 2^max_tree_depth - 1 leapfrog steps per
            transition (Stan's 10); reaching it is reported as saturation.
        divergence_threshold: as for HMC (Stan's 1000).
    """

    step_size: Any = 0.1
    inverse_mass: Any = None
    max_tree_depth: int = 10
    divergence_threshold: float = 1000.0
    metric: Metric = field(init=False, repr=False, compare=False)
    target_accept = 0.8  # Stan's and NumPyro's default
    adaptable = True
    pooled_warmup_step = True  # one warm-up step for all chains (see sampling._warmup)

    def __post_init__(self):
        check_step_size(self.step_size)
        d = self.max_tree_depth
        if not (isinstance(d, int) and not isinstance(d, bool) and 1 <= d <= 20):
            raise ValueError(f"max_tree_depth must be an int in [1, 20]; got {d!r}")
        if not self.divergence_threshold > 0:
            raise ValueError(f"divergence_threshold must be positive; got {self.divergence_threshold}")
        object.__setattr__(self, "metric", Metric(self.inverse_mass))

    def with_step_size(self, step_size) -> "NUTS":
        check_step_size(step_size)
        return copied_with(self, step_size=step_size)

    def with_inverse_mass(self, inverse_mass) -> "NUTS":
        return dataclasses.replace(self, inverse_mass=inverse_mass)

    def trial_kernel(self) -> HMC:
        """One leapfrog of HMC with this step, metric and divergence threshold (the step-size search's trial)."""
        return one_leapfrog_hmc(self.step_size, self.inverse_mass, self.metric,
                                self.divergence_threshold)

    def init(self, x: torch.Tensor, target) -> State:
        """Cache log p and its score at ``x: (chains, dim)``."""
        return metric_start(x, target, self.metric, "NUTS")

    def step(self, state: State, target, generator=None):
        """One NUTS transition for all chains."""
        x = state.x
        p0, _ = self.metric.sample_momentum(x, generator)
        coins = torch.rand(self.max_tree_depth, x.shape[0], generator=generator, dtype=x.dtype,
                           device=x.device)
        directions = torch.where(coins < 0.5, 1.0, -1.0).to(x.dtype)
        tree = nuts_trajectory(x, state.log_prob, state.score, p0, self.step_size, self.metric,
                               lambda z: log_prob_and_score(target, z), directions, generator,
                               self.max_tree_depth, self.divergence_threshold)
        moved = (tree.x != x).any(-1)
        new = State(x=tree.x, log_prob=tree.log_prob, score=tree.score, step=state.step + 1)
        extra = {"tree_depth": tree.depth, "num_steps": tree.num_steps, "energy": tree.energy,
                 "outside_support": tree.outside_support}
        return new, Info(tree.accept_stat, moved, tree.divergent, tree.energy_error,
                         tree.grad_evals, extra)


__all__ = ["NUTS", "Tree", "nuts_trajectory"]
