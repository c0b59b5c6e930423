"""Checkers of the Monte Carlo integration and importance sampling exercise."""

from __future__ import annotations

import math

import torch

from . import check
from ._common import EXACT, randn

M = "diffusion_course.samplers.montecarlo"


def _sn(values, log_w):
    w = (log_w - log_w.max()).exp()
    return (w[:, None] * values).sum(0) / w.sum()


@check("mc.1", "exact")
def mc_exact(ctx):
    f = ctx.module(M).mc_estimate
    v = randn(50, 3, seed=1)
    out = f(v)
    ctx.require(isinstance(out, tuple) and len(out) == 2, "mc_estimate must return (estimate, stderr)")
    mean = v.sum(0) / 50
    sd = ((v - mean) ** 2).sum(0).div(49).sqrt()
    ctx.close("estimate", out[0], mean, atol=1e-12, source=EXACT)
    ctx.close("stderr", out[1], sd / math.sqrt(50), atol=1e-12, source=EXACT, mistakes={
        "the standard deviation itself, not divided by sqrt(N)": sd,
        "divided by N instead of sqrt(N)": sd / 50,
        "the variance over N (no square root)": sd * sd / 50,
    })


@check("mc.1", "statistical")
def error_rate(ctx):
    """The error of the mean shrinks as N^(-1/2): RMSE over 400 replicates at N = 100 and 1600."""
    f = ctx.module(M).mc_estimate
    g = torch.Generator().manual_seed(2)
    rmse, reported = [], []
    for n in (100, 1600):
        x = torch.randn(n, 400, generator=g, dtype=torch.float64)
        est, se = f(x ** 2)  # E[x^2] = 1 under N(0, 1); std(x^2) = sqrt(2)
        rmse.append(((est - 1.0) ** 2).mean().sqrt().item())
        reported.append(se.mean().item())
    slope = math.log(rmse[1] / rmse[0]) / math.log(16)
    # log RMSE from 400 replicates has relative error ~ 1/sqrt(2*400) = 3.5% each: the
    # slope's standard error is sqrt(2) * 0.035 / log(16) = 0.018; 4 of them, 0.07.
    ctx.within("log-log slope of the error against N", slope, -0.5, 0.018, k=4.0,
               source="4 standard errors of the slope from 400 replicates per N")
    # The average of 400 sample std's of x^2 (kurtosis 15) has relative standard error
    # sqrt(14 / (4 * 1600 * 400)) = 0.23%.
    ctx.within("reported stderr at N = 1600", reported[1], math.sqrt(2 / 1600),
               0.0023 * math.sqrt(2 / 1600), k=4.0,
               source="exact std(x^2)/sqrt(N) = sqrt(2/1600); 4 standard errors of 0.23%")


@check("mc.2", "exact")
def importance_exact(ctx):
    f = ctx.module(M).importance_estimate
    x = 1.5 * randn(200, seed=3)
    log_q = -0.5 * (x / 1.5) ** 2 - math.log(1.5 * math.sqrt(2 * math.pi))
    log_p = -0.5 * x * x - 0.5 * math.log(2 * math.pi)
    v = torch.stack([x * x, x], -1)
    w = (log_p - log_q).exp()[:, None]
    est, _ = f(v, log_p, log_q)
    ctx.close("importance_estimate(f, log p, log q)", est, (v * w).mean(0), atol=1e-12, source=EXACT,
              mistakes={
                  "weights q / p instead of p / q": (v / w).mean(0),
                  "weights left out": v.mean(0),
                  "weights not exponentiated (log p - log q used as w)":
                      (v * (log_p - log_q)[:, None]).mean(0),
              })


@check("mc.2", "statistical")
def importance_unbiased(ctx):
    """E_p[x^2] = 1 from q = N(0, 1.5^2) draws: within 4 reported standard errors."""
    f = ctx.module(M).importance_estimate
    x = 1.5 * torch.randn(20000, 1, generator=torch.Generator().manual_seed(4), dtype=torch.float64)
    log_q = (-0.5 * (x / 1.5) ** 2 - math.log(1.5 * math.sqrt(2 * math.pi)))[:, 0]
    log_p = (-0.5 * x * x - 0.5 * math.log(2 * math.pi))[:, 0]
    est, se = f(x * x, log_p, log_q)
    ctx.within("E_p[x^2] by importance sampling", est.item(), 1.0, se.item(), k=4.0,
               source="4 of the estimator's own standard errors (20000 draws)")


@check("mc.3", "exact")
def self_normalized_exact(ctx):
    f = ctx.module(M).self_normalized_estimate
    v, log_w = randn(100, 2, seed=5), 3.0 * randn(100, seed=6) + 800.0  # huge: needs stability
    exp = _sn(v, log_w)
    ctx.close("self_normalized_estimate(f, log_w + 800)", f(v, log_w), exp, atol=1e-10, source=EXACT,
              mistakes={
                  "plain mean, weights ignored": v.mean(0),
                  "normalised over the wrong axis or by N": (torch.softmax(log_w, 0)[:, None] * v).mean(0),
              })
