"""Score SDEs as data: VP, sub-VP and VE (Song et al. 2021, Sec. 3.4 and App. B).

A forward SDE ``dx = f(x, t) dt + g(t) dW`` on ``t in [0, 1]`` with an affine
drift has Gaussian transition kernels

    p_0t(x_t | x_0) = N(alpha(t) x_0, sigma(t)^2 I),

so each SDE here is a handful of closed forms: the drift ``f``, the diffusion
``g``, the marginal coefficients ``alpha`` and ``sigma``, and the prior
``p_1`` (sampling and log-density). They also answer the schedule accessors
of ``models/diffusion`` (``log_alpha_bar``, ``alpha``, ``sigma``, ``sigma2``,
``log_snr``, ``discrete = False``), so the exact mixture model and the DDIM
sampler take an SDE where they take a continuous schedule.

* ``VPSDE``: ``f = -beta(t) x / 2``, ``g = sqrt(beta(t))`` with
  ``beta(t) = beta_min + t (beta_max - beta_min)``; ``alpha^2 + sigma^2 = 1``.
  With ``N`` steps its discretisation is DDPM's linear schedule,
  ``beta_i = beta_min/N + i (beta_max - beta_min) / (N (N - 1))`` (Song et al.
  App. B), available as ``ddpm_schedule()``.
* ``SubVPSDE``: the same drift, ``g^2 = beta(t) (1 - alpha(t)^4)``; its
  ``sigma = 1 - alpha^2`` is below the VP one at every ``t`` (Eq. 29).
* ``VESDE``: ``f = 0``, ``sigma(t) = sigma_min (sigma_max / sigma_min)^t`` and
  ``g = sigma(t) sqrt(2 log(sigma_max / sigma_min))`` (Eq. 30): the NCSN noise
  levels in continuous time. As in the paper, the perturbation kernel is
  ``N(x_0, sigma(t)^2 I)``: the data enter already smoothed by ``sigma_min``.

Coefficients are computed in float64 from ``t`` (a ``(batch,)`` tensor, or a
float) and cast where they meet ``x``. ``t_min`` is the smallest time the
samplers visit (Song et al. use 1e-3 for VP, 1e-5 for VE): at ``t = 0``
``sigma`` vanishes (VP) and the score blows up.
"""

from __future__ import annotations

import abc
import math

import torch

from diffusion_course.models.parameterisation import expand

__all__ = ["SDE", "VPSDE", "SubVPSDE", "VESDE", "SDES", "make_sde"]

# ---------------------------------------------------------------------------
# Helpers


def _t64(t) -> torch.Tensor:
    t = torch.as_tensor(t)
    t = t.double() if t.device.type != "mps" else t.float()
    if torch.any((t < 0) | (t > 1)) or not torch.all(torch.isfinite(t)):
        raise ValueError(f"t: an SDE's time lies in [0, 1], got values in "
                         f"[{float(t.min()):.3g}, {float(t.max()):.3g}]")
    return t


def _check_t_min(t_min: float) -> float:
    if not 0.0 < t_min < 1.0:
        raise ValueError(f"t_min: must lie in (0, 1), got {t_min}")
    return float(t_min)


def _sum_dims(x: torch.Tensor) -> torch.Tensor:
    return x.reshape(x.shape[0], -1).sum(1)


# ---------------------------------------------------------------------------
# The base class


class SDE(abc.ABC):
    """A forward SDE with Gaussian kernels; subclasses give ``log_alpha``, ``sigma2``, ``g2``.

    Every method takes ``t`` of shape ``(batch,)`` (or a float) in ``[0, 1]``.
    """

    discrete = False
    t_max = 1.0
    name = "sde"

    def __init__(self, t_min: float):
        self.t_min = _check_t_min(t_min)

    # --- what each SDE defines ------------------------------------------------
    @abc.abstractmethod
    def log_alpha(self, t) -> torch.Tensor:
        """``log alpha(t)``, the log of the mean coefficient; float64, shape of ``t``."""

    @abc.abstractmethod
    def sigma2(self, t) -> torch.Tensor:
        """``sigma(t)^2``, the kernel's variance; float64, shape of ``t``."""

    @abc.abstractmethod
    def g2(self, t) -> torch.Tensor:
        """``g(t)^2``, the squared diffusion coefficient; float64, shape of ``t``."""

    @abc.abstractmethod
    def drift_coef(self, t) -> torch.Tensor:
        """``c(t)`` of the linear drift ``f(x, t) = c(t) x``; float64, shape of ``t``."""

    @abc.abstractmethod
    def prior_std(self) -> float:
        """Standard deviation of the Gaussian prior ``p_1 = N(0, std^2 I)``."""

    # --- derived ----------------------------------------------------------------
    def alpha(self, t) -> torch.Tensor:
        """Mean coefficient ``alpha(t)``."""
        return torch.exp(self.log_alpha(t))

    def sigma(self, t) -> torch.Tensor:
        """Kernel standard deviation ``sigma(t)``."""
        return torch.sqrt(self.sigma2(t))

    def log_alpha_bar(self, t) -> torch.Tensor:
        """``log alpha(t)^2`` (the diffusion package's ``log alpha_bar``)."""
        return 2.0 * self.log_alpha(t)

    def log_snr(self, t) -> torch.Tensor:
        """``log(alpha^2 / sigma^2)``, decreasing in ``t``."""
        return 2.0 * self.log_alpha(t) - torch.log(self.sigma2(t))

    def diffusion(self, t) -> torch.Tensor:
        """``g(t)``, float64, shape of ``t``."""
        return torch.sqrt(self.g2(t))

    def drift(self, x: torch.Tensor, t) -> torch.Tensor:
        """``f(x, t)``: ``x (batch, ...)``, ``t (batch,)`` -> ``(batch, ...)``."""
        return expand(self.drift_coef(t), x) * x

    def marginal(self, x0: torch.Tensor, t) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean ``alpha(t) x_0`` ``(batch, ...)`` and std ``sigma(t)`` ``(batch,)`` of ``p_0t``."""
        return expand(self.alpha(t), x0) * x0, self.sigma(t).to(x0.dtype)

    def prior_sample(self, shape, generator: torch.Generator | None = None,
                     dtype=torch.float32, device=None) -> torch.Tensor:
        """``shape`` draws of the prior ``N(0, prior_std^2 I)``."""
        gdev = generator.device if generator is not None else device
        z = torch.randn(tuple(shape), generator=generator, dtype=dtype, device=gdev)
        return self.prior_std() * z.to(device) if device is not None else self.prior_std() * z

    def prior_log_prob(self, x: torch.Tensor) -> torch.Tensor:
        """``log N(x; 0, prior_std^2 I)`` summed over all but the first dim: ``(batch,)``."""
        s = self.prior_std()
        d = x[0].numel()
        return -0.5 * _sum_dims(x * x) / s ** 2 - d * (math.log(s) + 0.5 * math.log(2 * math.pi))

    # --- discretisations used by the predictors ----------------------------------
    def discretize(self, x: torch.Tensor, t, s):
        """``(f_i, G_i)`` of the forward chain from ``s`` to ``t > s`` (Song et al. Eq. 45).

        Default: Euler–Maruyama, ``f_i = f(x, t) (t - s)``, ``G_i = g(t) sqrt(t - s)``.
        Returns ``f_i (batch, ...)`` and ``G_i (batch,)`` float64.
        """
        dt = _t64(t) - _t64(s)
        return self.drift(x, t) * expand(dt, x), self.diffusion(t) * torch.sqrt(dt)

    def ancestral_times(self, n: int) -> torch.Tensor:
        """``(n,)`` float64 times of the ancestral predictor: ``linspace(1, t_min, n)``."""
        return torch.linspace(1.0, self.t_min, n, dtype=torch.float64)

    def ancestral_step(self, x, score, t, s, noise):
        """One ancestral step from ``t`` to ``s < t`` (``s = None``: to the data)."""
        raise ValueError(f"sde: the ancestral predictor is defined for the VP and VE SDEs "
                         f"(Song et al. 2021, App. F), not {self.name}; use reverse_diffusion")

    def corrector_alpha(self, t, s) -> torch.Tensor:
        """The ``alpha_i`` of the Langevin corrector's step (Song et al. Alg. 5); 1 by default."""
        return torch.ones_like(_t64(t))

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self._describe()}, t_min={self.t_min:g})"


# ---------------------------------------------------------------------------
# Variance preserving and sub-VP


class VPSDE(SDE):
    """Variance-preserving SDE (DDPM in continuous time).

    Args:
        beta_min, beta_max: ``0 <= beta_min < beta_max`` (paper: 0.1 and 20).
        N: steps of the discretisation whose betas are DDPM's linear schedule.
        t_min: smallest time visited by the samplers.
    """

    name = "vp"

    def __init__(self, beta_min: float = 0.1, beta_max: float = 20.0, N: int = 1000,
                 t_min: float = 1e-3):
        super().__init__(t_min)
        if beta_min < 0:
            raise ValueError(f"beta_min: must be >= 0, got {beta_min}")
        if not beta_max > beta_min:
            raise ValueError(f"beta_max: must exceed beta_min = {beta_min}, got {beta_max}")
        if int(N) != N or N < 2:
            raise ValueError(f"N: must be an integer >= 2, got {N}")
        if not beta_max / N < 1:
            raise ValueError(f"N: the discrete betas beta_max / N must be < 1, got {beta_max / N}")
        self.beta_min, self.beta_max, self.N = float(beta_min), float(beta_max), int(N)

    def _describe(self):
        return f"beta_min={self.beta_min:g}, beta_max={self.beta_max:g}"

    def beta(self, t) -> torch.Tensor:
        """``beta(t) = beta_min + t (beta_max - beta_min)``."""
        return self.beta_min + _t64(t) * (self.beta_max - self.beta_min)

    def log_alpha(self, t):
        # -1/2 int_0^t beta = -t^2 (beta_max - beta_min) / 4 - t beta_min / 2 (Eq. 29).
        t = _t64(t)
        return -0.25 * t * t * (self.beta_max - self.beta_min) - 0.5 * t * self.beta_min

    def sigma2(self, t):
        return -torch.expm1(2.0 * self.log_alpha(t))

    def g2(self, t):
        return self.beta(t)

    def drift_coef(self, t):
        return -0.5 * self.beta(t)

    def prior_std(self) -> float:
        return 1.0

    # --- DDPM as the discretisation ----------------------------------------------
    @property
    def discrete_betas(self) -> torch.Tensor:
        """``(N,)`` float64: ``linspace(beta_min / N, beta_max / N, N)`` (DDPM's linear betas)."""
        return torch.linspace(self.beta_min / self.N, self.beta_max / self.N, self.N,
                              dtype=torch.float64)

    def ddpm_schedule(self):
        """The ``DiscreteSchedule`` of ``discrete_betas``; its step ``k`` sits at ``t = (k + 1) / N``."""
        from diffusion_course.models.diffusion.schedules import DiscreteSchedule

        return DiscreteSchedule(self.discrete_betas)

    def _table_log_alpha_bar(self, t) -> torch.Tensor:
        """``log alpha_bar`` of the DDPM table at step ``k = round(t N) - 1`` (0 for ``None``)."""
        if t is None:
            return torch.zeros((), dtype=torch.float64)
        k = (torch.round(_t64(t) * self.N).long() - 1).clamp(0, self.N - 1)
        table = torch.cumsum(torch.log1p(-self.discrete_betas), 0)
        return table.to(k.device)[k]

    def discretize(self, x, t, s):
        # DDPM's chain between the grid times: x_t = sqrt(1 - b) x_s + sqrt(b) z with
        # b = 1 - alpha_t^2 / alpha_s^2 (Song et al. Eq. 46 with the kernel's exact b).
        b = -torch.expm1(2.0 * (self.log_alpha(t) - self.log_alpha(s)))
        return expand(torch.sqrt(1.0 - b) - 1.0, x) * x, torch.sqrt(b)

    def ancestral_times(self, n: int) -> torch.Tensor:
        """DDPM's trailing grid of ``n`` table steps ``k``, as times ``(k + 1) / N`` (float64)."""
        from diffusion_course.models.diffusion.grids import time_grid

        return (time_grid(self.ddpm_schedule(), n, "trailing").double() + 1.0) / self.N

    def ancestral_step(self, x, score, t, s, noise):
        """DDPM's ancestral step on its table (Song et al. Eq. 47; Ho et al. Alg. 2, var = beta).

        ``x_s = (x + b score) / sqrt(1 - b) + sqrt(b) z`` with
        ``b = 1 - alpha_bar_k(t) / alpha_bar_k(s)`` from the DDPM table (the respaced
        beta when the grid skips steps); ``s = None`` is the data and adds no noise.
        """
        b = -torch.expm1(self._table_log_alpha_bar(t) - self._table_log_alpha_bar(s))
        b = b.to(x.device)
        mean = (x + expand(b, x) * score) / expand(torch.sqrt(1.0 - b), x)
        return mean if s is None else mean + expand(torch.sqrt(b), x) * noise

    def corrector_alpha(self, t, s):
        # Song et al.'s alpha_i = 1 - beta_i, here alpha_t^2 / alpha_s^2 of the grid.
        if s is None:
            return torch.ones_like(_t64(t))
        return torch.exp(2.0 * (self.log_alpha(t) - self.log_alpha(s)))


class SubVPSDE(VPSDE):
    """Sub-VP SDE (Song et al. 2021, Eq. 29): VP's drift, ``g^2 = beta (1 - alpha^4)``."""

    name = "subvp"

    def sigma2(self, t):
        one_minus = -torch.expm1(2.0 * self.log_alpha(t))          # 1 - alpha^2
        return one_minus * one_minus

    def g2(self, t):
        return self.beta(t) * -torch.expm1(4.0 * self.log_alpha(t))

    def discretize(self, x, t, s):
        return SDE.discretize(self, x, t, s)

    def ancestral_times(self, n):
        return SDE.ancestral_times(self, n)

    def ancestral_step(self, x, score, t, s, noise):
        return SDE.ancestral_step(self, x, score, t, s, noise)

    def corrector_alpha(self, t, s):
        return SDE.corrector_alpha(self, t, s)


# ---------------------------------------------------------------------------
# Variance exploding


class VESDE(SDE):
    """Variance-exploding SDE: NCSN's geometric noise levels in continuous time (Eq. 30).

    Args:
        sigma_min, sigma_max: ``0 < sigma_min < sigma_max`` (Song & Ermon 2020 take
            ``sigma_max`` near the data's largest pairwise distance, ``ncsn.sigma_max_from_data``;
            for data far from the origin the prior ``N(0, sigma_max^2 I)`` needs more,
            ``ncsn.ve_sigma_max``).
        t_min: smallest time visited by the samplers.
    """

    name = "ve"

    def __init__(self, sigma_min: float = 0.01, sigma_max: float = 50.0, t_min: float = 1e-5):
        super().__init__(t_min)
        if not sigma_min > 0:
            raise ValueError(f"sigma_min: must be > 0, got {sigma_min}")
        if not sigma_min < sigma_max:
            raise ValueError(f"sigma_min: must be < sigma_max = {sigma_max}, got {sigma_min}")
        if not math.isfinite(sigma_max):
            raise ValueError(f"sigma_max: must be finite, got {sigma_max}")
        self.sigma_min, self.sigma_max = float(sigma_min), float(sigma_max)
        self._log_ratio = math.log(self.sigma_max / self.sigma_min)

    def _describe(self):
        return f"sigma_min={self.sigma_min:g}, sigma_max={self.sigma_max:g}"

    def log_alpha(self, t):
        return torch.zeros_like(_t64(t))

    def sigma(self, t):
        return self.sigma_min * torch.exp(self._log_ratio * _t64(t))

    def sigma2(self, t):
        return self.sigma(t) ** 2

    def g2(self, t):
        # d sigma^2 / dt = 2 sigma^2 log(sigma_max / sigma_min).
        return 2.0 * self._log_ratio * self.sigma2(t)

    def drift_coef(self, t):
        return torch.zeros_like(_t64(t))

    def prior_std(self) -> float:
        return self.sigma_max

    def discretize(self, x, t, s):
        # SMLD's chain x_t = x_s + sqrt(sigma_t^2 - sigma_s^2) z (Song et al. Eq. 45).
        return torch.zeros_like(x), torch.sqrt(self.sigma2(t) - self.sigma2(s))

    def ancestral_step(self, x, score, t, s, noise):
        """SMLD's ancestral step (Song et al. 2021, Eq. 47): the posterior of ``x_s`` given ``x_t``.

        ``x_s = x + (sigma_t^2 - sigma_s^2) score + sqrt(sigma_s^2 (sigma_t^2 - sigma_s^2)
        / sigma_t^2) z``; ``s = None`` is the data (``sigma_s = 0``, no noise).
        """
        s2_t = self.sigma2(t).to(x.device)
        s2_s = torch.zeros_like(s2_t) if s is None else self.sigma2(s).to(x.device)
        mean = x + expand(s2_t - s2_s, x) * score
        if s is None:
            return mean
        return mean + expand(torch.sqrt(s2_s * (s2_t - s2_s) / s2_t), x) * noise


SDES = {"vp": VPSDE, "subvp": SubVPSDE, "ve": VESDE}


def make_sde(name: str, **kwargs) -> SDE:
    """Build an SDE by name (``"vp"``, ``"subvp"``, ``"ve"``) with its keyword arguments.

    The one place where a name becomes an object (configs call this).
    """
    if name not in SDES:
        raise ValueError(f"sde: unknown SDE name {name!r}; known: {sorted(SDES)}")
    return SDES[name](**kwargs)
