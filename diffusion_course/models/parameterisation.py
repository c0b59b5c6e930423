"""What a denoising network predicts: eps, x0, v or the score, and the conversions between them.

Every Gaussian noising process of the course, discrete or continuous, variance
preserving or exploding, writes a noised point as

    x_t = alpha_t x_0 + sigma_t eps,        eps ~ N(0, I),

so a network that sees ``x_t`` may output any of four equivalent quantities:

* ``eps``: the noise (Ho et al. 2020);
* ``x0``: the clean point, by Tweedie's formula ``E[x_0 | x_t]``;
* ``v = alpha eps - sigma x0`` (Salimans & Ho 2022);
* ``score = grad log p_t(x_t) = -eps / sigma`` (Vincent 2011; Song et al. 2021):
  for the conditional ``p(x_t | x_0)`` exactly, and for the marginal when
  ``eps`` is the minimum-error prediction ``E[eps | x_t]``.

Both the diffusion package (``models/diffusion``) and the score package
(``models/score``) convert through this one file. ``alpha`` and ``sigma`` may
be anything positive: ``alpha^2 + sigma^2 = 1`` (variance preserving) is not
assumed, so the variance-exploding SDE (``alpha = 1``) converts here too.
"""

from __future__ import annotations

import torch

__all__ = ["PREDICTIONS", "expand", "check_prediction", "to_x0_eps", "from_x0_eps", "convert",
           "to_score", "score_to_eps", "eps_to_score", "NonFiniteModelError", "check_output",
           "NonFiniteStateError", "check_state"]

PREDICTIONS = ("eps", "x0", "v", "score")

# ---------------------------------------------------------------------------
# Helpers


def expand(coef, x: torch.Tensor) -> torch.Tensor:
    """Reshape a per-example ``(batch,)`` (or scalar) coefficient to broadcast over ``x``."""
    if not isinstance(coef, torch.Tensor):
        # A Python float: build it in x's dtype (as_tensor would round it to float32 first).
        return torch.tensor(coef, dtype=x.dtype, device=x.device)
    coef = coef.to(x.device)
    if coef.dim() == 0:
        return coef.to(x.dtype)
    return coef.to(x.dtype).reshape(coef.shape + (1,) * (x.dim() - coef.dim()))


def check_prediction(prediction: str) -> None:
    """Raise ``ValueError`` naming ``prediction`` unless it is one of ``PREDICTIONS``."""
    if prediction not in PREDICTIONS:
        raise ValueError(f"prediction: must be one of {PREDICTIONS}, got {prediction!r}")


# ---------------------------------------------------------------------------
# Conversions


def eps_to_score(eps: torch.Tensor, sigma) -> torch.Tensor:
    """``score = -eps / sigma``; eps ``(batch, ...)``, sigma ``(batch,)`` or a scalar."""
    return -eps / expand(sigma, eps)


def score_to_eps(score: torch.Tensor, sigma) -> torch.Tensor:
    """``eps = -sigma score``; score ``(batch, ...)``, sigma ``(batch,)`` or a scalar."""
    return -expand(sigma, score) * score


def to_x0_eps(output: torch.Tensor, x_t: torch.Tensor, alpha, sigma, prediction: str = "eps"):
    """Turn a model output into ``(x0_hat, eps_hat)``.

    ``eps``: ``x0 = (x_t - sigma eps) / alpha``; ``x0``: ``eps = (x_t - alpha x0) / sigma``;
    ``v``: ``x0 = (alpha x_t - sigma v) / r``, ``eps = (sigma x_t + alpha v) / r`` with
    ``r = alpha^2 + sigma^2`` (1 on a variance-preserving schedule);
    ``score``: ``eps = -sigma score``.

    Args:
        output, x_t: ``(batch, ...)``; alpha, sigma: ``(batch,)`` or scalars.
    """
    check_prediction(prediction)
    a, s = expand(alpha, x_t), expand(sigma, x_t)
    if prediction == "eps":
        return (x_t - s * output) / a, output
    if prediction == "x0":
        return output, (x_t - a * output) / s
    if prediction == "v":
        r = a * a + s * s
        return (a * x_t - s * output) / r, (s * x_t + a * output) / r
    eps = -s * output
    return (x_t - s * eps) / a, eps


def from_x0_eps(x0: torch.Tensor, eps: torch.Tensor, alpha, sigma, prediction: str = "eps"):
    """The model output in ``prediction``'s parameterisation, given ``x0`` and ``eps``.

    Args:
        x0, eps: ``(batch, ...)``; alpha, sigma: ``(batch,)`` or scalars.
    """
    check_prediction(prediction)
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


def to_score(output: torch.Tensor, x_t: torch.Tensor, alpha, sigma, prediction: str = "eps"):
    """The score ``-eps / sigma`` from a model output; ``(batch, ...)``.

    A ``score`` output is returned as it is (no round trip through ``eps``).
    """
    check_prediction(prediction)
    if prediction == "score":
        return output
    return eps_to_score(to_x0_eps(output, x_t, alpha, sigma, prediction)[1], sigma)


# ---------------------------------------------------------------------------
# Guarding a sampler against a broken model

# Beyond this a float32 output is one multiplication away from inf.
_HUGE = 1e38


class NonFiniteModelError(FloatingPointError):
    """A model returned NaN, inf or a value of magnitude >= 1e38 inside a sampler."""


class NonFiniteStateError(FloatingPointError):
    """A sampler's own state became NaN or inf (its arithmetic overflowed the dtype)."""


def check_state(x: torch.Tensor, step: int, t) -> torch.Tensor:
    """Return ``x`` unchanged, or raise ``NonFiniteStateError`` naming ``step``, ``t`` and the dtype.

    A sampler calls this on its state before each model evaluation: when the
    state itself overflowed (``x / alpha`` near ``alpha = 0`` in float32, a float16
    trajectory past 65504), the error says so rather than blaming the model's
    output on the garbage it was given.
    """
    if not bool(torch.isfinite(x).all()):
        tval = t.reshape(-1)[0].item() if isinstance(t, torch.Tensor) else float(t)
        bad = int((~torch.isfinite(x)).sum())
        raise NonFiniteStateError(
            f"x: the sampler's state is non-finite before the model call at step {step}, "
            f"t = {tval:.6g} ({bad} of {x.numel()} entries, {x.dtype}): its arithmetic "
            f"overflowed this dtype; run in float64 (float32 for float16), or pick a sampler "
            f"that does not divide by alpha on this schedule")
    return x


def check_output(output: torch.Tensor, step: int, t) -> torch.Tensor:
    """Return ``output`` unchanged, or raise ``NonFiniteModelError`` naming ``step`` and ``t``.

    A sampler calls this on every model evaluation, so a broken network stops
    the run at the step where it broke instead of producing NaN samples.
    """
    bad = ~torch.isfinite(output) | (output.abs() >= _HUGE)
    if bool(bad.any()):
        tval = t.reshape(-1)[0].item() if isinstance(t, torch.Tensor) else float(t)
        kind = ("NaN" if bool(torch.isnan(output).any()) else
                "inf" if bool(torch.isinf(output).any()) else "a value >= 1e38")
        raise NonFiniteModelError(f"model output: {kind} at step {step}, t = {tval:.6g} "
                                  f"({int(bad.sum())} of {output.numel()} entries)")
    return output
