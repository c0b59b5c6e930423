"""The fixed linear-Gaussian encoder: forward process, posterior, parameterisations.

A variational diffusion model is a Markovian hierarchical VAE whose encoder
is fixed. This file holds that encoder's closed forms, for any schedule of
``schedules.py`` and any pair of times ``s < t``:

* forward: ``q(x_t | x_0) = N(alpha_t x_0, sigma_t^2 I)``;
* posterior: ``q(x_s | x_t, x_0) = N(mu, var I)`` with (Ho et al. 2020 Eq. 7,
  written for a skip ``s < t``, with ``alpha_bar_{t|s} = alpha_bar_t / alpha_bar_s``)
  ``mu = sqrt(alpha_bar_s) beta_{t|s} / (1 - alpha_bar_t) x_0
  + sqrt(alpha_bar_{t|s}) (1 - alpha_bar_s) / (1 - alpha_bar_t) x_t`` and
  ``var = (1 - alpha_bar_s) / (1 - alpha_bar_t) beta_{t|s}``;
* the three network outputs ``eps``, ``x0``, ``v = alpha eps - sigma x_0``
  (Salimans & Ho 2022) and the score ``-eps / sigma``: their conversions live in
  ``diffusion_course.models.parameterisation`` (shared with the score models)
  and are re-exported here.

Coefficients are computed from ``log alpha_bar`` (float64 for discrete
schedules) and cast to the data's dtype at the end. Times ``t`` are tensors of
shape ``(batch,)`` in the schedule's own unit.
"""

from __future__ import annotations

import torch

from diffusion_course.models.parameterisation import (PREDICTIONS, convert, expand,
                                                     from_x0_eps, to_x0_eps)

# ---------------------------------------------------------------------------
# Forward process and posterior


def q_sample(schedule, x0: torch.Tensor, t: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
    """Draw ``x_t ~ q(x_t | x_0)`` as ``alpha_t x_0 + sigma_t noise``.

    Args:
        x0, noise: ``(batch, ...)``; t: ``(batch,)``.
    Returns:
        ``(batch, ...)``.
    """
    ### BEGIN SOLUTION ddpm.1
    return expand(schedule.alpha(t), x0) * x0 + expand(schedule.sigma(t), x0) * noise
    ### END SOLUTION
    #: # TODO(ddpm.1): x_t = alpha_t x_0 + sigma_t eps, with alpha_t = sqrt(alpha_bar_t).
    #: raise NotImplementedError("ddpm.1")


def posterior_coefficients(log_alpha_bar_t: torch.Tensor, log_alpha_bar_s: torch.Tensor):
    """Coefficients of ``q(x_s | x_t, x_0)`` for ``s < t``: ``(c_x0, c_xt, variance)``.

    Written with ``expm1`` so that neither ``beta_{t|s}`` nor ``1 - alpha_bar``
    loses digits when they are small. ``s`` may be the data (``log alpha_bar_s
    = 0``), where ``c_x0 = 1``, ``c_xt = 0`` and the variance is 0.
    """
    sigma2_t = -torch.expm1(log_alpha_bar_t)
    sigma2_s = -torch.expm1(log_alpha_bar_s)
    beta_ts = -torch.expm1(log_alpha_bar_t - log_alpha_bar_s)      # 1 - alpha_bar_{t|s}
    ### BEGIN SOLUTION ddpm.2
    c_x0 = torch.exp(0.5 * log_alpha_bar_s) * beta_ts / sigma2_t
    c_xt = torch.exp(0.5 * (log_alpha_bar_t - log_alpha_bar_s)) * sigma2_s / sigma2_t
    variance = sigma2_s / sigma2_t * beta_ts
    ### END SOLUTION
    #: # TODO(ddpm.2): c_x0, c_xt and the variance of q(x_s | x_t, x_0) (Ho et al. Eq. 7).
    #: raise NotImplementedError("ddpm.2")
    return c_x0, c_xt, variance


def q_posterior(schedule, x0: torch.Tensor, x_t: torch.Tensor, t: torch.Tensor,
                s: torch.Tensor | None = None):
    """Mean and variance of ``q(x_s | x_t, x_0)``; ``s = t - 1`` by default (discrete).

    Args:
        x0, x_t: ``(batch, ...)``; t, s: ``(batch,)`` with ``s < t``.
    Returns:
        mean ``(batch, ...)`` and variance ``(batch,)`` in the data's dtype.
    """
    if s is None:
        if not schedule.discrete:
            raise ValueError("s: a continuous schedule needs the earlier time s")
        s = t - 1
    c_x0, c_xt, variance = posterior_coefficients(schedule.log_alpha_bar(t),
                                                  schedule.log_alpha_bar(s))
    mean = expand(c_x0, x0) * x0 + expand(c_xt, x_t) * x_t
    return mean, variance.to(x0.dtype)


__all__ = [
    "PREDICTIONS",
    "expand",
    "q_sample",
    "posterior_coefficients",
    "q_posterior",
    "to_x0_eps",
    "from_x0_eps",
    "convert",
]
