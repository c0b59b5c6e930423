"""Diffusion samplers: short plain functions of a callable ``model(x_t, t)`` and a schedule.

Every sampler here takes the number of model evaluations ``nfe``, a
``spacing`` for its time grid (``grids.py``), the model's ``prediction``
(``"eps"``, ``"x0"``, ``"v"`` or ``"score"``), an explicit ``clip_x0=(lo, hi)``
option (``None``, the default, never clips) and an optional ``callback(dict)``
called after every step with ``step``, ``t``, ``x``, ``x0`` and ``nfe``.

Each walks a grid ``t_0 > ... > t_{N-1}`` and then the data (``sigma = 0``): its
last step returns the model's x_0 prediction at ``t_{N-1}`` (Ho et al. 2020
display ``mu_theta(x_1, 1)`` without noise, the same thing). Step coefficients
are computed in float64 from ``log alpha_bar`` and cast to ``x``'s dtype.

* ``ddpm_sample``: ancestral sampling of ``p(x_s | x_t) = N(mu, var)``, with
  ``var`` the posterior variance ``beta~`` or ``beta`` (Ho et al. 2020, Sec. 3.2);
  fewer steps than ``T`` use the respaced ``beta_{t|s} = 1 - alpha_bar_t/alpha_bar_s``.
* ``ddim_sample``: Song et al. (2021) Eq. 12; ``eta = 1`` is ``ddpm_sample`` with
  the posterior variance, ``eta = 0`` the deterministic DDIM.
* ``heun_sample``: the probability-flow ODE ``dx~/ds = (x~ - D(x~))/s`` in
  ``x~ = x/alpha``, ``s = sigma/alpha`` with Heun's second-order method
  (Karras et al. 2022, Alg. 1).
* ``dpmpp_2m_sample``: DPM-Solver++(2M) (Lu et al. 2022, Alg. 2), an
  exponential integrator in ``lambda = log(alpha/sigma)`` that reuses the
  previous x_0 prediction for second order at one evaluation per step.
* ``dpmpp_3m_sample``: the third-order multistep member of the same family,
  the x_0 prediction's quadratic interpolant through the last three points.
* ``unipc_sample``: a UniPC-type predictor–corrector (Zhao et al. 2023): the 2M
  predictor, then a corrector through the new point's x_0 prediction, whose
  evaluation the next step reuses (one evaluation per step).

A model output that is NaN, inf or of magnitude >= 1e38 raises
``NonFiniteModelError`` naming the step and ``t``; a state that overflowed its
dtype before a model call raises ``NonFiniteStateError`` (both in
``models.parameterisation``, both ``FloatingPointError``).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch

from diffusion_course.models.parameterisation import check_output, check_state

from .grids import time_grid
from .process import posterior_coefficients, to_x0_eps

# ---------------------------------------------------------------------------
# Helpers


class _Grid:
    """Times ``t_0..t_{N-1}`` plus the data, with float64 coefficient lists of length ``N+1``."""

    def __init__(self, schedule, num: int, spacing: str):
        self.times = time_grid(schedule, num, spacing)
        with torch.no_grad():
            lab = schedule.log_alpha_bar(self.times).double().cpu()
        lab = torch.cat([lab, torch.zeros(1, dtype=torch.float64)])       # the data: alpha_bar = 1
        self.log_alpha_bar = lab
        self.alpha = torch.exp(0.5 * lab).tolist()
        self.sigma = torch.sqrt(-torch.expm1(lab)).tolist()
        # DPM-Solver's lambda = log(alpha / sigma), half the log-SNR; +inf at the data.
        self.lam = (0.5 * (lab - torch.log(-torch.expm1(lab)))).tolist()
        self.n = len(self.times)

    def t(self, i: int, x: torch.Tensor) -> torch.Tensor:
        """The ``i``-th time as a ``(batch,)`` tensor on ``x``'s device."""
        return self.times[i].expand(x.shape[0]).to(x.device)


def _check_clip(clip_x0):
    if clip_x0 is None:
        return None
    lo, hi = (float(v) for v in clip_x0)
    if not lo < hi:
        raise ValueError(f"clip_x0: need lo < hi, got {clip_x0}")
    return lo, hi


def _denoiser(model, grid: _Grid, prediction: str, clip):
    """``(x, i) -> (x0_hat, eps_hat)`` at grid point ``i``, clipping x0 only when asked."""

    def denoise(x: torch.Tensor, i: int):
        alpha, sigma = grid.alpha[i], grid.sigma[i]
        t = grid.t(i, x)
        # A state that overflowed, or a model returning NaN, inf or >= 1e38, stops here,
        # naming the step and t.
        x0, eps = to_x0_eps(check_output(model(check_state(x, i, t), t), i, t), x, alpha, sigma,
                            prediction)
        if not bool(torch.isfinite(x0).all()):
            # eps -> x0 divides by alpha: on a schedule that reaches alpha ~ 0 (a linear
            # schedule to beta = 0.999 has alpha(T-1) ~ 1e-216) this overflows.
            raise FloatingPointError(
                f"x0: converting the {prediction!r} output overflowed at step {i}, t = "
                f"{grid.times[i].item():g}, where alpha = {alpha:.3g} ({x.dtype}); use "
                f"prediction 'v' or 'x0', clip_x0, or a schedule whose alpha stays above 1e-30")
        if clip is not None:
            x0 = x0.clamp(*clip)
            eps = (x - alpha * x0) / sigma          # keep (x0, eps) consistent with x
        return x0, eps

    return denoise


def _set_up(model, schedule, num: int, spacing: str, prediction: str, clip_x0):
    """Every sampler's start: the ``num``-point grid and its denoiser (``clip_x0`` checked)."""
    grid = _Grid(schedule, num, spacing)
    return grid, _denoiser(model, grid, prediction, _check_clip(clip_x0))


def _randn_like(x: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
    device = generator.device if generator is not None else x.device
    return torch.randn(x.shape, generator=generator, device=device, dtype=x.dtype).to(x.device)


def _nfe(nfe, schedule) -> int:
    if nfe is None:
        if not schedule.discrete:
            raise ValueError("nfe: a continuous schedule needs the number of model evaluations")
        return schedule.T
    if int(nfe) != nfe or nfe < 1:
        raise ValueError(f"nfe: must be a positive integer, got {nfe}")
    return int(nfe)


def _report(callback, step, grid, i, x, x0, nfe):
    if callback is not None:
        callback({"step": step, "t": grid.times[i], "x": x, "x0": x0, "nfe": nfe})


# ---------------------------------------------------------------------------
# One step, as pure functions of their noise


def ddpm_step(x_t: torch.Tensor, x0: torch.Tensor, log_alpha_bar_t, log_alpha_bar_s,
              noise: torch.Tensor | None = None, variance: str = "posterior") -> torch.Tensor:
    """``x_s = mu~(x0, x_t) + sqrt(var) noise`` from ``t`` to an earlier ``s`` (Ho et al. Eq. 6-7).

    Args:
        x_t, x0, noise: ``(batch, ...)``; ``noise=None`` gives the mean.
        log_alpha_bar_t, log_alpha_bar_s: float64 scalars (``0`` for the data).
        variance: ``"posterior"`` (``beta~_{t|s}``) or ``"beta"`` (``beta_{t|s}``).
    """
    if variance not in ("posterior", "beta"):
        raise ValueError(f"variance: must be 'posterior' or 'beta', got {variance!r}")
    lab_t = torch.as_tensor(log_alpha_bar_t, dtype=torch.float64)
    lab_s = torch.as_tensor(log_alpha_bar_s, dtype=torch.float64)
    c_x0, c_xt, var = posterior_coefficients(lab_t, lab_s)
    ### BEGIN SOLUTION ddpm.3
    x = float(c_x0) * x0 + float(c_xt) * x_t
    if noise is not None:
        if variance == "beta":
            var = -torch.expm1(lab_t - lab_s)
        x = x + math.sqrt(float(var)) * noise
    return x
    ### END SOLUTION
    #: # TODO(ddpm.3): the posterior mean, plus sqrt(variance) times the noise when noise is given.
    #: raise NotImplementedError("ddpm.3")


def ddim_step(x0: torch.Tensor, eps: torch.Tensor, log_alpha_bar_t, log_alpha_bar_s,
              eta: float = 0.0, noise: torch.Tensor | None = None) -> torch.Tensor:
    """``x_s = alpha_s x0 + sqrt(sigma_s^2 - c^2) eps + c noise``, ``c = eta sqrt(var~)`` (Song et al. Eq. 12).

    Args:
        x0, eps, noise: ``(batch, ...)``; ``noise`` is needed when ``eta > 0``.
        log_alpha_bar_t, log_alpha_bar_s: float64 scalars (``0`` for the data).
    """
    lab_t = torch.as_tensor(log_alpha_bar_t, dtype=torch.float64)
    lab_s = torch.as_tensor(log_alpha_bar_s, dtype=torch.float64)
    _, _, var = posterior_coefficients(lab_t, lab_s)
    c2 = eta ** 2 * float(var)
    alpha_s, sigma2_s = math.exp(0.5 * float(lab_s)), -math.expm1(float(lab_s))
    x = alpha_s * x0 + math.sqrt(max(sigma2_s - c2, 0.0)) * eps
    if c2 > 0:
        if noise is None:
            raise ValueError("noise: ddim_step with eta > 0 needs noise")
        x = x + math.sqrt(c2) * noise
    return x


# ---------------------------------------------------------------------------
# Ancestral and DDIM


@torch.no_grad()
def ddim_sample(model: Callable, schedule, x_T: torch.Tensor, nfe: int | None = None, *,
                eta: float = 0.0, spacing: str = "trailing", prediction: str = "eps",
                clip_x0=None, generator: torch.Generator | None = None,
                callback: Callable | None = None) -> torch.Tensor:
    """DDIM (Song et al. 2021, Eq. 12) from ``x_T`` in ``nfe`` model evaluations.

    ``x_s = alpha_s x0 + sqrt(sigma_s^2 - c^2) eps + c z`` with
    ``c = eta * sqrt(var~)``, ``var~`` the posterior variance of ``q(x_s|x_t,x_0)``.

    Args:
        x_T: ``(batch, ...)`` noise, usually ``N(0, I)``.
        eta: in ``[0, 1]``; 0 is deterministic.
    Returns:
        ``(batch, ...)`` samples in data space.
    """
    if not 0.0 <= eta <= 1.0:
        raise ValueError(f"eta: must lie in [0, 1], got {eta}")
    grid, denoise = _set_up(model, schedule, _nfe(nfe, schedule), spacing, prediction, clip_x0)
    x = x_T
    for i in range(grid.n):
        x0, eps = denoise(x, i)
        noise = _randn_like(x, generator) if eta > 0 and i + 1 < grid.n else None
        x = ddim_step(x0, eps, grid.log_alpha_bar[i], grid.log_alpha_bar[i + 1], eta, noise)
        _report(callback, i, grid, i, x, x0, i + 1)
    return x


@torch.no_grad()
def ddpm_sample(model: Callable, schedule, x_T: torch.Tensor, nfe: int | None = None, *,
                variance: str = "posterior", spacing: str = "trailing",
                prediction: str = "eps", clip_x0=None,
                generator: torch.Generator | None = None,
                callback: Callable | None = None) -> torch.Tensor:
    """Ancestral sampling ``x_s ~ N(mu~(x0_hat, x_t), var)`` (Ho et al. 2020, Alg. 2).

    ``nfe`` defaults to every step of a discrete schedule (``T``).

    Args:
        x_T: ``(batch, ...)`` noise.
        variance: ``"posterior"`` (``var = beta~_{t|s}``, the lower bound of Ho et
            al.) or ``"beta"`` (``var = beta_{t|s}``, the upper one). The last step
            to the data adds no noise with either.
    Returns:
        ``(batch, ...)``.
    """
    if variance not in ("posterior", "beta"):
        raise ValueError(f"variance: must be 'posterior' or 'beta', got {variance!r}")
    grid, denoise = _set_up(model, schedule, _nfe(nfe, schedule), spacing, prediction, clip_x0)
    x = x_T
    for i in range(grid.n):
        x0, _ = denoise(x, i)
        noise = _randn_like(x, generator) if i + 1 < grid.n else None
        x = ddpm_step(x, x0, grid.log_alpha_bar[i], grid.log_alpha_bar[i + 1], noise, variance)
        _report(callback, i, grid, i, x, x0, i + 1)
    return x


# ---------------------------------------------------------------------------
# Probability-flow ODE: Heun and DPM-Solver++(2M)


@torch.no_grad()
def heun_sample(model: Callable, schedule, x_T: torch.Tensor, nfe: int, *,
                spacing: str = "trailing", prediction: str = "eps", clip_x0=None,
                callback: Callable | None = None) -> torch.Tensor:
    """Heun's method on the probability-flow ODE, exactly ``nfe`` evaluations.

    In ``x~ = x / alpha`` and ``s = sigma / alpha`` the ODE is ``dx~/ds = (x~ - D)/s``
    with ``D`` the x_0 prediction (Karras et al. 2022, Eq. 4 with ``s(t) = alpha``).
    Each interval costs two evaluations (Euler, then the trapezoidal
    correction) except the last, to the data, which is the x_0 prediction; an
    odd ``nfe = 2N - 1`` uses ``N`` grid points, an even ``nfe`` uses
    ``N = nfe/2 + 1`` and takes the first (noisiest, nearly linear) interval with
    Euler alone. The default spacing is ``"trailing"``: Karras et al.'s ``rho = 7``
    (``spacing="karras"``) crowds the grid near ``sigma_min``, where a trapezoidal
    correction across one huge interval overshoots badly below ~20 evaluations.
    For float16/bfloat16 inputs the state ``x~`` is held in float32 (it exceeds
    float16's range on the cosine schedule); the model sees ``x`` in the input's dtype.

    Args:
        x_T: ``(batch, ...)``.
    Returns:
        ``(batch, ...)``.
    """
    nfe = _nfe(nfe, schedule)
    num = (nfe + 1) // 2 if nfe % 2 else nfe // 2 + 1
    grid, denoise = _set_up(model, schedule, num, spacing, prediction, clip_x0)
    s = [sig / a for sig, a in zip(grid.sigma, grid.alpha)]
    # x~ = x / alpha reaches |x| / alpha(T-1) (~2e4 |x| on the cosine schedule): past
    # float16's 65504. Half-precision inputs therefore keep x~ in float32; the model
    # still sees x = alpha x~ in the input's dtype, and the result is cast back.
    work = torch.promote_types(x_T.dtype, torch.float32) if x_T.is_floating_point() else x_T.dtype
    xt = x_T.to(work) / grid.alpha[0]                             # x~ at point 0
    if not bool(torch.isfinite(xt).all()):
        raise FloatingPointError(
            f"x_T: Heun works in x / alpha, which overflows at t = {grid.times[0].item():g} "
            f"(alpha = {grid.alpha[0]:.3g}, {work}); use dpmpp_2m or ddim on this schedule")
    used = 0
    for i in range(grid.n):
        x0, _ = denoise((grid.alpha[i] * xt).to(x_T.dtype), i)
        x0 = x0.to(work)
        used += 1
        if i + 1 == grid.n:                                       # to the data: x~ = D
            xt = x0
        else:
            d = (xt - x0) / s[i]
            x_next = xt + (s[i + 1] - s[i]) * d
            if not (nfe % 2 == 0 and i == 0):                      # trapezoidal correction
                x0_next, _ = denoise((grid.alpha[i + 1] * x_next).to(x_T.dtype), i + 1)
                x0_next = x0_next.to(work)
                used += 1
                d_next = (x_next - x0_next) / s[i + 1]
                x_next = xt + (s[i + 1] - s[i]) * 0.5 * (d + d_next)
            xt = x_next
        _report(callback, i, grid, i, xt * grid.alpha[i + 1], x0, used)
    return xt.to(x_T.dtype)


@torch.no_grad()
def dpmpp_2m_sample(model: Callable, schedule, x_T: torch.Tensor, nfe: int, *,
                    spacing: str = "log_snr", prediction: str = "eps", clip_x0=None,
                    callback: Callable | None = None) -> torch.Tensor:
    """DPM-Solver++(2M): multistep exponential integrator in log-SNR, ``nfe`` evaluations.

    With ``h = lambda_s - lambda_t`` (Lu et al. 2022, Alg. 2):
    ``x_s = (sigma_s/sigma_t) x_t - alpha_s expm1(-h) D``, where ``D`` is the x_0
    prediction on the first step and ``(1 + 1/2r) x0_t - (1/2r) x0_prev`` with
    ``r = h_prev / h`` afterwards. The last step, to the data (``h = inf``), is
    first order: it returns the last x_0 prediction, the limit of the formula.

    Args:
        x_T: ``(batch, ...)``.
    Returns:
        ``(batch, ...)``.
    """
    grid, denoise = _set_up(model, schedule, _nfe(nfe, schedule), spacing, prediction, clip_x0)
    x, x0_prev, h_prev = x_T, None, None
    for i in range(grid.n):
        x0, _ = denoise(x, i)
        if i + 1 == grid.n:
            x = x0
        else:
            h = grid.lam[i + 1] - grid.lam[i]
            if x0_prev is None:
                d = x0
            else:
                half_inv_r = 0.5 * h / h_prev
                d = (1 + half_inv_r) * x0 - half_inv_r * x0_prev
            x = (grid.sigma[i + 1] / grid.sigma[i]) * x - grid.alpha[i + 1] * math.expm1(-h) * d
            x0_prev, h_prev = x0, h
        _report(callback, i, grid, i, x, x0, i + 1)
    return x


def _phi(h: float) -> tuple[float, float, float]:
    """``int_0^h e^{-(h-u)} u^k / k! du`` for ``k = 0, 1, 2`` (exponential-integrator weights).

    Written with ``expm1`` so that small ``h`` keeps its digits; for ``h < 1e-3`` the
    two higher weights use their Taylor series (their closed forms cancel).
    """
    e = math.expm1(-h)                                   # e^{-h} - 1
    c0 = -e
    if h < 1e-3:
        c1 = h * h / 2 - h ** 3 / 6 + h ** 4 / 24
        c2 = h ** 3 / 6 - h ** 4 / 24 + h ** 5 / 120
    else:
        c1 = h + e
        c2 = h * h / 2 - h - e
    return c0, c1, c2


@torch.no_grad()
def dpmpp_3m_sample(model: Callable, schedule, x_T: torch.Tensor, nfe: int, *,
                    spacing: str = "trailing", prediction: str = "eps", clip_x0=None,
                    callback: Callable | None = None) -> torch.Tensor:
    """Third-order multistep exponential integrator on the data prediction, ``nfe`` evaluations.

    In ``lambda = log(alpha/sigma)`` the probability-flow ODE is solved exactly
    for a polynomial x_0 prediction (Lu et al. 2022, Eq. 9):
    ``x_s = (sigma_s/sigma_t) x_t + alpha_s [c0 D + c1 D' + c2 D'']`` with
    ``c_k = int_0^h e^{-(h-u)} u^k/k! du``, ``h = lambda_s - lambda_t``, and ``D, D', D''``
    the value and derivatives at ``lambda_t`` of the interpolant through the last
    one, two or three x_0 predictions (first, second, then third order: the
    Newton divided differences on the non-uniform lambda grid). The last step, to
    the data, returns the last x_0 prediction, as in ``dpmpp_2m_sample``. The
    default ``"trailing"`` spacing: uniform in log-SNR packs the few steps of a
    small budget where the x_0 prediction barely moves.

    Args:
        x_T: ``(batch, ...)``.
    Returns:
        ``(batch, ...)``.
    """
    grid, denoise = _set_up(model, schedule, _nfe(nfe, schedule), spacing, prediction, clip_x0)
    x, hist = x_T, []                      # hist: [(lambda, x0)] of up to two earlier points
    for i in range(grid.n):
        x0, _ = denoise(x, i)
        if i + 1 == grid.n:
            x = x0
        else:
            lam, h = grid.lam[i], grid.lam[i + 1] - grid.lam[i]
            d1 = d2 = None
            if hist:
                a = lam - hist[-1][0]
                d1 = f01 = (x0 - hist[-1][1]) / a
                if len(hist) == 2:
                    b = hist[-1][0] - hist[-2][0]
                    f012 = (f01 - (hist[-1][1] - hist[-2][1]) / b) / (a + b)
                    d1 = f01 + a * f012                     # p'(lambda_t)
                    d2 = 2.0 * f012                         # p''(lambda_t) = 2 f[0,1,2]
            x = _exp_step(x, grid.sigma[i + 1] / grid.sigma[i], grid.alpha[i + 1], h, x0, d1, d2)
            hist = (hist + [(lam, x0)])[-2:]
        _report(callback, i, grid, i, x, x0, i + 1)
    return x


def _exp_step(x, sigma_ratio: float, alpha_s: float, h: float, d0, d1=None, d2=None):
    """``(sigma_s/sigma_t) x + alpha_s [c0 D + c1 D' + c2 D'']``: the exact step for a polynomial x0."""
    c0, c1, c2 = _phi(h)
    step = c0 * d0
    if d1 is not None:
        step = step + c1 * d1
    if d2 is not None:
        step = step + c2 * d2
    return sigma_ratio * x + alpha_s * step


@torch.no_grad()
def unipc_sample(model: Callable, schedule, x_T: torch.Tensor, nfe: int, *,
                 spacing: str = "trailing", prediction: str = "eps", clip_x0=None,
                 callback: Callable | None = None) -> torch.Tensor:
    """A UniPC-type predictor–corrector (Zhao et al. 2023) on the data prediction, ``nfe`` evaluations.

    Each step predicts ``x_s`` with the multistep exponential integrator through
    the last two x_0 predictions (the 2M predictor), evaluates the model there
    once, and corrects ``x_s`` with the exact step for the quadratic through the
    previous, the current and that *new* x_0 prediction (UniC: the corrector
    uses the point it lands on). The new evaluation is then reused as the next
    step's current prediction, so the corrector costs no evaluation. Departure
    from the paper: the corrector's weights are the exact integrals ``c_k`` of the
    interpolant (as in ``dpmpp_3m_sample``) rather than UniPC's ``B(h)``
    coefficients. No correction on the last step, to the data, which returns the
    x_0 prediction.

    Args:
        x_T: ``(batch, ...)``.
    Returns:
        ``(batch, ...)``.
    """
    grid, denoise = _set_up(model, schedule, _nfe(nfe, schedule), spacing, prediction, clip_x0)
    x = x_T
    x0, _ = denoise(x, 0)
    prev = None                                       # (lambda, x0) of the point before t
    for i in range(grid.n):
        if i + 1 == grid.n:
            x = x0
            _report(callback, i, grid, i, x, x0, i + 1)
            break
        lam, lam_s = grid.lam[i], grid.lam[i + 1]
        h = lam_s - lam
        ratio, alpha_s = grid.sigma[i + 1] / grid.sigma[i], grid.alpha[i + 1]
        d1 = None if prev is None else (x0 - prev[1]) / (lam - prev[0])
        x_pred = _exp_step(x, ratio, alpha_s, h, x0, d1)              # predictor
        x0_new, _ = denoise(x_pred, i + 1)
        # Corrector: quadratic p(u) = x0 + b u + g u^2 through u = h (new) and u = -a (prev).
        slope_new = (x0_new - x0) / h
        if prev is None:
            b, g = slope_new, None
        else:
            a = lam - prev[0]
            g = (slope_new + (prev[1] - x0) / a) / (h + a)
            b = slope_new - g * h
        x = _exp_step(x, ratio, alpha_s, h, x0, b, None if g is None else 2.0 * g)
        prev, x0 = (lam, x0), x0_new
        _report(callback, i, grid, i, x, x0, i + 2)
    return x


SAMPLERS = {
    "ddpm": ddpm_sample,
    "ddim": ddim_sample,
    "heun": heun_sample,
    "dpmpp_2m": dpmpp_2m_sample,
    "dpmpp_3m": dpmpp_3m_sample,
    "unipc": unipc_sample,
}

__all__ = ["ddpm_step", "ddim_step", "ddpm_sample", "ddim_sample", "heun_sample", "dpmpp_2m_sample",
           "dpmpp_3m_sample", "unipc_sample", "SAMPLERS"]
