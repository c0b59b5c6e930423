"""ChEES-HMC: one jittered trajectory length for all chains, tuned across them.

Hoffman, Radul & Sountsov (2021), "An adaptive MCMC scheme for setting
trajectory lengths in Hamiltonian Monte Carlo" (AISTATS). Many chains run in
lockstep, so they can share one trajectory length T and learn it together by
maximising the Change in the Estimator of the Expected Square,

    ChEES(T) = 1/4 E[(||x' - E x||^2 - ||x - E x||^2)^2],

the criterion whose maximiser makes the squared distance from the mean —
hence the variance estimates — decorrelate fastest. Its gradient in log T
is estimated from the chains of one iteration (Eq. 6 of the paper, with the
acceptance probabilities as weights and the actual length t_c = L h_c):

    g = sum_c a_c (||y_c - y_bar||^2 - ||x_c - x_bar||^2) ((y_c - y_bar) . v_c) t_c / sum_c a_c,

with y_c the proposal, v_c = M^{-1} p_c its velocity, y_bar the
acceptance-weighted mean of the proposals and x_bar the mean of the current
points. Warm-up climbs it with Adam on log T (learning rate 0.025, beta_1 = 0,
beta_2 = 0.95, steps clipped to +-0.35, as the paper and BlackJAX), averages
log T with weights t^-0.75 like dual averaging, and tunes the step toward an
acceptance of 0.651 (the optimum for HMC, Beskos et al. 2013). Where this
departs from the paper: the metric is adapted in Stan's windows, and at each
window's end T restarts from the Gaussian optimum for the chains' current
spread in the new metric, and its average restarts (the old metric's lengths
are in other units: carried over, T stayed at a fraction of a step on the
logistic regression; rescaled by the step, it ran to 346 steps on eight schools).

Each iteration's length is jittered, t = 2 u T with u from the base-2 Halton
sequence (low-discrepancy, so the lengths spread evenly over (0, 2T)),
giving ``L = ceil(t / h)`` leapfrog steps, shared by all chains.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import torch

from .base import State, check_step_size
from .hmc import HMC, Metric, copied_with, one_leapfrog_hmc
from .trajectory import scalar_step, whitened_scale


def halton(index: int, base: int = 2) -> float:
    """The ``index``-th (>= 1) point of the van der Corput sequence in base ``base``, in (0, 1)."""
    if index < 1:
        raise ValueError(f"index must be >= 1; got {index}")
    result, f = 0.0, 1.0 / base
    while index > 0:
        index, digit = divmod(index, base)
        result += f * digit
        f /= base
    return result


def chees_gradient(x, y, velocity, accept_prob, lengths) -> torch.Tensor:
    """Per-chain terms of the ChEES gradient in log T (numerator of the estimate above).

    x, y, velocity: ``(chains, dim)`` current points, proposals and the
    proposals' velocities; accept_prob, lengths: ``(chains,)``. Returns
    ``(chains,)``, 0 where a proposal is not finite; divide their sum by
    ``accept_prob.sum()``.
    """
    a = torch.nan_to_num(accept_prob, nan=0.0)
    finite = torch.isfinite(y).all(-1) & torch.isfinite(velocity).all(-1)
    a = torch.where(finite, a, 0.0)
    y = torch.where(finite.unsqueeze(-1), y, x)
    y_bar = (a.unsqueeze(-1) * y).sum(0) / a.sum().clamp_min(1e-300)
    x_bar = x.mean(0)
    dy, dx = y - y_bar, x - x_bar
    change = dy.pow(2).sum(-1) - dx.pow(2).sum(-1)
    term = a * change * torch.linalg.vecdot(dy, torch.where(finite.unsqueeze(-1), velocity, 0.0)) * lengths
    return torch.nan_to_num(term, nan=0.0, posinf=0.0, neginf=0.0)


class ChEESAdapter:
    """Warm-up adapter: Adam on log T from ``extra["chees_gradient"]``, then the averaged T."""

    def __init__(self, num_warmup: int, windows=(), learning_rate: float = 0.025,
                 beta2: float = 0.95, decay: float = 0.75, clip: float = 0.35):
        self.lr, self.beta2, self.decay, self.clip = learning_rate, beta2, decay, clip
        self.t, self.v, self.log_t, self.log_t_bar = 0, 0.0, None, 0.0
        self.averaged = 0  # iterates in the current average (restarted with the metric)
        self.window_ends = {end for _, end in windows}
        self.record: dict = {}

    def observe(self, i: int, kernel, previous, state, info):
        h = scalar_step(kernel.step_size)
        if self.log_t is None:
            self.log_t = math.log(kernel.length)
        if i in self.window_ends and state.x.shape[0] >= 2:
            # A new metric changes the time scale, and Adam's steps of ~lr per iteration
            # cannot follow a jump of 10x in the 50 iterations Stan's windows leave. Start
            # again from the Gaussian optimum T* = 1.123 sqrt(lambda_max) (module
            # docstring), lambda_max of the chains' current spread in the new metric's
            # units, shrunk by the Marchenko-Pastur factor (1 + sqrt(dim / chains))^2 by
            # which a sample covariance overstates it; and average afresh from here.
            n, d = state.x.shape
            scale = whitened_scale(state.x, kernel.inverse_mass) / (1.0 + math.sqrt(d / n)) ** 2
            if scale > 0 and math.isfinite(scale):
                self.log_t = min(max(math.log(1.123 * math.sqrt(scale)), math.log(h)),
                                 math.log(kernel.max_leapfrog * h))
            self.averaged = 0
        a = torch.nan_to_num(info.accept_prob, nan=0.0)
        g = float(info.extra["chees_gradient"].sum() / a.sum().clamp_min(1e-12))
        if math.isfinite(g):
            self.t += 1
            self.v = self.beta2 * self.v + (1.0 - self.beta2) * g * g
            v_hat = self.v / (1.0 - self.beta2 ** self.t)
            step = self.lr * g / (math.sqrt(v_hat) + 1e-8)
            self.log_t += max(-self.clip, min(self.clip, step))
            # T never needs more than max_leapfrog steps of the current step size.
            self.log_t = min(self.log_t, math.log(kernel.max_leapfrog * h))
            self.averaged += 1
            w = self.averaged ** (-self.decay)
            self.log_t_bar = w * self.log_t + (1.0 - w) * self.log_t_bar
        return kernel.with_trajectory_length(math.exp(self.log_t))

    def finish(self, kernel):
        length = math.exp(self.log_t_bar) if self.t else kernel.length
        self.record = {"rule": "ChEES", "trajectory_length": length, "updates": self.t,
                       "step_size": scalar_step(kernel.step_size),
                       "mean_num_leapfrog": length / scalar_step(kernel.step_size)}
        return kernel.with_trajectory_length(length)


@dataclass(frozen=True)
class ChEESHMC:
    """HMC whose jittered trajectory length T is adapted by the ChEES criterion.

    Args:
        step_size: leapfrog step (a start; dual-averaged toward 0.651).
        trajectory_length: T, the mean length (a start; adapted in warm-up).
            ``None``: one step of the current step size, so that warm-up climbs
            from short trajectories to the *first* maximum of ChEES — with
            jittered lengths the criterion has further, lower local maxima
            (near 2.7 and 4.3 on N(0, I)) that a long start can get stuck in.
        inverse_mass: ``None``, ``(dim,)`` or ``(dim, dim)``.
        max_leapfrog: cap on the steps of one iteration.
        divergence_threshold: as for HMC.
        learning_rate: Adam's rate on log T.
    Needs many chains (the gradient is estimated across them): 16 or more.
    """

    step_size: Any = 0.1
    trajectory_length: float | None = None
    inverse_mass: Any = None
    max_leapfrog: int = 1024
    divergence_threshold: float = 1000.0
    learning_rate: float = 0.025
    metric: Metric = field(init=False, repr=False, compare=False)
    target_accept = 0.651
    adaptable = True

    def __post_init__(self):
        check_step_size(self.step_size)
        if self.trajectory_length is not None and not (
                self.trajectory_length > 0 and math.isfinite(self.trajectory_length)):
            raise ValueError(f"trajectory_length must be positive and finite; got "
                             f"{self.trajectory_length}")
        if not (isinstance(self.max_leapfrog, int) and self.max_leapfrog >= 1):
            raise ValueError(f"max_leapfrog must be an int >= 1; got {self.max_leapfrog!r}")
        if not self.learning_rate > 0:
            raise ValueError(f"learning_rate must be positive; got {self.learning_rate}")
        object.__setattr__(self, "metric", Metric(self.inverse_mass))

    def _hmc(self) -> HMC:
        return one_leapfrog_hmc(self.step_size, self.inverse_mass, self.metric,
                                self.divergence_threshold)

    def with_step_size(self, step_size) -> "ChEESHMC":
        check_step_size(step_size)
        return copied_with(self, step_size=step_size)

    @property
    def length(self) -> float:
        """T now: the given or adapted length, or one step when none is set."""
        return scalar_step(self.step_size) if self.trajectory_length is None else self.trajectory_length

    def with_trajectory_length(self, length: float) -> "ChEESHMC":
        return copied_with(self, trajectory_length=float(length))

    def with_inverse_mass(self, inverse_mass) -> "ChEESHMC":
        return dataclasses.replace(self, inverse_mass=inverse_mass)

    def trial_kernel(self) -> HMC:
        return self._hmc()

    def trajectory_adapter(self, num_warmup: int, windows):
        return ChEESAdapter(num_warmup, windows, self.learning_rate)

    def init(self, x: torch.Tensor, target) -> State:
        """Cache log p and its score at ``x: (chains, dim)``."""
        return self._hmc().init(x, target)

    def num_leapfrog(self, iteration: int) -> int:
        """Steps of iteration ``iteration`` (>= 0): ``ceil(2 u T / h)``, u its Halton point."""
        t = 2.0 * halton(iteration + 1) * self.length
        return int(min(max(math.ceil(t / scalar_step(self.step_size)), 1), self.max_leapfrog))

    def step(self, state: State, target, generator=None):
        """One ChEES-HMC iteration for all chains; ``Info.extra`` adds the ChEES gradient terms."""
        steps = self.num_leapfrog(state.step)
        hmc = self._hmc()
        new, info, (y, p_y) = hmc.transition(state, target, generator, steps, self.step_size)
        h = torch.as_tensor(self.step_size, dtype=state.x.dtype, device=state.x.device)
        lengths = (steps * h).reshape(-1).expand(state.x.shape[0]) if h.numel() == 1 \
            else steps * h.reshape(state.x.shape[0], -1)[:, 0]
        extra = dict(info.extra)
        extra["chees_gradient"] = chees_gradient(state.x, y, self.metric.velocity(p_y),
                                                 info.accept_prob, lengths)
        return new, dataclasses.replace(info, extra=extra)


__all__ = ["ChEESHMC", "ChEESAdapter", "chees_gradient", "halton"]
