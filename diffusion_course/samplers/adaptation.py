"""Warm-up adaptation: dual-averaging step size and windowed mass matrices.

- ``find_reasonable_step_size``: doubling/halving search for a starting step
  (Hoffman & Gelman 2014, Alg. 4), so targets with scales of 1e-6 or 1e6 start
  near the right step instead of spending the warm-up getting there.
- ``DualAveraging``: Nesterov dual averaging of log h toward a target
  acceptance rate (Hoffman & Gelman 2014, Alg. 5), pooled over chains: the
  statistic is the chains' mean acceptance probability.
- ``MassMatrixEstimator`` and ``stan_windows``: Stan's warm-up windows
  (fast 75 / doubling slow windows from 25 / fast 50). At the end of each slow
  window the inverse mass matrix (diagonal or dense) is set from the draws of
  all chains in that window, regularized toward a scaled identity.

The returned step size is the dual-averaging *average* ``exp(log h_bar)``,
and it is the one the sampling phase uses.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import torch

# ---------------------------------------------------------------------------
# Step size


def _mean_accept(info) -> float:
    a = torch.nan_to_num(info.accept_prob, nan=0.0)
    return a.mean().item()


def find_reasonable_step_size(kernel, state, target, generator, target_accept: float,
                              max_iters: int = 100) -> float:
    """Double or halve ``kernel.step_size`` until the mean acceptance crosses ``target_accept``.

    Trials use a one-leapfrog HMC (cheap, as in Stan); the chains do not move.
    Returns a float step size (a scalar factor if the step size is a tensor).
    """
    trial = kernel
    if hasattr(trial, "num_leapfrog"):
        trial = dataclasses.replace(trial, num_leapfrog=1, jitter=0.0)
    base = torch.as_tensor(kernel.step_size, dtype=torch.float64)
    h = 1.0
    direction = 0
    for _ in range(max_iters):
        _, info = trial.with_step_size(_scaled(base, h)).step(state, target, generator)
        accept = _mean_accept(info)
        up = accept > target_accept
        if direction == 0:
            direction = 1 if up else -1
        elif (direction == 1) != up:
            break
        h = h * 2.0 if direction == 1 else h / 2.0
    return h * (base.item() if base.dim() == 0 else 1.0)


def _scaled(base: torch.Tensor, factor: float):
    return factor * base.item() if base.dim() == 0 else factor * base


@dataclass
class DualAveraging:
    """Dual averaging of log h (Hoffman & Gelman 2014, Eq. 6 and Alg. 5).

    log h_{t+1} = mu - sqrt(t) / gamma * H_bar_t,
    H_bar_t = (1 - 1/(t + t0)) H_bar_{t-1} + (target - a_t) / (t + t0),
    log h_bar_t = t^{-kappa} log h_t + (1 - t^{-kappa}) log h_bar_{t-1}.
    """

    target_accept: float
    initial: float
    gamma: float = 0.05
    t0: float = 10.0
    kappa: float = 0.75

    def __post_init__(self):
        if not 0.0 < self.target_accept < 1.0:
            raise ValueError(f"target_accept must be in (0, 1); got {self.target_accept}")
        self.restart(self.initial)

    def restart(self, initial: float) -> None:
        self.mu = math.log(10.0 * initial)
        self.log_h, self.log_h_bar, self.h_bar, self.t = math.log(initial), 0.0, 0.0, 0

    def update(self, accept: float) -> float:
        """Feed one mean acceptance probability; return the next step size."""
        self.t += 1
        eta = 1.0 / (self.t + self.t0)
        self.h_bar = (1.0 - eta) * self.h_bar + eta * (self.target_accept - accept)
        self.log_h = self.mu - math.sqrt(self.t) / self.gamma * self.h_bar
        w = self.t ** (-self.kappa)
        self.log_h_bar = w * self.log_h + (1.0 - w) * self.log_h_bar
        return math.exp(self.log_h)

    @property
    def final(self) -> float:
        """The averaged step size, used after warm-up."""
        return math.exp(self.log_h_bar) if self.t > 0 else math.exp(self.log_h)


# ---------------------------------------------------------------------------
# Mass matrix


def stan_windows(num_warmup: int, init_buffer: int = 75, term_buffer: int = 50,
                 base_window: int = 25) -> list[tuple[int, int]]:
    """Stan's slow adaptation windows ``[(start, end), ...]`` within ``num_warmup`` iterations.

    Short warm-ups scale the buffers to 15% / 75% / 10% as Stan does; under 20
    iterations there are no windows (step size only).
    """
    if num_warmup < 20:
        return []
    if init_buffer + term_buffer + base_window > num_warmup:
        init_buffer, term_buffer = int(0.15 * num_warmup), int(0.1 * num_warmup)
        base_window = num_warmup - init_buffer - term_buffer
    windows, start, size = [], init_buffer, base_window
    last = num_warmup - term_buffer
    while start < last:
        end = start + size
        if end + 2 * size > last:
            end = last
        windows.append((start, end))
        start, size = end, 2 * size
    return windows


class MassMatrixEstimator:
    """Pooled (over chains and iterations) variance or covariance of the draws.

    Sums are kept in float64 about a shift (the first batch's mean) for
    stability. ``kind``: ``"diag"`` or ``"dense"``.
    """

    def __init__(self, kind: str):
        if kind not in ("diag", "dense"):
            raise ValueError(f"mass must be 'diag', 'dense' or None; got {kind!r}")
        self.kind = kind
        self.reset()

    def reset(self) -> None:
        self.n, self.shift, self.s1, self.s2 = 0, None, None, None

    def add(self, x: torch.Tensor) -> None:
        """Add a batch of draws ``(chains, dim)``."""
        x = x.detach().to(torch.float64)
        if self.shift is None:
            self.shift = x.mean(0)
            self.s1 = torch.zeros_like(self.shift)
            d = x.shape[1]
            self.s2 = torch.zeros(d, dtype=x.dtype, device=x.device) if self.kind == "diag" \
                else torch.zeros(d, d, dtype=x.dtype, device=x.device)
        z = x - self.shift
        self.n += z.shape[0]
        self.s1 += z.sum(0)
        self.s2 += (z * z).sum(0) if self.kind == "diag" else z.T @ z

    def inverse_mass(self) -> torch.Tensor:
        """The regularized estimate, ``(dim,)`` or ``(dim, dim)`` float64.

        Stan's shrinkage n/(n+5) toward 1e-3 times a scaled identity, with the
        identity scaled by the mean variance so that the regularizer is relative
        (Stan's absolute 1e-3 would swamp a target with variances of 1e-12).
        """
        if self.n < 2:
            raise ValueError("need at least two draws to estimate a mass matrix")
        mean = self.s1 / self.n
        if self.kind == "diag":
            var = (self.s2 - self.n * mean * mean) / (self.n - 1)
        else:
            var = (self.s2 - self.n * torch.outer(mean, mean)) / (self.n - 1)
        diag = var if self.kind == "diag" else torch.diagonal(var)
        scale = diag.clamp_min(0).mean().clamp_min(torch.finfo(torch.float64).tiny)
        w = self.n / (self.n + 5.0)
        ridge = (1.0 - w) * 1e-3 * scale
        if self.kind == "diag":
            return w * var.clamp_min(0) + ridge
        est = w * var + ridge * torch.eye(var.shape[0], dtype=var.dtype, device=var.device)
        return 0.5 * (est + est.T)


__all__ = ["DualAveraging", "find_reasonable_step_size", "stan_windows", "MassMatrixEstimator"]
