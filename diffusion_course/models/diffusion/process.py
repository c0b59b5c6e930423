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
  (Salimans & Ho 2022) and the score ``-eps / sigma``, with conversions.

Coefficients are computed from ``log alpha_bar`` (float64 for discrete
schedules) and cast to the data's dtype at the end. Times ``t`` are tensors of
shape ``(batch,)`` in the schedule's own unit.
"""

from __future__ import annotations

import torch

PREDICTIONS = ("eps", "x0", "v", "score")

# ---------------------------------------------------------------------------
# Helpers


def expand(coef: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """Reshape a per-example ``(batch,)`` (or scalar) coefficient to broadcast over ``x``."""
    if not isinstance(coef, torch.Tensor):
        # A Python float: build it in x's dtype (as_tensor would round it to float32 first).
        return torch.tensor(coef, dtype=x.dtype, device=x.device)
    coef = coef.to(x.device)
    if coef.dim() == 0:
        return coef.to(x.dtype)
    return coef.to(x.dtype).reshape(coef.shape + (1,) * (x.dim() - coef.dim()))


def _check_prediction(prediction: str) -> None:
    if prediction not in PREDICTIONS:
        raise ValueError(f"prediction: must be one of {PREDICTIONS}, got {prediction!r}")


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


# ---------------------------------------------------------------------------
# Parameterisations


def to_x0_eps(output: torch.Tensor, x_t: torch.Tensor, alpha, sigma, prediction: str = "eps"):
    """Turn a model output into ``(x0_hat, eps_hat)``.

    ``eps``: ``x0 = (x_t - sigma eps) / alpha``; ``x0``: ``eps = (x_t - alpha x0) / sigma``;
    ``v``: ``x0 = alpha x_t - sigma v``, ``eps = sigma x_t + alpha v`` (uses
    ``alpha^2 + sigma^2 = 1``); ``score``: ``eps = -sigma score``.

    Args:
        output, x_t: ``(batch, ...)``; alpha, sigma: ``(batch,)`` or scalars.
    """
    _check_prediction(prediction)
    a, s = expand(alpha, x_t), expand(sigma, x_t)
    if prediction == "eps":
        return (x_t - s * output) / a, output
    if prediction == "x0":
        return output, (x_t - a * output) / s
    if prediction == "v":
        return a * x_t - s * output, s * x_t + a * output
    eps = -s * output
    return (x_t - s * eps) / a, eps


def from_x0_eps(x0: torch.Tensor, eps: torch.Tensor, alpha, sigma, prediction: str = "eps"):
    """The model output in ``prediction``'s parameterisation, given ``x0`` and ``eps``.

    Args:
        x0, eps: ``(batch, ...)``; alpha, sigma: ``(batch,)`` or scalars.
    """
    _check_prediction(prediction)
    a, s = expand(alpha, x0), expand(sigma, x0)
    if prediction == "eps":
        return eps
    if prediction == "x0":
        return x0
    if prediction == "v":
        return a * eps - s * x0
    return -eps / s


def convert(output: torch.Tensor, x_t: torch.Tensor, alpha, sigma, source: str, target: str):
    """Re-express a model output from ``source`` to ``target`` parameterisation."""
    x0, eps = to_x0_eps(output, x_t, alpha, sigma, source)
    return from_x0_eps(x0, eps, alpha, sigma, target)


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
