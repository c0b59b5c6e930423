"""How long an HMC trajectory should be: the quarter-period rule, adapted in warm-up.

On a Gaussian target the Hamiltonian flow with metric M rotates each
eigen-direction of ``M Sigma`` with period ``2 pi sqrt(lambda)``. A quarter
of that period takes a point to one uncorrelated with its start (Neal 2011,
Sec. 5.4.2), and a whole period brings it back where it began — the failure
of a fixed ``step * L`` that happens to land near ``2 pi`` on a whitened
target (acceptance 0.98 and almost no movement). The rule here sets the
trajectory to a quarter period of the *widest* direction,

    T = (pi / 2) sqrt(lambda_max(M Sigma)),    L = ceil(T / h),

with ``Sigma`` estimated from the last warm-up draws, taken after the final
metric update, so the sampling phase is never tuned on itself. With a
jittered step (HMC's default 0.5) trajectories then span ``[0.5, 1.5] T``,
below ``0.75 pi sqrt(lambda_max)``: far from a whole period of any direction
at least a quarter as wide as the widest.

``QuarterPeriodRule`` is the warm-up adapter ``sample`` drives (``observe``
every warm-up iteration, ``finish`` at its end); ``whitened_scale`` and
``quarter_period_steps`` are its two pieces.
"""

from __future__ import annotations

import math

import torch

# Draws kept for the estimate: at most this many numbers (draws x dim), so a
# 10,000-d or 4,096-chain run keeps a subsample rather than everything.
_MAX_KEPT = 2_000_000


def whitened_scale(draws: torch.Tensor, inverse_mass=None) -> float:
    """Largest eigenvalue of ``M Sigma``: the widest variance in the metric's units.

    draws: ``(n >= 2, dim)``; inverse_mass: ``None``, ``(dim,)`` or ``(dim, dim)``.
    1 when the metric matches a Gaussian target exactly. Computed from the
    smaller of the two Gram matrices of the whitened, centred draws.
    """
    x = draws.detach().to(torch.float64)
    if x.dim() != 2 or x.shape[0] < 2:
        raise ValueError(f"draws must be (n >= 2, dim); got {tuple(x.shape)}")
    z = x - x.mean(0)
    if inverse_mass is not None:
        m = torch.as_tensor(inverse_mass, dtype=torch.float64, device=x.device)
        if m.dim() == 1:
            z = z * m.rsqrt()
        else:  # M^{-1} = L L^T: z = L^{-1} x has covariance L^{-1} Sigma L^{-T}, eig = eig(M Sigma)
            chol = torch.linalg.cholesky(0.5 * (m + m.T))
            z = torch.linalg.solve_triangular(chol, z.T, upper=False).T
    gram = z @ z.T if z.shape[0] < z.shape[1] else z.T @ z
    return float(torch.linalg.eigvalsh(gram).max()) / (x.shape[0] - 1)


def quarter_period_steps(step_size: float, scale: float, max_steps: int = 1024) -> int:
    """``ceil((pi / 2) sqrt(scale) / h)`` leapfrog steps, clipped to ``[1, max_steps]``."""
    if not (step_size > 0 and math.isfinite(step_size)):
        raise ValueError(f"step_size must be positive and finite; got {step_size}")
    if not (scale > 0 and math.isfinite(scale)):
        raise ValueError(f"scale must be positive and finite; got {scale}")
    return int(min(max(math.ceil(0.5 * math.pi * math.sqrt(scale) / step_size), 1), max_steps))


def scalar_step(step_size) -> float:
    """One number for a float, per-chain or per-dimension step: its median."""
    return float(torch.as_tensor(step_size, dtype=torch.float64).median())


class QuarterPeriodRule:
    """Warm-up adapter that sets HMC's ``num_leapfrog`` from the quarter-period rule.

    Keeps draws from iteration ``start`` on (the last metric update, or the
    last 10% of warm-up when the metric is not adapted); at ``finish`` it
    turns them into ``L`` for the kernel's final step and metric.
    ``record`` says what was chosen and why (put on the result).
    """

    def __init__(self, num_warmup: int, windows: list[tuple[int, int]]):
        self.start = windows[-1][1] if windows else num_warmup - max(num_warmup // 10, 2)
        self.kept: list[torch.Tensor] = []
        self.record: dict = {}
        self.every = 1

    def observe(self, i: int, kernel, previous, state, info):
        """Keep ``state.x`` from iteration ``start`` on, thinned to stay under ``_MAX_KEPT`` numbers."""
        if i >= self.start and (i - self.start) % self.every == 0:
            rows = max(_MAX_KEPT // state.x.shape[1], 2)
            self.kept.append(state.x.detach()[:rows].clone())
            if sum(k.shape[0] for k in self.kept) > rows:  # halve: every other iteration
                self.every *= 2
                self.kept = self.kept[::2]
        return kernel

    def finish(self, kernel):
        draws = torch.cat(self.kept) if self.kept else None
        if draws is None or draws.shape[0] < 2:
            self.record = {"rule": "quarter period", "num_leapfrog": kernel.warmup_leapfrog,
                           "note": "too few warm-up draws; kept the warm-up length"}
            return kernel.with_num_leapfrog(kernel.warmup_leapfrog)
        h = scalar_step(kernel.step_size)
        scale = whitened_scale(draws, kernel.inverse_mass)
        steps = quarter_period_steps(h, scale, kernel.max_leapfrog)
        self.record = {"rule": "quarter period", "whitened_scale": scale, "step_size": h,
                       "num_leapfrog": steps, "trajectory_length": steps * h,
                       "draws": int(draws.shape[0]), "capped": steps == kernel.max_leapfrog}
        return kernel.with_num_leapfrog(steps)


__all__ = ["whitened_scale", "quarter_period_steps", "scalar_step", "QuarterPeriodRule"]
