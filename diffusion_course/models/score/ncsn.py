"""NCSN sampling: annealed Langevin dynamics with the core's ``AnnealedLangevin`` kernel.

Song & Ermon (2019, Alg. 1) sample a noise-conditional score network by
running Langevin dynamics at each of ``L`` decreasing noise levels
``sigma_1 > ... > sigma_L``, ``T`` steps per level with step
``h_i = eps sigma_i^2 / sigma_L^2`` (so ``h_i / sigma_i^2`` is the same at every
level). Song & Ermon (2020, "Improved techniques") fix the ingredients:

* Technique 1: ``sigma_1`` about the largest pairwise distance of the training
  data (``sigma_max_from_data``), so that the first level reaches every mode;
* Technique 2: geometric levels (``geometric_sigmas``);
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

__all__ = ["sigma_max_from_data", "geometric_sigmas", "NoiseConditionalScore",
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
