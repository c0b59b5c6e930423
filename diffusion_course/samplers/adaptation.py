"""Warm-up adaptation: dual-averaging step size and windowed mass matrices.

- ``find_reasonable_step_size``: doubling/halving search for a starting step
  (Hoffman & Gelman 2014, Alg. 4), so targets with scales of 1e-6 or 1e6 start
  near the right step instead of spending the warm-up getting there.
- ``DualAveraging``: Nesterov dual averaging of log h toward a target
  acceptance rate (Hoffman & Gelman 2014, Alg. 5), one per chain during
  warm-up, pooled into one step size at its end. Kernels with
  ``pooled_warmup_step`` (NUTS) pool it earlier, at the end of the initial
  fast interval (``initial_buffer``), and adapt one step for all chains after.
- ``MassMatrixEstimator`` and ``stan_windows``: Stan's warm-up windows
  (fast 75 / doubling slow windows from 25 / fast 50). At the end of each slow
  window the inverse mass matrix (diagonal or dense) is set from the draws of
  all chains in that window, regularized toward a scaled identity.

The returned step size is the median over chains of the dual-averaging
*averages* ``exp(log h_bar)``, and it is the one the sampling phase uses.
"""

from __future__ import annotations

import math

import torch

# ---------------------------------------------------------------------------
# Step size
#
# During warm-up every chain has its own step size (a factor h on the
# kernel's base step, shape (chains,)), so a chain that starts in a stiff
# corner can shrink its step and walk out instead of diverging at the bulk's
# step forever — and cannot drag the others down with it. At the end the
# factors are pooled into one step size (the median over chains, in log).


def _accept(info) -> torch.Tensor:
    return torch.nan_to_num(info.accept_prob, nan=0.0)


def compose_step(base, factor):
    """The kernel step for a base step (float or ``(dim,)``) and a factor.

    factor: a float (one step for all chains) or ``(chains,)`` (one per chain,
    returned as ``(chains, 1)`` or ``(chains, dim)`` so it broadcasts over x).
    """
    if not isinstance(factor, torch.Tensor):
        return base * factor
    f = factor[:, None]
    if isinstance(base, torch.Tensor):
        return f * base.to(f)
    return f * base


def find_reasonable_step_size(kernel, state, target, generator, target_accept: float, base=None,
                              initial: torch.Tensor | None = None,
                              max_iters: int = 60, any_active=None) -> torch.Tensor:
    """Per chain, double or halve the step until acceptance crosses ``target_accept``.

    Trials use a one-leapfrog HMC (cheap, as in Stan; the kernel's
    ``trial_kernel()`` where it has one); the chains do not move.

    Args:
        base: the base step (``kernel.step_size`` when ``None``).
        initial: ``(chains,)`` starting factors (ones when ``None``).
        any_active: ``mask -> bool``, whether any chain is still searching
            (``mask.any()`` when ``None``; across processes, over all ranks,
            so every rank runs as many trials as one process would).
    Returns:
        ``(chains,)`` factors on ``base``.
    """
    # Trajectory kernels (HMC, NUTS, ChEES) offer a one-leapfrog trial with their metric.
    trial = kernel.trial_kernel() if hasattr(kernel, "trial_kernel") else kernel
    base = kernel.step_size if base is None else base
    x = state.x
    h = torch.ones(x.shape[0], dtype=x.dtype, device=x.device) if initial is None else initial.clone()
    active = torch.ones(x.shape[0], dtype=torch.bool, device=x.device)
    direction = None
    for _ in range(max_iters):
        _, info = trial.with_step_size(compose_step(base, h)).step(state, target, generator)
        up = _accept(info) > target_accept
        if direction is None:
            direction = up
        active &= direction == up  # a chain is done once its acceptance crosses the target
        if not (active.any() if any_active is None else any_active(active)):
            break
        h = torch.where(active, torch.where(direction, 2.0 * h, 0.5 * h), h)
    return h


class DualAveraging:
    """Dual averaging of log h, per chain (Hoffman & Gelman 2014, Eq. 6 and Alg. 5).

    log h_{t+1} = mu - sqrt(t) / gamma * H_bar_t,
    H_bar_t = (1 - 1/(t + t0)) H_bar_{t-1} + (target - a_t) / (t + t0),
    log h_bar_t = t^{-kappa} log h_t + (1 - t^{-kappa}) log h_bar_{t-1},
    with mu = log(10 h_0). All state is ``(chains,)``; ``initial`` may be a float.
    """

    def __init__(self, target_accept: float, initial, gamma: float = 0.05, t0: float = 10.0,
                 kappa: float = 0.75):
        if not 0.0 < target_accept < 1.0:
            raise ValueError(f"target_accept must be in (0, 1); got {target_accept}")
        self.target_accept, self.gamma, self.t0, self.kappa = target_accept, gamma, t0, kappa
        self.restart(initial)

    def restart(self, initial) -> None:
        """Start again from step ``initial`` (after the metric changed)."""
        h = torch.as_tensor(initial, dtype=torch.float64)
        self.mu = torch.log(10.0 * h)
        self.log_h, self.log_h_bar = torch.log(h), torch.zeros_like(h)
        self.h_bar, self.t = torch.zeros_like(h), 0

    def update(self, accept) -> torch.Tensor:
        """Feed the acceptance probabilities ``(chains,)``; return the next steps."""
        a = torch.as_tensor(accept).to(self.log_h)
        self.t += 1
        eta = 1.0 / (self.t + self.t0)
        self.h_bar = (1.0 - eta) * self.h_bar + eta * (self.target_accept - a)
        self.log_h = self.mu - math.sqrt(self.t) / self.gamma * self.h_bar
        w = self.t ** (-self.kappa)
        self.log_h_bar = w * self.log_h + (1.0 - w) * self.log_h_bar
        return torch.exp(self.log_h)

    @property
    def final(self) -> torch.Tensor:
        """The averaged steps ``(chains,)``."""
        return torch.exp(self.log_h_bar if self.t > 0 else self.log_h)

    def pooled(self, final: torch.Tensor | None = None) -> float:
        """One step for all chains: the median of the averaged steps, in log.

        final: the averaged steps of all chains when this object holds only
        some of them (``(all chains,)``; ``self.final`` when ``None``).
        """
        final = self.final if final is None else final
        return math.exp(torch.log(final).median().item())


# ---------------------------------------------------------------------------
# Mass matrix


def initial_buffer(num_warmup: int, init_buffer: int = 75, term_buffer: int = 50,
                   base_window: int = 25) -> int:
    """The length of Stan's initial fast interval within ``num_warmup`` iterations.

    75 iterations, or 15% of a warm-up too short for 75 + 25 + 50; the first
    slow window of ``stan_windows`` starts there (when there is one).
    """
    if init_buffer + term_buffer + base_window > num_warmup:
        return int(0.15 * num_warmup)
    return init_buffer


def stan_windows(num_warmup: int, init_buffer: int = 75, term_buffer: int = 50,
                 base_window: int = 25) -> list[tuple[int, int]]:
    """Stan's slow adaptation windows ``[(start, end), ...]`` within ``num_warmup`` iterations.

    Short warm-ups scale the buffers to 15% / 75% / 10% as Stan does; under 20
    iterations there are no windows (step size only).
    """
    if num_warmup < 20:
        return []
    if init_buffer + term_buffer + base_window > num_warmup:
        init_buffer, term_buffer = initial_buffer(num_warmup), int(0.1 * num_warmup)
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


__all__ = ["DualAveraging", "find_reasonable_step_size", "compose_step", "initial_buffer", "stan_windows",
           "MassMatrixEstimator"]
