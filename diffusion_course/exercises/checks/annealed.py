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
