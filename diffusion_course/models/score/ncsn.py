"""NCSN sampling: annealed Langevin dynamics with the core's ``AnnealedLangevin`` kernel.

Song & Ermon (2019, Alg. 1) sample a noise-conditional score network by
running Langevin dynamics at each of ``L`` decreasing noise levels
``sigma_1 > ... > sigma_L``, ``T`` steps per level with step
``h_i = eps sigma_i^2 / sigma_L^2`` (so ``h_i / sigma_i^2`` is the same at every
level). Song & Ermon (2020, "Improved techniques") fix the ingredients:

* Technique 1: ``sigma_1`` about the largest pairwise distance of the training
  data (``sigma_max_from_data``), so that the first level reaches every mode;
* Technique 2: geometric levels (``geometric_sigmas``);
* beyond Technique 1, which looks only at distances *between* data points, the
  VE prior ``N(0, sigma_max^2 I)`` also has to match ``p_1``, the data blurred by
  ``sigma_max``, whose mean is the data's mean: ``ve_prior_kl`` measures the
  mismatch and ``ve_sigma_max`` raises ``sigma_max`` until it is below a bound.
  A sampler that follows the probability-flow ODE carries this mismatch to its
  samples unchanged (the map is a bijection, so the KL is invariant); the
  reverse SDE shrinks it.
* the final denoising step ``x + sigma_L^2 s(x, sigma_L)`` (Tweedie's formula),
  which removes the last level's noise (Sec. 3.3 and App. B).

A noise-conditional score here is a ``model(x_t, t)`` on the VE SDE, whose
``sigma(t)`` are exactly geometric levels; ``NoiseConditionalScore`` turns it
into the score-only target ``grad_log_prob(x, sigma)`` that the kernel takes
(DESIGN: "a score network at a noise level is a score-only target"). The
Langevin rule, its noise and the per-level step scaling are the core's
(``samplers.noise_levels``, ``samplers.AnnealedLangevin``); nothing of them is
written again here.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch

from diffusion_course.samplers import AnnealedLangevin, noise_levels

from .sampling import ScoreFn, check_nfe

__all__ = ["sigma_max_from_data", "ve_prior_kl", "ve_sigma_max", "geometric_sigmas", "NoiseConditionalScore",
           "annealed_langevin_sample"]


def sigma_max_from_data(x: torch.Tensor, max_points: int = 4096,
                        generator: torch.Generator | None = None) -> float:
    """The largest pairwise Euclidean distance of ``x (n, ...)`` (Song & Ermon 2020, Technique 1).

    Above ``max_points`` rows a random subset of that size is used (a lower
    bound on the maximum, close to it for any data set with a few far points).
    """
    flat = x.reshape(x.shape[0], -1).double()
    if flat.shape[0] < 2:
        raise ValueError(f"x: need at least two points, got {flat.shape[0]}")
    if flat.shape[0] > max_points:
        idx = torch.randperm(flat.shape[0], generator=generator)[:max_points]
        flat = flat[idx.to(flat.device)]
    best = 0.0
    for chunk in flat.split(1024):                       # O(chunk * n) memory
        best = max(best, float(torch.cdist(chunk, flat).max()))
    return best


def ve_prior_kl(x: torch.Tensor, sigma_max: float) -> float:
    """Gaussian part of ``KL(p_1 || N(0, sigma_max^2 I))`` for the VE SDE, in nats.

    ``p_1`` is the data ``x (n, ...)`` convolved with ``N(0, sigma_max^2 I)``; with
    the data's mean ``m`` and covariance eigenvalues ``l_i``, its moment-matched
    Gaussian has KL to the prior

        0.5 [ |m|^2 / s^2 + sum_i (l_i / s^2 - log(1 + l_i / s^2)) ],  s = sigma_max.

    ``KL(p_1 || prior)`` is this plus ``KL(p_1 || its Gaussian)`` (the prior is
    Gaussian), so the value is a lower bound; the mean term falls only as
    ``1 / s^2`` and dominates for data not centred on the origin.
    """
    flat = x.reshape(x.shape[0], -1).double()
    if flat.shape[0] < 2:
        raise ValueError(f"x: need at least two points, got {flat.shape[0]}")
    if not sigma_max > 0:
        raise ValueError(f"sigma_max: must be > 0, got {sigma_max}")
    mean = flat.mean(0)
    centred = flat - mean
    # Eigenvalues of the covariance from the (n, d) centred data: SVD of whichever is smaller.
    lam = torch.linalg.svdvals(centred) ** 2 / (flat.shape[0] - 1)
    r = lam / float(sigma_max) ** 2
    return 0.5 * (float(mean @ mean) / float(sigma_max) ** 2 + float((r - torch.log1p(r)).sum()))


def ve_sigma_max(x: torch.Tensor, kl: float = 1e-4, max_points: int = 4096,
                 generator: torch.Generator | None = None) -> float:
    """``sigma_max`` for a VE SDE on data ``x (n, ...)``: Technique 1, raised until the prior fits.

    The larger of ``sigma_max_from_data(x)`` and the smallest ``sigma`` with
    ``ve_prior_kl(x, sigma) <= kl`` (found by bisection in ``log sigma``; the KL falls
    monotonically in ``sigma``). For data centred on the origin the pairwise
    distance usually wins; for data whose mean is far from it (``|m| = 7`` in the
    16-D benchmark mixture) the mean term ``|m|^2 / 2 sigma^2`` asks for much more.
    """
    if not kl > 0:
        raise ValueError(f"kl: must be > 0, got {kl}")
    lo = sigma_max_from_data(x, max_points, generator)
    if ve_prior_kl(x, lo) <= kl:
        return lo
    hi = 2 * lo
    while ve_prior_kl(x, hi) > kl:
        lo, hi = hi, 2 * hi
    for _ in range(60):
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if ve_prior_kl(x, mid) > kl else (lo, mid)
        if hi / lo < 1 + 1e-6:
            break
    return hi


def geometric_sigmas(sigma_max: float, sigma_min: float, num: int) -> torch.Tensor:
    """``(num,)`` float64 levels from ``sigma_max`` down to ``sigma_min``, geometric (Technique 2)."""
    if not sigma_min > 0:
        raise ValueError(f"sigma_min: must be > 0, got {sigma_min}")
    if not sigma_min < sigma_max:
        raise ValueError(f"sigma_min: must be < sigma_max = {sigma_max}, got {sigma_min}")
    if isinstance(num, bool) or int(num) != num or num < 1:
        raise ValueError(f"num: must be an integer >= 1, got {num!r}")
    if num == 1:
        return torch.tensor([float(sigma_min)], dtype=torch.float64)
    return torch.logspace(math.log10(sigma_max), math.log10(sigma_min), int(num),
                          dtype=torch.float64)


class NoiseConditionalScore:
    """``grad_log_prob(x, sigma)`` of a ``model(x_t, t)`` on a VE SDE: a score-only target.

    ``sigma`` must lie in ``[sde.sigma_min, sde.sigma_max]``; it is mapped to the
    SDE time ``t = log(sigma / sigma_min) / log(sigma_max / sigma_min)``.
    The core's kernels hold chains as ``(chains, dim)``: for images give
    ``data_shape = (C, H, W)`` and the target reshapes on the way to the model.
    ``calls`` counts the model evaluations.
    """

    def __init__(self, model: Callable, sde, prediction: str = "eps",
                 data_shape: tuple[int, ...] | None = None):
        if not hasattr(sde, "sigma_max"):
            raise ValueError(f"sde: annealed Langevin needs the VE SDE's noise levels, got {sde!r}")
        self.sde = sde
        self.score_fn = ScoreFn(model, sde, prediction)
        self.data_shape = None if data_shape is None else tuple(data_shape)
        self.step = 0

    @property
    def calls(self) -> int:
        return self.score_fn.calls

    def time(self, sigma: float) -> float:
        """The VE time of noise level ``sigma``."""
        lo, hi = self.sde.sigma_min, self.sde.sigma_max
        if not lo * (1 - 1e-9) <= sigma <= hi * (1 + 1e-9):
            raise ValueError(f"sigma: {sigma} lies outside the SDE's [{lo}, {hi}]")
        return min(max(math.log(sigma / lo) / math.log(hi / lo), 0.0), 1.0)

    def grad_log_prob(self, x: torch.Tensor, sigma: float) -> torch.Tensor:
        """``s(x, sigma)``: ``(chains, dim)`` (or ``(chains, ...)`` without ``data_shape``)."""
        if self.data_shape is None:
            return self.score_fn(x, self.time(float(sigma)), self.step)
        s = self.score_fn(x.reshape((-1,) + self.data_shape), self.time(float(sigma)), self.step)
        return s.reshape(x.shape)


@torch.no_grad()
def annealed_langevin_sample(model: Callable, sde, x_init: torch.Tensor, nfe: int, *,
                             steps_per_level: int = 5, eps: float = 2e-5,
                             denoise: bool = True, sigma_max: float | None = None,
                             prediction: str = "eps", generator: torch.Generator | None = None,
                             callback: Callable | None = None) -> torch.Tensor:
    """Annealed Langevin dynamics (Song & Ermon 2019, Alg. 1; 2020), exactly ``nfe`` evaluations.

    ``L = (nfe - denoise) / steps_per_level`` geometric levels from
    ``sigma_max`` (default ``sde.sigma_max``) to ``sde.sigma_min``; at level
    ``i`` the kernel takes ``steps_per_level`` steps ``x + h_i s + sqrt(2 h_i) z``
    with ``h_i = eps sigma_i^2 / sigma_L^2``; then, if ``denoise``, the final
    step ``x + sigma_L^2 s(x, sigma_L)``.

    Args:
        x_init: ``(chains, ...)`` starting points (e.g. ``sde.prior_sample`` or uniform noise).
        eps: the step at the smallest level (Song & Ermon's ``epsilon``).
    Returns:
        ``(chains, ...)`` samples. The callback gets ``step``, ``sigma``, ``x``, ``nfe``.
    """
    nfe = check_nfe(nfe, steps_per_level + int(denoise))
    if isinstance(steps_per_level, bool) or int(steps_per_level) != steps_per_level or steps_per_level < 1:
        raise ValueError(f"steps_per_level: must be an integer >= 1, got {steps_per_level!r}")
    if not eps > 0:
        raise ValueError(f"eps: must be > 0, got {eps}")
    if (nfe - int(denoise)) % steps_per_level:
        raise ValueError(f"nfe: must be {int(denoise)} + a multiple of steps_per_level = "
                         f"{steps_per_level}, got {nfe}")
    target = NoiseConditionalScore(model, sde, prediction, tuple(x_init.shape[1:]))
    num_levels = (nfe - int(denoise)) // steps_per_level
    sigmas = geometric_sigmas(sde.sigma_max if sigma_max is None else sigma_max, sde.sigma_min,
                              num_levels) if num_levels > 1 else torch.tensor([sde.sigma_min],
                                                                              dtype=torch.float64)
    schedule = noise_levels(sigmas, steps_per_level)
    kernel = AnnealedLangevin(step_size=eps, schedule=schedule)
    state = kernel.init(x_init.reshape(x_init.shape[0], -1), target)
    diverged = 0
    for k in range(len(schedule)):
        target.step = k
        state, info = kernel.step(state, target, generator)
        diverged += int(info.divergent.sum())
        if callback is not None:
            callback({"step": k, "sigma": schedule.at(k)[0], "x": state.x.reshape(x_init.shape),
                      "nfe": target.calls,
                      "divergences": diverged})
    x = state.x.reshape(x_init.shape)
    target.data_shape = None
    if denoise:
        target.step = len(schedule)
        s_min = float(sigmas[-1])
        x = x + s_min ** 2 * target.grad_log_prob(x, s_min)
        if callback is not None:
            callback({"step": len(schedule), "sigma": 0.0, "x": x, "nfe": target.calls,
                      "divergences": diverged})
    return x
