"""Checkers of the ULA and MALA exercise."""

from __future__ import annotations

import math

import torch

from . import check
from ._common import EXACT, DiagGaussian, randn

R = "diffusion_course.samplers.rules"
L = "diffusion_course.samplers.langevin"


@check("langevin.1", "exact")
def update_exact(ctx):
    f = ctx.module(R).langevin_update
    x, s, xi = randn(5, 3, seed=1), randn(5, 3, seed=2), randn(5, 3, seed=3)
    for h in (0.1, 0.05 + 0.2 * randn(5, 1, seed=4).abs()):
        r = torch.sqrt(torch.as_tensor(h, dtype=torch.float64))
        ctx.close("langevin_update(x, score, h, noise)", f(x, s, h, xi),
                  x + h * s + math.sqrt(2.0) * r * xi, atol=1e-12, source=EXACT, mistakes={
                      "noise sqrt(h) instead of sqrt(2h)": x + h * s + r * xi,
                      "noise 2h instead of sqrt(2h)": x + h * s + 2.0 * h * xi,
                      "drift (h/2) score: the other convention's step with this noise":
                          x + 0.5 * h * s + math.sqrt(2.0) * r * xi,
                      "score subtracted (a gradient-descent sign)": x - h * s + math.sqrt(2.0) * r * xi,
                  })


@check("langevin.1", "statistical")
def ula_bias(ctx):
    """ULA on N(0, 1) with step h has stationary variance 1 / (1 - h/2) (course Eq. for ULA bias)."""
    f = ctx.module(R).langevin_update
    h, chains, steps = 0.5, 4000, 60
    gen = torch.Generator().manual_seed(3)
    x = torch.zeros(chains, 1, dtype=torch.float64)
    for _ in range(steps):  # (1 - h)^(2*60) ~ 1e-36: stationary from the start's point of view
        x = f(x, -x, h, torch.randn(chains, 1, generator=gen, dtype=torch.float64))
    var = 1.0 / (1.0 - h / 2)
    ctx.within("ULA stationary variance on N(0,1), h = 0.5", x.var().item(), var,
               var * math.sqrt(2.0 / chains), k=4.0,
               source="4 standard errors of a Gaussian sample variance of 4000 chains",
               mistakes={"noise sqrt(h) instead of sqrt(2h)": 1.0 / (2.0 - h)})


@check("langevin.2", "exact")
def log_density_exact(ctx):
    f = ctx.module(R).langevin_log_density
    to, fr, s = randn(6, 3, seed=5), randn(6, 3, seed=6), randn(6, 3, seed=7)
    h = 0.2
    d = to - fr - h * s
    ctx.close("langevin_log_density(x_to, x_from, score_from, h)", f(to, fr, s, h),
              -(d * d).sum(-1) / (4 * h), atol=1e-12, source=EXACT, mistakes={
                  "divided by 2h (the variance) instead of 4h": -(d * d).sum(-1) / (2 * h),
                  "score term with the wrong sign": -((to - fr + h * s) ** 2).sum(-1) / (4 * h),
                  "proposal mean without the score step": -((to - fr) ** 2).sum(-1) / (4 * h),
              })


@check("langevin.3", "exact")
def mala_ratio_exact(ctx):
    mod = ctx.module(L)
    target = DiagGaussian(randn(3, seed=8), 0.5 + randn(3, seed=9).abs())
    x, h = randn(8, 3, seed=10), 0.3
    kernel = mod.MALA(step_size=h)
    state = kernel.init(x, target)
    _, info = kernel.step(state, target, torch.Generator().manual_seed(4))
    # The same noise, drawn the way the kernel draws it, and the ratio by hand.
    from diffusion_course.samplers.base import standard_normal
    xi = standard_normal(x, torch.Generator().manual_seed(4))
    sx = target.grad_log_prob(x)
    y = x + h * sx + math.sqrt(2 * h) * xi
    sy = target.grad_log_prob(y)
    lq = lambda to, fr, s: -((to - fr - h * s) ** 2).sum(-1) / (4 * h)
    dlp = target.log_prob(y) - target.log_prob(x)
    ctx.close("MALA energy error -log a", info.energy_error, -(dlp + lq(x, y, sy) - lq(y, x, sx)),
              atol=1e-9, source=EXACT + " (float32 noise, widened)", mistakes={
                  "forward and backward proposal terms swapped": -(dlp + lq(y, x, sx) - lq(x, y, sy)),
                  "Hastings term left out (as if the proposal were symmetric)": -dlp,
                  "backward term with the old point's score": -(dlp + lq(x, y, sx) - lq(y, x, sx)),
              })


@check("langevin.1", "integration")
def ula_kernel_bias(ctx):
    """The real ULA kernel with the student's update: stationary variance 1/(1 - h/2) on N(0, 1)."""
    from ._common import GAUSS_1D
    r = ctx.overlaid(GAUSS_1D + "from diffusion_course.samplers import ULA\n"
                     "print(json.dumps(last_draw_moments(ULA(step_size=0.5))))")
    var = 1.0 / (1.0 - 0.25)
    ctx.within("ULA kernel variance on N(0,1), h = 0.5", r["var"], var, var * math.sqrt(2 / r["n"]),
               k=4.0, source="4 standard errors of the variance of 2000 independent chains",
               mistakes={"noise sqrt(h) instead of sqrt(2h)": 1.0 / 1.5})


@check("langevin.3", "integration")
def mala_kernel_exact(ctx):
    """The real MALA kernel with the student's ratio: N(0, 1) exactly, even at h = 0.9."""
    from ._common import GAUSS_1D
    r = ctx.overlaid(GAUSS_1D + "from diffusion_course.samplers import MALA\n"
                     "print(json.dumps(last_draw_moments(MALA(step_size=0.9))))")
    ctx.within("MALA kernel variance on N(0,1), h = 0.9", r["var"], 1.0, math.sqrt(2 / r["n"]),
               k=4.0, source="4 standard errors of the variance of 2000 independent chains")
