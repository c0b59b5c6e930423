"""Checkers of the annealed Langevin exercise."""

from __future__ import annotations

import math

import torch

from . import check
from ._common import EXACT, randn

R = "diffusion_course.samplers.rules"
L = "diffusion_course.samplers.langevin"


@check("annealed.1", "exact")
def tempered_exact(ctx):
    f = ctx.module(R).tempered_langevin_update
    x, s, xi = randn(5, 2, seed=1), randn(5, 2, seed=2), randn(5, 2, seed=3)
    tau, T = 0.3, 4.0
    ctx.close("tempered_langevin_update(x, score, tau, T, noise)", f(x, s, tau, T, xi),
              x + tau * tau / (2 * T) * s + tau * xi, atol=1e-12, source=EXACT, mistakes={
                  "score not divided by the temperature": x + tau * tau / 2 * s + tau * xi,
                  "score multiplied by the temperature": x + tau * tau * T / 2 * s + tau * xi,
                  "step tau instead of tau^2 / 2": x + tau / T * s + math.sqrt(2 * tau) * xi,
              })


@check("annealed.2", "exact")
def step_scales_exact(ctx):
    sched = ctx.module(L).noise_levels([1.0, 0.5, 0.1], 2)
    s = torch.tensor([1.0, 1.0, 0.5, 0.5, 0.1, 0.1], dtype=torch.float64)
    ctx.close("noise_levels([1, 0.5, 0.1], 2).levels", sched.levels, s, atol=0.0, source="exact")
    ctx.close("noise_levels([1, 0.5, 0.1], 2).step_scales", sched.step_scales, (s / 0.1) ** 2,
              atol=1e-9, rtol=1e-12, source=EXACT, mistakes={
                  "ratio to sigma_min not squared": s / 0.1,
                  "relative to the largest sigma instead of the smallest": (s / 1.0) ** 2,
                  "sigma^2 alone, not relative to sigma_min": s ** 2,
              })


def _moments(factor, levels=(1.0, 0.1), per_level=100, h=0.01, x0=20.0):
    """Exact mean and variance of annealed ULA on N(0, 1 + sigma^2), a linear Gaussian chain.

    x' = a x + sqrt(2 h_k) xi with a = 1 - h_k / (1 + sigma_k^2), h_k = h * factor(sigma_k).
    """
    m, v = x0, 0.0
    for s in levels:
        hk = h * factor(s)
        a = 1.0 - hk / (1.0 + s * s)
        for _ in range(per_level):
            m, v = a * m, a * a * v + 2.0 * hk
    return m, v


@check("annealed.2", "integration")
def annealed_kernel_moments(ctx):
    """The real AnnealedLangevin on N(0, 1) smoothed by sigma (score -x / (1 + sigma^2)).

    Levels (1, 0.1), 100 steps each, base step 0.01, all 2000 chains started at
    x = 20: the chain is linear and Gaussian, so its mean and variance after the
    last step are known exactly for any step-size factor.
    """
    r = ctx.overlaid('''
import json, torch
from diffusion_course.samplers import AnnealedLangevin, sample
from diffusion_course.samplers.langevin import noise_levels
class Smoothed:
    def grad_log_prob(self, x, sigma): return -x / (1.0 + sigma * sigma)
k = AnnealedLangevin(step_size=0.01, schedule=noise_levels([1.0, 0.1], 100))
x0 = torch.full((2000, 1), 20.0, dtype=torch.float64)
res = sample(k, Smoothed(), x0, num_samples=1, warmup=199, adapt=None, seed=0)
z = res.samples[-1, :, 0]
print(json.dumps({"mean": z.mean().item(), "var": z.var().item(), "n": 2000}))
''')
    m, v = _moments(lambda s: (s / 0.1) ** 2)
    wrong = {"relative to the largest sigma instead of the smallest": _moments(lambda s: s * s)[0],
             "ratio to sigma_min not squared": _moments(lambda s: s / 0.1)[0]}
    ctx.within("mean after the last noise level", r["mean"], m, math.sqrt(v / r["n"]), k=4.0,
               source="4 standard errors of the mean of 2000 independent chains", mistakes=wrong)
    ctx.within("variance after the last noise level", r["var"], v, v * math.sqrt(2 / r["n"]),
               k=4.0, source="4 standard errors of the variance of 2000 independent chains")
