"""Checkers of the SGD and SGLD exercise."""

from __future__ import annotations

import math

import torch

from . import check
from ._common import EXACT, randn

L = "diffusion_course.optim.loss"
S = "diffusion_course.optim.sgld"


@check("sgld.1", "exact")
def minibatch_exact(ctx):
    f = ctx.module(L).minibatch_loss
    ll, lp, N = randn(3, 8, seed=1), randn(3, seed=2), 1000
    ctx.close("minibatch_loss(log_lik (3, 8), log_prior (3,), N = 1000)", f(ll, lp, N),
              -lp - N / 8 * ll.sum(-1), atol=1e-9, source=EXACT, mistakes={
                  "minibatch sum not scaled by N / n": -lp - ll.sum(-1),
                  "minibatch mean instead of (N / n) times the sum": -lp - ll.mean(-1),
                  "prior scaled by N / n too": -(N / 8) * (lp + ll.sum(-1)),
              })


@check("sgld.1", "statistical")
def minibatch_unbiased(ctx):
    """The average of L~ over all disjoint minibatches is the full-data loss exactly."""
    f = ctx.module(L).minibatch_loss
    ll, lp = randn(64, seed=3), torch.tensor(-1.5, dtype=torch.float64)
    full = -lp - ll.sum()
    est = torch.stack([f(b, lp, 64) for b in ll.reshape(8, 8)]).mean()
    ctx.close("mean of L~ over the 8 minibatches", est, full, atol=1e-9,
              source="L~ is unbiased for the full-data loss; float64 round-off")


@check("sgld.2", "exact")
def sgld_step_exact(ctx):
    mod = ctx.module(S)
    theta0, g, lr = randn(5, seed=4), randn(5, seed=5), 0.01
    p = torch.nn.Parameter(theta0.clone())
    opt = mod.SGLD([p], lr=lr, generator=torch.Generator().manual_seed(6))
    p.grad = g.clone()
    opt.step()
    xi = torch.randn(5, generator=torch.Generator().manual_seed(6), dtype=torch.float64)
    ctx.close("SGLD step theta'", p.detach(), theta0 - lr / 2 * g + math.sqrt(lr) * xi, atol=1e-12,
              source=EXACT, mistakes={
                  "h = lr instead of lr / 2 (noise sqrt(2 lr))": theta0 - lr * g + math.sqrt(2 * lr) * xi,
                  "gradient ascent: score +grad instead of -grad": theta0 + lr / 2 * g + math.sqrt(lr) * xi,
                  "noise left out (plain SGD)": theta0 - lr / 2 * g,
              })


@check("sgld.2", "integration")
def sgld_stationary(ctx):
    """The real SGLD optimizer on L(theta) = theta^2 / (2 s^2), 2000 parallel chains.

    theta' = (1 - eta / (2 s^2)) theta + sqrt(eta) xi has stationary variance
    s^2 / (1 - eta / (4 s^2)) exactly (the constant-step inflation).
    """
    r = ctx.overlaid('''
import json, torch
from diffusion_course.optim import SGLD
theta = torch.nn.Parameter(torch.zeros(2000, dtype=torch.float64))
opt = SGLD([theta], lr=0.1, generator=torch.Generator().manual_seed(0))
for _ in range(300):
    opt.zero_grad()
    (0.5 * (theta * theta).sum() / 0.25).backward()
    opt.step()
print(json.dumps({"var": theta.detach().var().item(), "n": 2000}))
''')
    s2, eta = 0.25, 0.1
    var = s2 / (1 - eta / (4 * s2))
    ctx.within("SGLD stationary variance", r["var"], var, var * math.sqrt(2 / r["n"]), k=4.0,
               source="4 standard errors of the variance of 2000 independent chains",
               mistakes={"noise left out (plain SGD)": 0.0})
