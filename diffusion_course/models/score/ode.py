"""The probability-flow ODE of a score SDE and its solvers (Song et al. 2021, Eq. 13).

Every SDE ``dx = f dt + g dW`` shares its marginals ``p_t`` with the ODE

    dx/dt = v(x, t) = f(x, t) - g(t)^2 score(x, t) / 2,

deterministic, so a prior draw maps to one data point and back. It can be
integrated in two sets of coordinates (``coordinates=``):

* ``"t"``: ``x`` against ``t`` as written above;
* ``"ddim"``: ``x~ = x / alpha`` against ``s = sigma / alpha``, where the ODE
  reads ``dx~/ds = eps(x, t)`` (Song et al. 2021b, Eq. 14; Karras et al. 2022):
  Euler there *is* DDIM with ``eta = 0``, Heun there is Karras et al.'s Alg. 1.

Solvers: ``pf_ode_sample(..., method="euler" | "heun")`` with the core's
``integrators.euler_step`` / ``heun_step`` on ``linspace(1, t_min, N)``, and
``method="rk45"``: Dormand–Prince 5(4) with adaptive steps from ``torchdiffeq``
(``dopri5``; ``rtol``, ``atol`` as arguments). Like the SDE samplers, the last
evaluation ends in Tweedie's denoising step at ``t_min`` and the callback sees
``step``, ``t``, ``x``, ``x0``, ``nfe``.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn

from diffusion_course.models.parameterisation import expand
from diffusion_course.samplers.integrators import euler_step, heun_step

from .sampling import ScoreFn, check_nfe, time_grid, tweedie_x0

__all__ = ["pf_velocity", "pf_ode_sample", "COORDINATES", "METHODS"]

COORDINATES = ("t", "ddim")
METHODS = ("euler", "heun", "rk45")

# ---------------------------------------------------------------------------
# Helpers


def pf_velocity(sde, x: torch.Tensor, score: torch.Tensor, t) -> torch.Tensor:
    """``v = f(x, t) - g(t)^2 score / 2``, the probability-flow velocity; ``(batch, ...)``."""
    return sde.drift(x, t) - expand(0.5 * sde.g2(t), x) * score


class _Coordinates:
    """Integration variable and state for one choice of ``coordinates``."""

    def __init__(self, sde, kind: str):
        if kind not in COORDINATES:
            raise ValueError(f"coordinates: must be one of {COORDINATES}, got {kind!r}")
        self.sde, self.kind = sde, kind

    def clock(self, t) -> float:
        if self.kind == "t":
            return float(t)
        return float(self.sde.sigma(t) / self.sde.alpha(t))

    def to_state(self, x, t):
        return x if self.kind == "t" else x / expand(self.sde.alpha(t), x)

    def to_x(self, y, t):
        return y if self.kind == "t" else y * expand(self.sde.alpha(t), y)

    def velocity(self, x, score, t):
        if self.kind == "t":
            return pf_velocity(self.sde, x, score, t)
        return -expand(self.sde.sigma(t), x) * score            # eps = -sigma score


def _fixed_step(score_fn, sde, x_T, times, coords: _Coordinates, heun_from: int, callback):
    """Euler (and Heun on intervals ``i >= heun_from``) over ``times``, then Tweedie's step."""
    n = len(times)
    x = x_T
    for i in range(n):
        t = times[i]
        score = score_fn(x, t, i)
        x0 = tweedie_x0(sde, x, score, t)
        if i + 1 == n:
            x = x0
        else:
            s = times[i + 1]
            y, v = coords.to_state(x, t), coords.velocity(x, score, t)
            dclock = coords.clock(s) - coords.clock(t)
            y_next = euler_step(y, v, dclock)
            if i >= heun_from:
                x_next = coords.to_x(y_next, s)
                v_next = coords.velocity(x_next, score_fn(x_next, s, i), s)
                y_next = heun_step(y, v, v_next, dclock)
            x = coords.to_x(y_next, s)
        if callback is not None:
            callback({"step": i, "t": float(t), "x": x, "x0": x0, "nfe": score_fn.calls})
    return x


class _ODEFunc(nn.Module):
    """``dx/dt`` for torchdiffeq, with its accepted-step callback."""

    def __init__(self, score_fn, sde, t_min, callback):
        super().__init__()
        self.score_fn, self.sde, self.callback, self.steps = score_fn, sde, callback, 0
        self.t_min = t_min

    def forward(self, t, x):
        # dopri5's first-step probe may look past the interval's end: keep it inside.
        t64 = t.double().clamp(self.t_min, 1.0)
        return pf_velocity(self.sde, x, self.score_fn(x, t64, self.steps), t64)

    def callback_accept_step(self, t0, y0, dt):
        self.steps += 1
        if self.callback is not None:
            self.callback({"step": self.steps - 1, "t": float(t0 + dt), "x": None, "x0": None,
                           "nfe": self.score_fn.calls})


def _rk45(score_fn, sde, x_T, t_min, rtol, atol, max_nfe, callback):
    from torchdiffeq import odeint

    if not (rtol > 0 and atol > 0):
        raise ValueError(f"rtol, atol: must be > 0, got {rtol}, {atol}")
    func = _ODEFunc(score_fn, sde, t_min, callback)
    # dopri5 spends 6 evaluations per step (FSAL) plus the initial one and rejections.
    options = {} if max_nfe is None else {"max_num_steps": max(1, (max_nfe - 2) // 6)}
    span = torch.tensor([1.0, t_min], dtype=x_T.dtype, device=x_T.device)
    try:
        x = odeint(func, x_T, span, rtol=rtol, atol=atol, method="dopri5", options=options)[-1]
    except AssertionError as err:
        if "max_num_steps" in str(err):
            raise ValueError(f"max_nfe: dopri5 needed more than {max_nfe} evaluations at rtol "
                             f"= {rtol}, atol = {atol}; loosen the tolerances or raise max_nfe"
                             ) from None
        raise
    t = torch.tensor(t_min, dtype=torch.float64)
    score = score_fn(x, t, func.steps)
    x0 = tweedie_x0(sde, x, score, t)
    if callback is not None:
        callback({"step": func.steps, "t": t_min, "x": x0, "x0": x0, "nfe": score_fn.calls})
    return x0


# ---------------------------------------------------------------------------
# Public


@torch.no_grad()
def pf_ode_sample(model: Callable, sde, x_T: torch.Tensor, nfe: int | None = None, *,
                  method: str = "heun", coordinates: str = "t", prediction: str = "eps",
                  t_min: float | None = None, rtol: float = 1e-5, atol: float = 1e-5,
                  callback: Callable | None = None) -> torch.Tensor:
    """Integrate the probability-flow ODE from ``t = 1`` to ``t_min``, then denoise.

    ``method="euler"``: ``nfe`` grid points, one evaluation each. ``"heun"``:
    exactly ``nfe`` evaluations — an odd ``nfe = 2N - 1`` uses ``N`` points and
    the trapezoidal correction on every interval; an even one uses
    ``N = nfe/2 + 1`` points and takes the first (noisiest) interval with Euler
    alone. ``"rk45"``: ``nfe`` is a budget (``None``: unbounded), exceeding it is a
    ``ValueError``; the evaluations used are reported to ``callback``.

    Args:
        x_T: ``(batch, ...)`` prior draws.
        coordinates: ``"t"`` or ``"ddim"`` (see the module docstring); fixed-step only.
    Returns:
        ``(batch, ...)`` samples.
    """
    if method not in METHODS:
        raise ValueError(f"method: must be one of {METHODS}, got {method!r}")
    score_fn = ScoreFn(model, sde, prediction)
    if method == "rk45":
        max_nfe = None if nfe is None else check_nfe(nfe, 8)
        t_min = sde.t_min if t_min is None else float(t_min)
        time_grid(sde, 1, t_min)                                     # validates t_min
        return _rk45(score_fn, sde, x_T, t_min, rtol, atol, max_nfe, callback)
    nfe = check_nfe(nfe)
    coords = _Coordinates(sde, coordinates)
    if method == "euler":
        return _fixed_step(score_fn, sde, x_T, time_grid(sde, nfe, t_min), coords, nfe, callback)
    num = (nfe + 1) // 2 if nfe % 2 else nfe // 2 + 1
    heun_from = 0 if nfe % 2 else 1
    return _fixed_step(score_fn, sde, x_T, time_grid(sde, num, t_min), coords, heun_from, callback)
