"""Langevin kernels: ULA, MALA and annealed Langevin.

All three move with the one rule ``rules.langevin_update``
(``x' = x + h * score + sqrt(2h) * noise``), the Euler–Maruyama step of the
Langevin diffusion dx = grad log p dt + sqrt(2) dW, whose stationary law is p.

- ``ULA`` takes the step as is: cheap, score-only targets allowed, but biased
  (on N(0, 1) its stationary variance is 1 / (1 - h/2)).
- ``MALA`` adds the Metropolis–Hastings test, which removes the bias.
- ``AnnealedLangevin`` walks a schedule: temperatures T_k decreasing to 1
  (the course's tempered update ``x + (tau^2 / 2T) score + tau xi``, with
  ``h = tau^2 / 2``), or noise levels sigma_k of a score model
  (Song & Ermon 2019, step ``h * sigma_k^2 / sigma_min^2``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import torch

from .base import (Info, State, check_initial_log_prob, check_initial_score, check_positions,
                   check_step_size, divergence_mask, outside_support, standard_normal,
                   uniform)
from .compiled import check_compile, compiled, step_tensor
from .rules import (
    langevin_log_density,
    langevin_update,
    metropolis_accept,
    metropolis_log_ratio,
    select,
)
from .targets import has_log_prob, log_prob_and_score, require_log_prob, score

# ---------------------------------------------------------------------------
# Helpers


def _noise(x, generator):
    return standard_normal(x, generator)


def _finite_rows(x):
    return torch.isfinite(x).all(-1)


class _StepSized:
    """Mixin: kernels tuned through one ``step_size`` field."""

    adaptable = True

    def with_step_size(self, step_size):
        return dataclasses.replace(self, step_size=step_size)


# ---------------------------------------------------------------------------
# ULA


@dataclass(frozen=True)
class ULA(_StepSized):
    """Unadjusted Langevin algorithm: ``x' = langevin_update(x, score(x), h, xi)``.

    Needs only the score, so score networks qualify. A step that leaves the
    finite numbers (h far too large) is not taken: the chain stays at its last
    finite point and the step is counted as a divergence. With
    ``check_support`` (the default) and a target that has ``log_prob``, the
    start must have finite log-density and a step to where it is ``-inf`` is
    not taken either (counted in ``extra["outside_support"]``); a score-only
    target, or ``check_support=False``, skips those evaluations.

    Every step also reports the secant estimate
    ``||s(y) - s(x)|| / ||y - x||`` of the score's Lipschitz constant L
    (``extra["lipschitz"]``): the scheme is stable only for h < 2 / L, and
    ``sample`` warns when the step is beyond it.

    ``compile=True`` runs the step after its noise through ``torch.compile``
    (``samplers.compiled``): the same draws up to rounding, a cheaper step on
    cheap targets, seconds of compilation once.
    """

    step_size: Any = 0.1
    check_support: bool = True
    compile: bool = False
    target_accept = None  # no acceptance to tune against

    def __post_init__(self):
        check_step_size(self.step_size)
        check_compile(self.compile, "ULA")

    def init(self, x: torch.Tensor, target) -> State:
        """Cache the score at ``x: (chains, dim)`` (and check log p there when it exists)."""
        check_positions(x, "x")
        if self.check_support and has_log_prob(target):
            lp, s = log_prob_and_score(target, x)
            check_initial_log_prob(lp, "x")
        else:
            s = score(target, x)
        check_initial_score(s, "x")
        return State(x=x, score=s)

    @staticmethod
    def _move(state: State, target, h, noise, check_support: bool, fused: bool):
        """The step after its noise is drawn: ``(x, score, ok, outside, lipschitz)``, per chain.

        ``fused``: compiled (no tests of a tensor's value inside). ``noise`` may be
        float32 (widened here, exactly).
        """
        x = state.x
        y = langevin_update(x, state.score, h, noise.to(x.dtype))
        if check_support:
            lp_y, s_y = log_prob_and_score(target, y)
            outside = outside_support(lp_y, y, s_y, branch=not fused)
            ok = _finite_rows(y) & _finite_rows(s_y) & torch.isfinite(lp_y)
        else:
            s_y = score(target, y)
            outside = torch.zeros_like(y[:, 0], dtype=torch.bool)
            ok = _finite_rows(y) & _finite_rows(s_y)
        step_norm = torch.linalg.vector_norm(y - x, dim=-1)
        lip = torch.linalg.vector_norm(s_y - state.score, dim=-1) / step_norm.clamp_min(1e-300)
        return select(ok, y, x), select(ok, s_y, state.score), ok, outside, torch.where(ok, lip, 0.0)

    def step(self, state: State, target, generator=None):
        """One ULA step for all chains; one gradient per chain."""
        x = state.x
        check = self.check_support and has_log_prob(target)
        move, h = (compiled(ULA._move), step_tensor(self.step_size, x)) if self.compile \
            else (ULA._move, self.step_size)
        noise = standard_normal(x, generator, widen=not self.compile)
        x_new, s_new, ok, outside, lip = move(state, target, h, noise, check, self.compile)
        new = State(x=x_new, score=s_new, step=state.step + 1)
        ones = torch.ones_like(x[:, 0])
        extra = {"outside_support": outside, "lipschitz": lip}
        return new, Info(ones, ok, ~ok & ~outside, torch.zeros_like(ones), grad_evals=1, extra=extra)


# ---------------------------------------------------------------------------
# MALA


@dataclass(frozen=True)
class MALA(_StepSized):
    """Metropolis-adjusted Langevin: a Langevin proposal plus the MH test.

    The proposal density is not symmetric, so the ratio carries the Hastings
    term q(x | y) / q(y | x) (``rules.langevin_log_density``). The score at
    the accepted point is cached and reused: one gradient per step.
    ``compile=True``: as for ``ULA``.
    """

    step_size: Any = 0.1
    compile: bool = False
    target_accept = 0.574  # Roberts & Rosenthal (1998)

    def __post_init__(self):
        check_step_size(self.step_size)
        check_compile(self.compile, "MALA")

    def init(self, x: torch.Tensor, target) -> State:
        """Cache log p and its score at ``x: (chains, dim)``."""
        require_log_prob(target, "MALA")
        check_positions(x, "x")
        lp, s = log_prob_and_score(target, x)
        check_initial_log_prob(lp, "x")
        check_initial_score(s, "x")
        return State(x=x, log_prob=lp, score=s)

    @staticmethod
    def _move(state: State, target, h, noise, u, fused: bool):
        """The step after its noise and coin ``u`` are drawn: the new point and the test, per chain.

        ``fused``: compiled (no tests of a tensor's value inside). ``noise`` may be
        float32 (widened here, exactly).
        """
        x = state.x
        y = langevin_update(x, state.score, h, noise.to(x.dtype))
        lp_y, s_y = log_prob_and_score(target, y)
        ### BEGIN SOLUTION langevin.3
        log_ratio = metropolis_log_ratio(lp_y, state.log_prob, langevin_log_density(x, y, s_y, h),
                                         langevin_log_density(y, x, state.score, h))
        ### END SOLUTION
        #: # TODO(langevin.3): the MH log ratio with the Langevin proposal's Hastings term.
        #: raise NotImplementedError("langevin.3")
        accepted, accept_prob = metropolis_accept(log_ratio, torch.log(u))
        energy_error = -log_ratio  # never NaN: metropolis_log_ratio maps NaN to -inf
        outside = outside_support(lp_y, y, s_y, branch=not fused)  # a support boundary, not a divergence
        divergent = divergence_mask(energy_error) & ~outside
        return (select(accepted, y, x), torch.where(accepted, lp_y, state.log_prob),
                select(accepted, s_y, state.score), accepted, accept_prob, energy_error, outside,
                divergent)

    def step(self, state: State, target, generator=None):
        """One MALA step for all chains."""
        x = state.x
        move, h = (compiled(MALA._move), step_tensor(self.step_size, x)) if self.compile \
            else (MALA._move, self.step_size)
        noise = standard_normal(x, generator, widen=not self.compile)
        u = uniform(x, generator)
        x_new, lp_new, s_new, accepted, accept_prob, energy_error, outside, divergent = move(
            state, target, h, noise, u, self.compile)
        new = State(x=x_new, log_prob=lp_new, score=s_new, step=state.step + 1)
        return new, Info(accept_prob, accepted, divergent, energy_error, grad_evals=1,
                         extra={"outside_support": outside})


# ---------------------------------------------------------------------------
# Annealed Langevin


@dataclass(frozen=True)
class AnnealingSchedule:
    """Per-iteration levels of an annealed Langevin run, as data.

    levels: ``(num_steps,)`` temperatures (``kind="temperature"``) or noise
    levels sigma (``kind="noise"``); step_scales: ``(num_steps,)`` factors on
    the kernel's step size. After the last entry the final level is kept.
    """

    levels: torch.Tensor
    step_scales: torch.Tensor
    kind: str = "temperature"

    def __post_init__(self):
        if self.kind not in ("temperature", "noise"):
            raise ValueError(f"kind must be 'temperature' or 'noise'; got {self.kind!r}")
        if self.levels.dim() != 1 or self.levels.shape != self.step_scales.shape or self.levels.numel() == 0:
            raise ValueError("levels and step_scales must be equal-length, non-empty 1-D tensors")
        if not (self.levels > 0).all():
            raise ValueError("schedule levels must be positive")

    def __len__(self):
        return self.levels.numel()

    def at(self, k: int):
        """``(level, step_scale)`` of iteration ``k`` (clamped at the end)."""
        k = min(k, len(self) - 1)
        return self.levels[k].item(), self.step_scales[k].item()


def geometric_temperatures(initial: float, num_steps: int, final: float = 1.0) -> AnnealingSchedule:
    """Temperatures decreasing geometrically from ``initial`` to ``final`` (1: the target)."""
    if initial < final or final <= 0 or num_steps < 1:
        raise ValueError("need initial >= final > 0 and num_steps >= 1")
    levels = torch.logspace(torch.log10(torch.tensor(initial)), torch.log10(torch.tensor(final)),
                            num_steps, dtype=torch.float64)
    return AnnealingSchedule(levels, torch.ones_like(levels), "temperature")


def noise_levels(sigmas, steps_per_level: int) -> AnnealingSchedule:
    """Song & Ermon's schedule: ``steps_per_level`` steps at each sigma, step ~ sigma^2 / sigma_min^2."""
    s = torch.as_tensor(sigmas, dtype=torch.float64).reshape(-1)
    if steps_per_level < 1 or s.numel() == 0 or not (s > 0).all():
        raise ValueError("need positive sigmas and steps_per_level >= 1")
    levels = s.repeat_interleave(steps_per_level)
    ### BEGIN SOLUTION annealed.2
    step_scales = (levels / s.min()) ** 2
    ### END SOLUTION
    #: # TODO(annealed.2): the step-size factor alpha_i / h of each level (Song & Ermon).
    #: raise NotImplementedError("annealed.2")
    return AnnealingSchedule(levels, step_scales, "noise")


@dataclass(frozen=True)
class AnnealedLangevin(_StepSized):
    """Langevin steps along an annealing schedule; no Metropolis test.

    ``kind="temperature"``: the target is p^(1/T_k), stepped by
    ``langevin_update`` on the score / T_k — the course's tempered update with
    tau = sqrt(2h) (``rules.tempered_langevin_update``); at T = 1 this is ULA. ``kind="noise"``:
    the target's score is noise-conditional, ``target.grad_log_prob(x, sigma)``
    (a score network or an analytic smoothed score), and the step is
    ``h * sigma_k^2 / sigma_min^2``. The level changes every step, so the score
    is evaluated fresh at each step (one gradient, as for ULA).
    """

    step_size: Any = 0.1
    schedule: AnnealingSchedule = None
    target_accept = None

    def __post_init__(self):
        check_step_size(self.step_size)
        if not isinstance(self.schedule, AnnealingSchedule):
            raise ValueError("schedule must be an AnnealingSchedule (see geometric_temperatures, "
                             "noise_levels)")

    def _score(self, target, x, level):
        if self.schedule.kind == "noise":
            return target.grad_log_prob(x, level)
        return score(target, x) / level

    def init(self, x: torch.Tensor, target) -> State:
        check_positions(x, "x")
        return State(x=x)

    def step(self, state: State, target, generator=None):
        """One annealed step at the schedule's level ``state.step``."""
        level, scale = self.schedule.at(state.step)
        s = self._score(target, state.x, level)
        y = langevin_update(state.x, s, self.step_size * scale, _noise(state.x, generator))
        ok = _finite_rows(y)
        ones = torch.ones_like(y[:, 0])
        new = State(x=select(ok, y, state.x), step=state.step + 1)
        return new, Info(ones, ok, ~ok, torch.zeros_like(ones), grad_evals=1)


__all__ = ["ULA", "MALA", "AnnealedLangevin", "AnnealingSchedule", "geometric_temperatures",
           "noise_levels"]
