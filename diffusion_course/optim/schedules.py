"""Step-size schedules for the stochastic-gradient samplers, and how to attach one.

A schedule is data: a small frozen dataclass whose ``__call__(t)`` gives the
step size ``eta_t`` at (0-based) step ``t``. :class:`ScheduleLR` is a
``torch.optim.lr_scheduler.LRScheduler`` that sets every group's ``lr`` to
``schedule(t)``, so the schedules work with any torch optimizer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ._base import check_number

# ---------------------------------------------------------------------------
# Schedules


@dataclass(frozen=True)
class ConstantStep:
    """``eta_t = a``. Biased (the chain's law is the posterior only as ``a -> 0``) but mixes."""

    a: float

    def __post_init__(self):
        check_number("a", self.a, low=0.0, low_open=True)

    def __call__(self, t: int) -> float:
        return float(self.a)


@dataclass(frozen=True)
class PolynomialDecay:
    """Welling & Teh's ``eta_t = a (b + t)^(-gamma)``.

    ``gamma`` in ``(0.5, 1]`` satisfies the Robbins–Monro conditions
    ``sum eta_t = inf`` and ``sum eta_t^2 < inf`` (the paper's Eq. 2), under
    which the chain converges to the posterior; the paper uses ``gamma = 0.55``.
    """

    a: float
    b: float
    gamma: float

    def __post_init__(self):
        check_number("a", self.a, low=0.0, low_open=True)
        check_number("b", self.b, low=0.0, low_open=True)
        check_number("gamma", self.gamma, low=0.5, high=1.0, low_open=True)

    def __call__(self, t: int) -> float:
        return float(self.a) * (float(self.b) + t) ** (-float(self.gamma))

    @classmethod
    def from_range(cls, start: float, end: float, num_steps: int,
                   gamma: float = 0.55) -> "PolynomialDecay":
        """The decay with ``eta_0 = start`` and ``eta_{num_steps} = end``.

        Solves ``a b^-gamma = start`` and ``a (b + T)^-gamma = end``:
        ``b = T / ((start / end)^(1/gamma) - 1)``, ``a = start b^gamma``.
        """
        check_number("start", start, low=0.0, low_open=True)
        check_number("end", end, low=0.0, low_open=True)
        if not end < start:
            raise ValueError(f"end must be < start for a decay, got start={start}, end={end}")
        if int(num_steps) != num_steps or num_steps < 1:
            raise ValueError(f"num_steps must be a positive integer, got {num_steps!r}")
        check_number("gamma", gamma, low=0.5, high=1.0, low_open=True)
        b = num_steps / (math.pow(start / end, 1.0 / gamma) - 1.0)
        return cls(a=start * b ** gamma, b=b, gamma=gamma)


# ---------------------------------------------------------------------------
# Attaching a schedule to an optimizer


class ScheduleLR(torch.optim.lr_scheduler.LRScheduler):
    """Set every param group's ``lr`` to ``schedule(t)``; call ``step()`` after each update.

    Args:
        optimizer: any ``torch.optim.Optimizer``.
        schedule: a callable ``t -> eta_t`` (``ConstantStep``, ``PolynomialDecay``).
        last_epoch: as for torch's schedulers (-1 to start at ``t = 0``).
    """

    def __init__(self, optimizer, schedule, last_epoch: int = -1):
        if not callable(schedule):
            raise ValueError(f"schedule must be callable t -> step size, got {schedule!r}")
        self.schedule = schedule
        super().__init__(optimizer, last_epoch)

    def get_lr(self) -> list[float]:
        """The step size of the current step for every group."""
        return [float(self.schedule(self.last_epoch))] * len(self.optimizer.param_groups)


__all__ = ["ConstantStep", "PolynomialDecay", "ScheduleLR"]
