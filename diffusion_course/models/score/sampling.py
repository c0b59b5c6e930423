"""Reverse-time samplers of a score SDE: short plain functions of a callable ``model(x_t, t)``.

The reverse of ``dx = f dt + g dW`` is ``dx = [f - g^2 grad log p_t] dt + g dW``
run from ``t = 1`` to ``0`` (Anderson 1982; Song et al. 2021, Eq. 6). Every
sampler here takes the SDE (``sde.py``), the model's ``prediction``
(``"eps"`` by default, or ``"x0"``, ``"v"``, ``"score"``; converted through
``models.parameterisation``), the number of model evaluations ``nfe``, a
``generator`` and a ``callback(dict)`` called after every step with ``step``,
``t``, ``x``, ``x0`` (Tweedie's denoised estimate) and ``nfe`` (evaluations so
far). Each walks ``nfe`` grid times from ``t = 1`` to ``t_min`` and ends with
the denoising step ``x_0 = (x + sigma^2 score) / alpha`` at ``t_min``, Tweedie's
formula (Song & Ermon 2020's final step; DDPM's last step is the same), so one
evaluation is the x_0 prediction from the prior.

* ``reverse_sde_sample``: Euler–Maruyama on the reverse SDE, with the core's
  ``integrators.euler_maruyama_step`` and drift ``g^2 score - f`` in reversed time.
* ``reverse_diffusion_sample``: the reverse of the SDE's own discretisation
  (Song et al. Eq. 46): ``x_s = x - f_i + G_i^2 score + G_i z``.
* ``ancestral_sample``: DDPM's ancestral sampler on the VP SDE's table, SMLD's
  posterior step on the VE SDE (Eq. 47).
* ``pc_sample``: predictor–corrector (Alg. 1): ``corrector_steps`` Langevin
  steps at each time (``langevin_corrector``: ``rules.langevin_update`` with
  its step from ``snr`` by ``rules.snr_step_size``), then one predictor step. One time costs
  ``1 + corrector_steps`` evaluations; ``nfe`` must be a multiple of that.

Times reach the model as ``(batch,)`` tensors in ``x``'s dtype; SDE coefficients
are float64 scalars cast where they meet ``x``.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from diffusion_course.models.parameterisation import (check_output, check_prediction, check_state,
                                                      expand, to_score)
from diffusion_course.samplers.integrators import euler_maruyama_step
from diffusion_course.samplers.rules import langevin_update, snr_step_size

__all__ = ["ScoreFn", "check_nfe", "time_grid", "tweedie_x0", "langevin_corrector",
           "reverse_sde_sample", "reverse_diffusion_sample", "ancestral_sample", "pc_sample", "PREDICTORS"]

# ---------------------------------------------------------------------------
# Helpers


def check_nfe(nfe, minimum: int = 1) -> int:
    """``nfe`` as an int, or ``ValueError`` naming it when it is not an integer >= ``minimum``."""
    if isinstance(nfe, bool) or not isinstance(nfe, (int, float)) or int(nfe) != nfe or nfe < minimum:
        raise ValueError(f"nfe: must be an integer >= {minimum}, got {nfe!r}")
    return int(nfe)


def time_grid(sde, n: int, t_min: float | None = None) -> torch.Tensor:
    """``(n,)`` float64 times ``linspace(1, t_min, n)`` (``[1]`` for ``n = 1``)."""
    t_min = sde.t_min if t_min is None else float(t_min)
    if not 0.0 < t_min < 1.0:
        raise ValueError(f"t_min: must lie in (0, 1), got {t_min}")
    return torch.linspace(1.0, t_min, n, dtype=torch.float64)


class ScoreFn:
    """``score(x, t, step) -> (batch, ...)``: a ``model(x_t, t)`` seen as a score, counted.

    Args:
        model: ``model(x_t (batch, ...), t (batch,)) -> (batch, ...)``.
        sde: the SDE whose ``alpha(t)``, ``sigma(t)`` convert the output.
        prediction: what ``model`` returns (``models.parameterisation.PREDICTIONS``).
    Every output is checked (``check_output``): NaN, inf or >= 1e38 raises an error
    naming the step and ``t``; a non-finite input (the sampler's own overflow) raises
    ``NonFiniteStateError`` first (``check_state``).
    """

    def __init__(self, model: Callable, sde, prediction: str = "eps"):
        check_prediction(prediction)
        self.model, self.sde, self.prediction = model, sde, prediction
        self.calls = 0

    def __call__(self, x: torch.Tensor, t, step: int) -> torch.Tensor:
        t64 = torch.as_tensor(t, dtype=torch.float64)
        tb = torch.full((x.shape[0],), float(t64), dtype=x.dtype, device=x.device)
        out = check_output(self.model(check_state(x, step, t64), tb), step, t64)
        self.calls += 1
        score = to_score(out, x, self.sde.alpha(t64), self.sde.sigma(t64), self.prediction)
        return check_output(score, step, t64)


def tweedie_x0(sde, x: torch.Tensor, score: torch.Tensor, t) -> torch.Tensor:
    """``E[x_0 | x_t] = (x + sigma_t^2 score) / alpha_t`` (Tweedie's formula); ``(batch, ...)``."""
    t64 = torch.as_tensor(t, dtype=torch.float64)
    return (x + expand(sde.sigma2(t64), x) * score) / expand(sde.alpha(t64), x)


def _randn_like(x: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
    device = generator.device if generator is not None else x.device
    return torch.randn(x.shape, generator=generator, device=device, dtype=x.dtype).to(x.device)


# ---------------------------------------------------------------------------
# Predictors: (sde, x, score, t, s, noise) -> x at s < t; s = None is the data


def _euler_maruyama(sde, x, score, t, s, noise):
    if s is None:
        return tweedie_x0(sde, x, score, t)
    # Reversed time tau = 1 - t runs forward: dx = (g^2 score - f) dtau + g dW.
    drift = expand(sde.g2(t), x) * score - sde.drift(x, t)
    return euler_maruyama_step(x, drift, expand(sde.diffusion(t), x), float(t - s), noise)


def _reverse_diffusion(sde, x, score, t, s, noise):
    if s is None:
        return tweedie_x0(sde, x, score, t)
    f, G = sde.discretize(x, t, s)
    G = expand(G, x)
    return x - f + G * G * score + G * noise


def _ancestral(sde, x, score, t, s, noise):
    return sde.ancestral_step(x, score, t, s, noise)


PREDICTORS = {"euler_maruyama": _euler_maruyama, "reverse_diffusion": _reverse_diffusion,
              "ancestral": _ancestral}


def langevin_corrector(x: torch.Tensor, score: torch.Tensor, noise: torch.Tensor, snr: float,
                       alpha: float = 1.0) -> torch.Tensor:
    """One Langevin corrector step at a fixed time (Song et al. 2021, Alg. 4-5), ``(batch, ...)``.

    ``x + h score + sqrt(2h) z`` with ``h = 2 alpha (snr ||z|| / ||score||)^2``: the core's
    ``rules.snr_step_size`` and ``rules.langevin_update``. ``x``, ``score``, ``noise``
    share one shape; ``alpha`` is the SDE's ``corrector_alpha`` at this time.
    """
    ### BEGIN SOLUTION score.3
    h = snr_step_size(score, noise, snr, alpha)
    return langevin_update(x, score, h, noise)
    ### END SOLUTION
    #: # TODO(score.3): the step size from the signal-to-noise ratio, then one Langevin step (core rules).
    #: raise NotImplementedError("score.3")


def _walk(score_fn: ScoreFn, sde, x, times, predictor, corrector_steps: int, snr: float,
          generator, callback):
    """The predictor–corrector loop over ``times``; ``corrector_steps = 0`` is the predictor alone."""
    n = len(times)
    for i in range(n):
        t = times[i]
        s = times[i + 1] if i + 1 < n else None
        for _ in range(corrector_steps):
            score = score_fn(x, t, i)
            noise = _randn_like(x, generator)
            x = langevin_corrector(x, score, noise, snr, float(sde.corrector_alpha(t, s)))
        score = score_fn(x, t, i)
        x0 = tweedie_x0(sde, x, score, t)
        noise = _randn_like(x, generator) if s is not None else None
        x = predictor(sde, x, score, t, s, noise)
        if callback is not None:
            callback({"step": i, "t": float(t), "x": x, "x0": x0, "nfe": score_fn.calls})
    return x


# ---------------------------------------------------------------------------
# Public samplers


@torch.no_grad()
def reverse_sde_sample(model: Callable, sde, x_T: torch.Tensor, nfe: int, *,
                       prediction: str = "eps", t_min: float | None = None,
                       generator: torch.Generator | None = None,
                       callback: Callable | None = None) -> torch.Tensor:
    """Euler–Maruyama on the reverse SDE (Song et al. 2021, Eq. 6), ``nfe`` evaluations.

    Args:
        x_T: ``(batch, ...)`` prior draws (``sde.prior_sample``).
    Returns:
        ``(batch, ...)`` samples.
    """
    times = time_grid(sde, check_nfe(nfe), t_min)
    return _walk(ScoreFn(model, sde, prediction), sde, x_T, times, _euler_maruyama, 0, 0.0,
                 generator, callback)


@torch.no_grad()
def reverse_diffusion_sample(model: Callable, sde, x_T: torch.Tensor, nfe: int, *,
                             prediction: str = "eps", t_min: float | None = None,
                             generator: torch.Generator | None = None,
                             callback: Callable | None = None) -> torch.Tensor:
    """The reverse-diffusion predictor (Song et al. 2021, Eq. 46) alone, ``nfe`` evaluations.

    Args:
        x_T: ``(batch, ...)``.
    Returns:
        ``(batch, ...)``.
    """
    times = time_grid(sde, check_nfe(nfe), t_min)
    return _walk(ScoreFn(model, sde, prediction), sde, x_T, times, _reverse_diffusion, 0, 0.0,
                 generator, callback)


@torch.no_grad()
def ancestral_sample(model: Callable, sde, x_T: torch.Tensor, nfe: int, *,
                     prediction: str = "eps", generator: torch.Generator | None = None,
                     callback: Callable | None = None) -> torch.Tensor:
    """Ancestral sampling (Song et al. 2021, Eq. 47), ``nfe`` evaluations.

    On the VP SDE this is DDPM's sampler with variance ``beta`` on the SDE's
    ``N``-step table (``sde.ancestral_times``: the trailing grid of table steps
    ``k`` at ``t = (k + 1) / N``); on the VE SDE, SMLD's posterior step on
    ``linspace(1, t_min, nfe)``. The sub-VP SDE has none (``ValueError``).

    Args:
        x_T: ``(batch, ...)``.
    Returns:
        ``(batch, ...)``.
    """
    nfe = check_nfe(nfe)
    times = sde.ancestral_times(nfe)
    sde.ancestral_step(x_T[:1], x_T[:1], times[0], None, None)   # names an unsupported SDE first
    return _walk(ScoreFn(model, sde, prediction), sde, x_T, times, _ancestral, 0, 0.0,
                 generator, callback)


@torch.no_grad()
def pc_sample(model: Callable, sde, x_T: torch.Tensor, nfe: int, *,
              predictor: str = "reverse_diffusion", corrector_steps: int = 1, snr: float = 0.16,
              prediction: str = "eps", t_min: float | None = None,
              generator: torch.Generator | None = None,
              callback: Callable | None = None) -> torch.Tensor:
    """Predictor–corrector sampling (Song et al. 2021, Alg. 1, 4, 5), exactly ``nfe`` evaluations.

    At each of ``nfe / (1 + corrector_steps)`` times: ``corrector_steps``
    Langevin steps ``x + h score + sqrt(2h) z`` with ``h = 2 alpha (snr ||z|| /
    ||score||)^2``, then one ``predictor`` step (``"reverse_diffusion"``,
    ``"euler_maruyama"`` or ``"ancestral"``, the latter on the grid of ``linspace``).
    The paper's defaults are ``snr = 0.16`` (VE, CIFAR-10) and 0.01 (VP).

    Args:
        x_T: ``(batch, ...)``.
    Returns:
        ``(batch, ...)``.
    """
    if predictor not in PREDICTORS:
        raise ValueError(f"predictor: must be one of {sorted(PREDICTORS)}, got {predictor!r}")
    if isinstance(corrector_steps, bool) or int(corrector_steps) != corrector_steps or corrector_steps < 0:
        raise ValueError(f"corrector_steps: must be an integer >= 0, got {corrector_steps!r}")
    if not snr >= 0:
        raise ValueError(f"snr: must be >= 0, got {snr}")
    per = 1 + int(corrector_steps)
    nfe = check_nfe(nfe, per)
    if nfe % per:
        raise ValueError(f"nfe: must be a multiple of 1 + corrector_steps = {per}, got {nfe}")
    times = time_grid(sde, nfe // per, t_min)
    return _walk(ScoreFn(model, sde, prediction), sde, x_T, times, PREDICTORS[predictor],
                 int(corrector_steps), float(snr), generator, callback)
