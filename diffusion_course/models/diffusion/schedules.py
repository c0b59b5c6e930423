"""Noise schedules as data, each made by its own function, read through accessors.

This file is only about *how much noise* sits at each time; the forward
process, the losses and the samplers live in their own files.

Index convention, stated once and used everywhere in this package
------------------------------------------------------------------
Every schedule is variance preserving: ``x_t = alpha(t) x_0 + sigma(t) eps`` with
``alpha = sqrt(alpha_bar)`` and ``sigma = sqrt(1 - alpha_bar)``, and
``log_snr(t) = log(alpha^2 / sigma^2) = -gamma(t)``.

* **Discrete** schedules (``DiscreteSchedule``) have ``T`` steps and integer
  times ``t in {0, ..., T-1}``. Code step ``t`` is the paper's step ``t + 1``
  (Ho et al. 2020), so ``alpha_bar(t) = prod_{s=0}^{t} (1 - beta(s))`` is the
  paper's ``alpha_bar_{t+1}`` and equals diffusers' ``alphas_cumprod[t]``.
  ``t = -1`` denotes the data ``x_0`` itself: ``alpha_bar(-1) = 1``,
  ``sigma(-1) = 0``, ``log_snr(-1) = +inf``.
* **Continuous** schedules (``ContinuousSchedule``) have ``t in [0, 1]`` and
  ``alpha_bar(t) = sigmoid(-gamma(t))`` with ``gamma`` increasing (Kingma et al.
  2021): ``t = 0`` is the least noisy latent ``z_0``, ``t = 1`` the most noisy.
  The data itself sits beyond ``t = 0`` (``sigma = 0``); samplers append it.

Discrete tables are kept in float64 as ``log alpha_bar`` (a cumulative sum of
``log1p(-beta)``), and ``sigma^2 = -expm1(log alpha_bar)``, so neither end of a
schedule rounds to 0 or 1 (float32 tables round ``alpha_bar`` to 1 near t = 0;
that is where other implementations meet ``log(0)``). Accessors return float64
for discrete schedules; callers cast.
"""

from __future__ import annotations

import abc
import math

import torch
from torch import nn

# ---------------------------------------------------------------------------
# Discrete schedules


class DiscreteSchedule:
    """A table of ``T`` betas with float64 accessors; times are integers in ``[-1, T-1]``.

    Args:
        betas: ``(T,)``, each in ``(0, 1)``.
    """

    discrete = True
    t_min = 0

    def __init__(self, betas: torch.Tensor):
        betas = torch.as_tensor(betas, dtype=torch.float64).flatten().cpu()
        if betas.numel() < 1:
            raise ValueError("betas: need at least one step")
        if not torch.all((betas > 0) & (betas < 1)):
            raise ValueError("betas: every beta must lie in (0, 1)")
        self.betas = betas
        self.T = betas.numel()
        self.t_max = self.T - 1
        # Index 0 of the padded table is t = -1 (the data): log alpha_bar = 0.
        self._log_alpha_bar = torch.cat([torch.zeros(1, dtype=torch.float64),
                                         torch.cumsum(torch.log1p(-betas), 0)])

    def _index(self, t: torch.Tensor) -> torch.Tensor:
        t = torch.as_tensor(t)
        if t.is_floating_point():
            if not torch.all(t == torch.round(t)):
                raise ValueError("t: a discrete schedule takes integer times")
            t = t.long()
        if torch.any((t < -1) | (t > self.T - 1)):
            raise ValueError(f"t: must lie in [-1, {self.T - 1}] (-1 is the data)")
        return t + 1

    def log_alpha_bar(self, t) -> torch.Tensor:
        """``log alpha_bar(t)``, float64, shape of ``t``."""
        index = self._index(t)
        return self._log_alpha_bar.to(index.device)[index]

    def alpha_bar(self, t) -> torch.Tensor:
        """``alpha_bar(t) = prod_{s<=t} (1 - beta(s))``, float64, shape of ``t``."""
        return torch.exp(self.log_alpha_bar(t))

    def alpha(self, t) -> torch.Tensor:
        """Signal scale ``sqrt(alpha_bar(t))``."""
        return torch.exp(0.5 * self.log_alpha_bar(t))

    def sigma2(self, t) -> torch.Tensor:
        """Noise variance ``1 - alpha_bar(t)``, computed as ``-expm1(log alpha_bar)``."""
        return -torch.expm1(self.log_alpha_bar(t))

    def sigma(self, t) -> torch.Tensor:
        """Noise scale ``sqrt(1 - alpha_bar(t))``."""
        return torch.sqrt(self.sigma2(t))

    def log_snr(self, t) -> torch.Tensor:
        """``lambda(t) = log(alpha_bar / (1 - alpha_bar))``; ``+inf`` at ``t = -1``."""
        lab = self.log_alpha_bar(t)
        return lab - torch.log(-torch.expm1(lab))

    def beta(self, t) -> torch.Tensor:
        """``beta(t)`` for ``t in [0, T-1]``: the variance added by step ``t``."""
        index = self._index(t)
        if torch.any(index < 1):
            raise ValueError("t: beta(t) needs t >= 0")
        return self.betas.to(index.device)[index - 1]

    def t_from_log_snr(self, log_snr: torch.Tensor) -> torch.Tensor:
        """Fractional time where ``lambda`` takes the given values (linear interpolation).

        Returns float64 times in ``[0, T-1]``; ``lambda`` outside the table's range
        is clamped to the nearest end.
        """
        table = self.log_snr(torch.arange(self.T))          # decreasing in t
        lam = torch.as_tensor(log_snr, dtype=torch.float64).clamp(table[-1], table[0])
        # searchsorted needs increasing values: flip the table.
        rev = table.flip(0)
        hi = torch.searchsorted(rev, lam).clamp(1, self.T - 1)
        lo = hi - 1
        w = (lam - rev[lo]) / (rev[hi] - rev[lo])
        frac = lo + w                                       # index into the flipped table
        return (self.T - 1) - frac

    def __repr__(self) -> str:
        return f"DiscreteSchedule(T={self.T}, beta=[{self.betas[0]:.3g}, {self.betas[-1]:.3g}])"


def linear_schedule(T: int = 1000, beta_start: float = 1e-4, beta_end: float = 0.02
                    ) -> DiscreteSchedule:
    """Ho et al. (2020): betas linear from ``beta_start`` to ``beta_end`` over ``T`` steps."""
    if T < 1:
        raise ValueError("T: must be >= 1")
    if not 0 < beta_start <= beta_end < 1:
        raise ValueError("beta_start, beta_end: need 0 < beta_start <= beta_end < 1")
    return DiscreteSchedule(torch.linspace(beta_start, beta_end, T, dtype=torch.float64))


def cosine_schedule(T: int = 1000, offset: float = 0.008, max_beta: float = 0.999
                    ) -> DiscreteSchedule:
    """Nichol & Dhariwal (2021) Eq. 17: ``f(t) = cos^2(((t/T + s)/(1 + s)) pi/2)``.

    ``beta(t) = 1 - f(t+1)/f(t)`` (paper steps ``t+1``), capped at ``max_beta``:
    ``f(T) = 0`` would make the last beta exactly 1 and ``alpha_bar(T-1) = 0``,
    i.e. a latent with no signal and an infinite x_0-from-eps conversion. With
    the cap, ``alpha_bar(T-1)`` is about 2e-9 at T = 1000 (tiny but positive).
    """
    if T < 1:
        raise ValueError("T: must be >= 1")
    if not 0 < max_beta < 1:
        raise ValueError("max_beta: must lie in (0, 1)")
    if offset < 0:
        raise ValueError("offset: must be >= 0")
    steps = torch.arange(T + 1, dtype=torch.float64) / T
    f = torch.cos((steps + offset) / (1 + offset) * math.pi / 2) ** 2
    betas = (1 - f[1:] / f[:-1]).clamp(min=1e-12, max=max_beta)
    return DiscreteSchedule(betas)


# ---------------------------------------------------------------------------
# Continuous schedules: gamma(t) = -log SNR(t)


class ContinuousSchedule(nn.Module, abc.ABC):
    """Base class: subclasses define ``gamma(t)``, increasing on ``t in [0, 1]``."""

    discrete = False
    t_min = 0.0
    t_max = 1.0

    @abc.abstractmethod
    def gamma(self, t: torch.Tensor) -> torch.Tensor:
        ...

    def _t(self, t) -> torch.Tensor:
        t = torch.as_tensor(t)
        if not t.is_floating_point():
            t = t.double()
        if torch.any((t < 0) | (t > 1)):
            raise ValueError("t: a continuous schedule takes t in [0, 1]")
        return t

    def log_alpha_bar(self, t) -> torch.Tensor:
        """``log sigmoid(-gamma(t))``."""
        return nn.functional.logsigmoid(-self.gamma(self._t(t)))

    def alpha_bar(self, t) -> torch.Tensor:
        """``sigmoid(-gamma(t))``."""
        return torch.sigmoid(-self.gamma(self._t(t)))

    def alpha(self, t) -> torch.Tensor:
        """``sqrt(sigmoid(-gamma(t)))``."""
        return torch.sqrt(self.alpha_bar(t))

    def sigma2(self, t) -> torch.Tensor:
        """``sigmoid(gamma(t)) = 1 - alpha_bar(t)``, exact at both ends."""
        return torch.sigmoid(self.gamma(self._t(t)))

    def sigma(self, t) -> torch.Tensor:
        """``sqrt(sigmoid(gamma(t)))``."""
        return torch.sqrt(self.sigma2(t))

    def log_snr(self, t) -> torch.Tensor:
        """``-gamma(t)``."""
        return -self.gamma(self._t(t))

    def t_from_log_snr(self, log_snr: torch.Tensor, iterations: int = 60) -> torch.Tensor:
        """Invert the monotone ``log_snr`` by bisection; float64 times in ``[0, 1]``."""
        lam = torch.as_tensor(log_snr, dtype=torch.float64)
        lo = torch.zeros_like(lam)
        hi = torch.ones_like(lam)
        with torch.no_grad():
            for _ in range(iterations):
                mid = 0.5 * (lo + hi)
                # log_snr decreases in t: if lambda(mid) > target the root is later.
                later = self.log_snr(mid).double() > lam
                lo = torch.where(later, mid, lo)
                hi = torch.where(later, hi, mid)
        return 0.5 * (lo + hi)


class LinearGamma(ContinuousSchedule):
    """Fixed ``gamma(t) = gamma_min + (gamma_max - gamma_min) t`` (Kingma et al. 2021, Sec. 5).

    The defaults ``(-13.3, 5.0)`` give ``sigma(0) ~ 1.3e-3`` and ``alpha(1) ~ 0.08``.
    Computed in the dtype of ``t`` (pass float64 for exact tables).
    """

    def __init__(self, gamma_min: float = -13.3, gamma_max: float = 5.0):
        super().__init__()
        if not gamma_min < gamma_max:
            raise ValueError("gamma_min, gamma_max: need gamma_min < gamma_max")
        self.gamma_min = float(gamma_min)
        self.gamma_max = float(gamma_max)

    def gamma(self, t: torch.Tensor) -> torch.Tensor:
        """``(...) -> (...)``."""
        return self.gamma_min + (self.gamma_max - self.gamma_min) * t

    def gamma_prime(self, t: torch.Tensor) -> torch.Tensor:
        """``d gamma / dt``, constant."""
        return torch.full_like(t, self.gamma_max - self.gamma_min)


class _PositiveLinear(nn.Linear):
    """A linear layer with weights ``softplus(w) > 0``: monotone increasing in every input."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return nn.functional.linear(x, nn.functional.softplus(self.weight), self.bias)


class LearnedGamma(ContinuousSchedule):
    """Learned monotone ``gamma(t)`` (Kingma et al. 2021, App. H, "monotonic network").

    ``g(t) = l1(t) + l3(sigmoid(l2(l1(t))))`` with positive weights in all three layers
    (so ``g`` increases), normalised to ``[0, 1]`` and stretched between learned
    ends: ``gamma(t) = gamma_0 + (gamma_1 - gamma_0) (g(t) - g(0)) / (g(1) - g(0))``.

    Departure from the paper, for stability: the ends are parameterised inside
    the documented range ``[gamma_lo, gamma_hi]`` by sigmoids, with
    ``gamma_1 = gamma_0 + (gamma_hi - gamma_0) sigmoid(b)``; so however far the
    optimiser pushes the raw parameters, ``gamma`` stays monotone, inside its
    range and finite (it saturates at the bound rather than leaving it).
    """

    def __init__(self, gamma_min: float = -13.3, gamma_max: float = 5.0, hidden: int = 1024,
                 gamma_lo: float = -30.0, gamma_hi: float = 30.0):
        super().__init__()
        if not gamma_lo < gamma_min < gamma_max < gamma_hi:
            raise ValueError(f"gamma_min, gamma_max: need {gamma_lo} < gamma_min < gamma_max"
                             f" < {gamma_hi}, got {gamma_min}, {gamma_max}")
        self.gamma_lo, self.gamma_hi = float(gamma_lo), float(gamma_hi)
        self.l1 = _PositiveLinear(1, 1)
        self.l2 = _PositiveLinear(1, hidden)
        self.l3 = _PositiveLinear(hidden, 1, bias=False)
        # Inverse sigmoids of the requested ends, so training starts at them.
        u0 = (gamma_min - gamma_lo) / (gamma_hi - gamma_lo)
        u1 = (gamma_max - gamma_min) / (gamma_hi - gamma_min)
        self.raw_gamma_0 = nn.Parameter(torch.tensor(math.log(u0 / (1 - u0))))
        self.raw_gamma_1 = nn.Parameter(torch.tensor(math.log(u1 / (1 - u1))))

    def ends(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(gamma_0, gamma_1)``: scalar tensors, ``gamma_lo < gamma_0 < gamma_1 < gamma_hi``."""
        g0 = self.gamma_lo + (self.gamma_hi - self.gamma_lo) * torch.sigmoid(self.raw_gamma_0)
        g1 = g0 + (self.gamma_hi - g0) * torch.sigmoid(self.raw_gamma_1)
        return g0, g1

    def _shape(self, t: torch.Tensor) -> torch.Tensor:
        h = self.l1(t.unsqueeze(-1))
        return (h + self.l3(torch.sigmoid(self.l2(h)))).squeeze(-1)

    def shape(self, t: torch.Tensor) -> torch.Tensor:
        """The normalised monotone shape ``(g(t) - g(0)) / (g(1) - g(0))`` in ``[0, 1]``."""
        t = t.to(self.l2.weight.dtype)
        ends = self._shape(torch.tensor([0.0, 1.0], dtype=t.dtype, device=t.device))
        # Positive weights make g strictly increasing, so the span is > 0; the
        # clamp only guards a span that underflows.
        span = (ends[1] - ends[0]).clamp(min=1e-12)
        return ((self._shape(t) - ends[0]) / span).clamp(0.0, 1.0)

    def gamma(self, t: torch.Tensor) -> torch.Tensor:
        """``(...) -> (...)`` in the parameters' dtype."""
        g0, g1 = self.ends()
        return g0 + (g1 - g0) * self.shape(t)

    def gamma_prime(self, t: torch.Tensor) -> torch.Tensor:
        """``d gamma / dt`` by autograd on ``t`` only (kept in the graph for training)."""
        with torch.enable_grad():
            t = t.detach().to(self.l2.weight.dtype).requires_grad_(True)
            g = self.gamma(t)
            (dg,) = torch.autograd.grad(g.sum(), t, create_graph=True)
        return dg


__all__ = [
    "DiscreteSchedule",
    "linear_schedule",
    "cosine_schedule",
    "ContinuousSchedule",
    "LinearGamma",
    "LearnedGamma",
]
