"""Checkers of the Brownian motion and Euler-Maruyama exercise."""

from __future__ import annotations

import math

import torch

from . import check
from ._common import EXACT, randn

M = "diffusion_course.samplers.integrators"


@check("brownian.1", "exact")
def em_step_exact(ctx):
    em = ctx.module(M).euler_maruyama_step
    x, f, xi = randn(5, 3, seed=1), randn(5, 3, seed=2), randn(5, 3, seed=3)
    dt = 0.04
    for g in (0.7, 0.3 + randn(5, 3, seed=4).abs()):
        ctx.close("euler_maruyama_step(x, f, g, dt, noise)", em(x, f, g, dt, xi),
                  x + f * dt + g * math.sqrt(dt) * xi, atol=1e-12, source=EXACT, mistakes={
                      "noise scaled by dt instead of sqrt(dt)": x + f * dt + g * dt * xi,
                      "drift not multiplied by dt": x + f + g * math.sqrt(dt) * xi,
                      "diffusion g left out of the noise term": x + f * dt + math.sqrt(dt) * xi,
                      "noise scaled by g^2 (the variance) instead of g": x + f * dt + g * g * math.sqrt(dt) * xi,
                  })


@check("brownian.1", "statistical")
def ou_moments(ctx):
    """Euler-Maruyama on the OU process dx = -theta x dt + s dW from x0 = 2.

    The discrete chain x_{k+1} = (1 - theta dt) x_k + s sqrt(dt) xi is Gaussian
    with known moments, so the test has no discretisation bias to allow for.
    """
    mod = ctx.module(M)
    theta, s, dt, n, chains = 1.5, 0.8, 0.02, 50, 4000
    gen = torch.Generator().manual_seed(11)
    x0 = torch.full((chains, 1), 2.0, dtype=torch.float64)
    times = torch.arange(n + 1, dtype=torch.float64) * dt
    xT = mod.euler_maruyama(x0, lambda x, t: -theta * x, s, times, generator=gen, keep_path=False)
    xT = ctx.tensor("final point", xT, (chains, 1))
    a = 1.0 - theta * dt
    mean = 2.0 * a ** n
    var = s * s * dt * (1 - a ** (2 * n)) / (1 - a * a)
    ctx.within("OU mean at t = 1", xT.mean().item(), mean, math.sqrt(var / chains), k=4.0,
               source="4 standard errors of the mean of 4000 chains")
    ctx.within("OU variance at t = 1", xT.var().item(), var, var * math.sqrt(2.0 / chains), k=4.0,
               source="4 standard errors of a Gaussian sample variance, var * sqrt(2/n)",
               mistakes={"noise scaled by dt instead of sqrt(dt)":
                         s * s * dt * dt * (1 - a ** (2 * n)) / (1 - a * a)})


@check("brownian.2", "exact")
def brownian_exact(ctx):
    bm = ctx.module(M).brownian_motion
    x0, xi = randn(4, 2, seed=5), randn(3, 4, 2, seed=6)
    times = torch.tensor([0.0, 0.1, 0.3, 0.6], dtype=torch.float64)
    dts = (times[1:] - times[:-1]).sqrt()[:, None, None]

    def path(scale, drift_x=False):
        out, x = [x0], x0
        for k in range(3):
            dt = (times[k + 1] - times[k]).item()
            x = x + (x * dt if drift_x else 0.0) + scale * dts[k] * xi[k]
            out.append(x)
        return torch.stack(out)

    ctx.close("brownian_motion(x0, times, scale=0.5, noise=noise)",
              bm(x0, times, scale=0.5, noise=xi), path(0.5), atol=1e-12, source=EXACT, mistakes={
                  "scale ignored (diffusion 1)": path(1.0),
                  "scale squared (the variance as diffusion)": path(0.25),
                  "the identity as drift instead of zero": path(0.5, drift_x=True),
              })
