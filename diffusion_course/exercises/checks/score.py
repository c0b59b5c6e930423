"""Checkers of the score-matching and predictor-corrector exercise."""

from __future__ import annotations

import math

import torch

from . import check
from ._common import EXACT, randn

L = "diffusion_course.models.score.losses"
R = "diffusion_course.samplers.rules"
S = "diffusion_course.models.score.sampling"


def _vp():
    from diffusion_course.models.score.sde import VPSDE
    return VPSDE()


class _Recording:
    """A fixed, non-trivial "score network" ``s(x) = -0.7 x + 0.1`` that remembers its input."""

    def __call__(self, x_t, t):
        self.x_t = x_t.detach().clone()
        return -0.7 * x_t + 0.1


def _dsm_terms(sde, x0, t, rec):
    """``(s, z, sigma, g^2)`` at the recorded x_t: z recovered as (x_t - alpha x0) / sigma."""
    alpha, sigma = sde.alpha(t)[:, None], sde.sigma(t)[:, None]
    z = (rec.x_t - alpha * x0) / sigma
    return -0.7 * rec.x_t + 0.1, z, sigma, sde.g2(t)


@check("score.1", "exact")
def dsm_exact(ctx):
    f = ctx.module(L).dsm_loss
    sde = _vp()
    x0 = randn(6, 3, seed=1)
    t = torch.tensor([0.02, 0.1, 0.3, 0.5, 0.8, 1.0], dtype=torch.float64)
    rec = _Recording()
    out = f(rec, x0, sde, t=t, generator=torch.Generator().manual_seed(5))
    s, z, sig, g2 = _dsm_terms(sde, x0, t, rec)
    sq = lambda v: (v * v).sum(-1)  # noqa: E731
    lam = sig[:, 0] ** 2
    ctx.close("dsm_loss(score, x0, sde, t=t), lambda = sigma^2", out, 0.5 * lam * sq(s + z / sig),
              atol=1e-10, rtol=1e-9, source=EXACT + " (z recovered from x_t)", mistakes={
                  "score matched to +z / sigma (sign of the target)": 0.5 * lam * sq(s - z / sig),
                  "the factor 1/2 left out": lam * sq(s + z / sig),
                  "score not scaled by sigma (the norm of s + z)": 0.5 * sq(s + z),
                  "lambda applied on top of the sigma scaling (weight sigma^4)":
                      0.5 * lam * lam * sq(s + z / sig),
              })
    rec = _Recording()
    out = f(rec, x0, sde, t=t, weighting="likelihood", generator=torch.Generator().manual_seed(6))
    s, z, sig, g2 = _dsm_terms(sde, x0, t, rec)
    ctx.close("dsm_loss(..., weighting='likelihood'), lambda = g^2", out, 0.5 * g2 * sq(s + z / sig),
              atol=1e-10, rtol=1e-9, source=EXACT + " (z recovered from x_t)", mistakes={
                  "sigma^2 weighting whatever `weighting` says": 0.5 * sig[:, 0] ** 2 * sq(s + z / sig),
              })


@check("score.1", "property")
def dsm_minimum_gaussian(ctx):
    """At the exact score of Gaussian data the DSM loss is 1/2 (D - sigma^2 D / v) per example.

    Data N(0, c^2 I_D) noised by the VP SDE is N(0, v I) with v = alpha^2 c^2 + sigma^2,
    score -x / v; E||sigma s + z||^2 = D - sigma^2 D / v (Vincent 2011: DSM and explicit
    score matching differ by a constant, which this is).
    """
    f = ctx.module(L).dsm_loss
    sde = _vp()
    n, d, c = 20000, 2, 0.5
    x0 = c * randn(n, d, seed=7)
    for tt in (0.1, 0.5):
        t = torch.full((n,), tt, dtype=torch.float64)
        a2, s2 = float(sde.alpha(t[:1]) ** 2), float(sde.sigma2(t[:1]))
        v = a2 * c * c + s2
        loss = ctx.tensor("dsm_loss at the exact score", f(lambda x, _t, v=v: -x / v, x0, sde, t=t,
                          generator=torch.Generator().manual_seed(8)), (n,), torch.float64)
        ctx.within(f"mean DSM loss at the exact score, t = {tt}", loss.mean().item(),
                   0.5 * (d - s2 * d / v), loss.std().item() / math.sqrt(n), k=4.0,
                   source="4 standard errors of 20000 examples")


def _snr_h(score, noise, snr, alpha, *, squared=True, inverted=False):
    g = score.reshape(score.shape[0], -1).norm(dim=1).mean()
    z = noise.reshape(noise.shape[0], -1).norm(dim=1).mean()
    r = snr * (g / z if inverted else z / g)
    return 2.0 * alpha * (r * r if squared else r)


@check("score.2", "exact")
def snr_exact(ctx):
    f = ctx.module(R).snr_step_size
    s, z = randn(5, 3, seed=11) * 4.0, randn(5, 3, seed=12)
    snr, alpha = 0.16, 0.8
    h = _snr_h(s, z, snr, alpha)
    whole = 2.0 * alpha * (snr * z.norm() / s.norm()) ** 2
    ctx.close("snr_step_size(score, noise, 0.16, alpha=0.8)", f(s, z, snr, alpha), h,
              atol=0.0, rtol=1e-12, source=EXACT, mistakes={
                  "snr ratio not squared": _snr_h(s, z, snr, alpha, squared=False),
                  "ratio upside down (score norm over noise norm)": _snr_h(s, z, snr, alpha, inverted=True),
                  "alpha left out": _snr_h(s, z, snr, 1.0),
                  "factor 2 left out": h / 2.0,
                  "norms of the whole batch instead of the mean per-chain norm": whole,
              })
    ctx.close("snr_step_size(zero score, ...)", f(torch.zeros_like(s), z, snr, alpha),
              torch.zeros((), dtype=torch.float64), atol=0.0,
              source="no score, no step: h = 0 where every score is zero")


@check("score.2", "property")
def snr_ratio(ctx):
    """One chain: ||h s|| / ||sqrt(2h) z|| = snr sqrt(alpha), whatever the scale of s."""
    f = ctx.module(R).snr_step_size
    z = randn(1, 6, seed=13)
    for scale in (1e-3, 1.0, 1e3):
        s = scale * randn(1, 6, seed=14)
        h = ctx.tensor("h", f(s, z, 0.3, 0.5), ())
        ratio = (h * s).norm() / ((2 * h).sqrt() * z).norm()
        ctx.close(f"||h s|| / ||sqrt(2h) z|| (score scale {scale:g})", ratio,
                  torch.tensor(0.3 * math.sqrt(0.5), dtype=torch.float64), atol=0.0, rtol=1e-10,
                  source="the definition of the signal-to-noise ratio; float64 round-off")


@check("score.3", "exact")
def corrector_exact(ctx):
    f = ctx.module(S).langevin_corrector
    x, s, z = randn(4, 3, seed=21), randn(4, 3, seed=22), randn(4, 3, seed=23)
    snr, alpha = 0.16, 0.7
    h = _snr_h(s, z, snr, alpha)
    h1 = _snr_h(s, z, snr, 1.0)
    ctx.close("langevin_corrector(x, score, noise, 0.16, alpha=0.7)", f(x, s, z, snr, alpha),
              x + h * s + (2 * h).sqrt() * z, atol=1e-12, source=EXACT, mistakes={
                  "step h = snr (no signal-to-noise rule)": x + snr * s + math.sqrt(2 * snr) * z,
                  "score subtracted (a gradient-descent sign)": x - h * s + (2 * h).sqrt() * z,
                  "noise left out": x + h * s,
                  "the SDE's alpha_i left out of the step": x + h1 * s + (2 * h1).sqrt() * z,
              })


@check("score.3", "integration")
def pc_sampler_gaussian(ctx):
    """The real ``pc_sample`` on 1-D data N(0, c^2) with the exact score -x / (c^2 + sigma_t^2).

    VE SDE; at each of 20 times, 20 corrector steps then the reverse-diffusion
    predictor. The predictor alone ends near variance 0.35 on this grid (its
    discretisation error); the corrector pulls the samples onto p_t, leaving ULA's
    bias of about h / 2v = snr^2 ||z||^2 / (v ||s||^2), some 1%.
    """
    r = ctx.overlaid('''
import json, torch
from diffusion_course.models.score.sde import VESDE
from diffusion_course.models.score.sampling import pc_sample
sde, c2, n = VESDE(sigma_min=0.01, sigma_max=5.0), 0.25, 4000
def model(x, t):
    return -x / (c2 + sde.sigma2(t.double()).to(x.dtype)[:, None])
xT = sde.prior_sample((n, 1), generator=torch.Generator().manual_seed(0), dtype=torch.float64)
x = pc_sample(model, sde, xT, 20 * 21, corrector_steps=20, snr=0.1, prediction="score",
              generator=torch.Generator().manual_seed(1))
print(json.dumps({"var": x.var().item(), "n": n}))
''')
    c2 = 0.25
    ctx.within("variance of predictor-corrector samples of N(0, 0.25)", r["var"], c2,
               c2 * math.sqrt(2 / r["n"]), k=4.0, floor=0.03 * c2,
               source="4 standard errors of 4000 draws + 3% for ULA's bias")
