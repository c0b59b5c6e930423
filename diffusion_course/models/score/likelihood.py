"""Exact log-likelihood through the probability-flow ODE (Song et al. 2021, Sec. 4.3, App. D.2).

Along the ODE ``dx/dt = v(x, t)`` the log-density obeys the instantaneous change
of variables (Chen et al. 2018, Thm. 1): ``d log p_t(x_t) / dt = -div v(x_t, t)``.
Integrating the pair ``(x, delta)`` with ``d delta / dt = div v`` from the data at
``t_min`` to ``t = 1`` gives

    log p_{t_min}(x) = log p_1(x_1) + delta(1),

``p_1`` the SDE's Gaussian prior. The divergence is either exact (``D``
reverse-mode passes per evaluation, for small ``D``) or Hutchinson's estimator
``E[z^T (dv/dx) z]`` with Rademacher or Gaussian probes ``z`` held fixed along each
solve (Grathwohl et al. 2019), ``probes`` of them averaged: one vector–Jacobian
product each. The solver is ``torchdiffeq``'s adaptive ``dopri5``.

For discrete data (digits: ``levels`` values on ``data_range``), ``bits_per_dim``
adds uniform dequantisation noise ``u ~ U(-delta/2, delta/2)^D`` in each bin of width
``delta``: ``log P(x) >= E_u log p(x + u) + D log delta`` (Theis et al. 2016), so
``bpd = -(log p(x + u) + D log delta) / (D log 2)`` is an upper bound in expectation,
reported with its Monte Carlo standard error over examples (which contains the
dequantisation and Hutchinson noise).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import torch
from torch import nn

from .ode import pf_velocity
from .sampling import ScoreFn

__all__ = ["divergence", "ode_log_likelihood", "bits_per_dim", "DIVERGENCES"]

DIVERGENCES = ("exact", "rademacher", "gaussian")

# ---------------------------------------------------------------------------
# Divergence


def divergence(v: torch.Tensor, x: torch.Tensor, method: str = "exact", probes=None) -> torch.Tensor:
    """``div_x v`` per example, ``(batch,)``, by autograd.

    Args:
        v: ``(batch, ...)`` computed from ``x`` (``x.requires_grad`` set).
        method: ``"exact"`` (one pass per dimension) or a Hutchinson probe name.
        probes: ``(probes, batch, ...)`` fixed probe vectors for Hutchinson's estimator.
    """
    if method == "exact":
        flat = v.reshape(v.shape[0], -1)
        div = torch.zeros(v.shape[0], dtype=v.dtype, device=v.device)
        for i in range(flat.shape[1]):
            (g,) = torch.autograd.grad(flat[:, i].sum(), x, retain_graph=True)
            div = div + g.reshape(g.shape[0], -1)[:, i]
        return div
    if method not in DIVERGENCES:
        raise ValueError(f"divergence: must be one of {DIVERGENCES}, got {method!r}")
    est = torch.zeros(v.shape[0], dtype=v.dtype, device=v.device)
    for z in probes:
        (g,) = torch.autograd.grad((v * z).sum(), x, retain_graph=True)
        est = est + (g * z).reshape(g.shape[0], -1).sum(1)
    return est / len(probes)


def _probes(x, method, count, generator):
    if method == "exact":
        return None
    if isinstance(count, bool) or int(count) != count or count < 1:
        raise ValueError(f"probes: must be an integer >= 1, got {count!r}")
    gdev = generator.device if generator is not None else x.device
    z = torch.randn((int(count),) + tuple(x.shape), generator=generator, dtype=x.dtype, device=gdev)
    if method == "rademacher":
        z = torch.sign(z)
        z[z == 0] = 1.0
    return z.to(x.device)


class _Augmented(nn.Module):
    """``d(x, delta)/dt = (v, div v)`` for torchdiffeq."""

    def __init__(self, score_fn, sde, method, probes, t_min):
        super().__init__()
        self.score_fn, self.sde, self.method, self.probes, self.t_min = (score_fn, sde, method,
                                                                          probes, t_min)

    def forward(self, t, state):
        x, _ = state
        t64 = t.double().clamp(self.t_min, 1.0)      # dopri5's first-step probe may overshoot
        with torch.enable_grad():
            x = x.detach().requires_grad_(True)
            v = pf_velocity(self.sde, x, self.score_fn(x, t64, 0), t64)
            div = divergence(v, x, self.method, self.probes)
        return v.detach(), div.detach()


# ---------------------------------------------------------------------------
# Public


def ode_log_likelihood(model: Callable, sde, x: torch.Tensor, *, prediction: str = "eps",
                       divergence_method: str = "exact", probes: int = 1,
                       t_min: float = 1e-5, rtol: float = 1e-5, atol: float = 1e-5,
                       generator: torch.Generator | None = None) -> dict:
    """``log p(x)`` in nats, ``(batch,)``, by the probability-flow ODE from ``t_min`` to 1.

    ``model`` must be differentiable in ``x`` (a network, or an analytic score
    written in torch). Returns ``{"log_prob": (batch,), "prior_log_prob": (batch,),
    "x1": (batch, ...), "nfe": int}``; ``nfe`` counts model evaluations (each
    with its divergence passes).
    """
    if divergence_method not in DIVERGENCES:
        raise ValueError(f"divergence_method: must be one of {DIVERGENCES}, "
                         f"got {divergence_method!r}")
    if not 0.0 < t_min < 1.0:
        raise ValueError(f"t_min: must lie in (0, 1), got {t_min}")
    if not (rtol > 0 and atol > 0):
        raise ValueError(f"rtol, atol: must be > 0, got {rtol}, {atol}")
    from torchdiffeq import odeint

    score_fn = ScoreFn(model, sde, prediction)
    z = _probes(x, divergence_method, probes, generator)
    func = _Augmented(score_fn, sde, divergence_method, z, t_min)
    span = torch.tensor([t_min, 1.0], dtype=x.dtype, device=x.device)
    delta0 = torch.zeros(x.shape[0], dtype=x.dtype, device=x.device)
    xs, deltas = odeint(func, (x.detach(), delta0), span, rtol=rtol, atol=atol, method="dopri5")
    x1, delta = xs[-1], deltas[-1]
    prior = sde.prior_log_prob(x1)
    out = prior + delta
    if not torch.all(torch.isfinite(out)):
        raise FloatingPointError(f"log_prob: non-finite for {int((~torch.isfinite(out)).sum())} "
                                 f"of {out.numel()} points (t_min = {t_min})")
    return {"log_prob": out, "prior_log_prob": prior, "x1": x1, "nfe": score_fn.calls}


def bits_per_dim(model: Callable, sde, x: torch.Tensor, levels: int,
                 data_range: tuple[float, float] = (-1.0, 1.0), *,
                 generator: torch.Generator | None = None, **kwargs) -> dict:
    """Dequantised bits/dim of discrete data ``x (batch, ...)`` on ``levels`` values of ``data_range``.

    ``kwargs`` go to ``ode_log_likelihood`` (``divergence_method``, ``probes``,
    tolerances, ``prediction``). Returns ``{"bpd": mean, "bpd_se": standard error,
    "per_example": (batch,), "nfe", "seconds"}``.
    """
    if isinstance(levels, bool) or int(levels) != levels or levels < 2:
        raise ValueError(f"levels: must be an integer >= 2, got {levels!r}")
    lo, hi = (float(v) for v in data_range)
    if not lo < hi:
        raise ValueError(f"data_range: need lo < hi, got {data_range}")
    delta = (hi - lo) / (levels - 1)
    start = time.perf_counter()
    gdev = generator.device if generator is not None else x.device
    u = (torch.rand(x.shape, generator=generator, dtype=x.dtype, device=gdev) - 0.5) * delta
    res = ode_log_likelihood(model, sde, x + u.to(x.device), generator=generator, **kwargs)
    d = x[0].numel()
    bpd = -(res["log_prob"] + d * math.log(delta)) / (d * math.log(2.0))
    n = bpd.numel()
    se = float(bpd.std() / math.sqrt(n)) if n > 1 else float("nan")
    return {"bpd": float(bpd.mean()), "bpd_se": se, "per_example": bpd, "nfe": res["nfe"],
            "seconds": time.perf_counter() - start}
