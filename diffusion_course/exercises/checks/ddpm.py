"""Checkers of the DDPM exercise."""

from __future__ import annotations

import math

import torch

from . import check
from ._common import EXACT, randn

P = "diffusion_course.models.diffusion.process"
S = "diffusion_course.models.diffusion.sampling"


def _coefficients(ab_t, ab_s):
    b = 1 - ab_t / ab_s
    return (ab_s.sqrt() * b / (1 - ab_t), (ab_t / ab_s).sqrt() * (1 - ab_s) / (1 - ab_t),
            (1 - ab_s) / (1 - ab_t) * b)


@check("ddpm.1", "exact")
def q_sample_exact(ctx):
    from diffusion_course.models.diffusion.schedules import linear_schedule
    f = ctx.module(P).q_sample
    sched = linear_schedule(100)
    x0, eps = randn(4, 2, 3, seed=1), randn(4, 2, 3, seed=2)
    t = torch.tensor([0, 10, 50, 99])
    ab = sched.alpha_bar(t).to(torch.float64)[:, None, None]
    ctx.close("q_sample(schedule, x0, t, noise)", f(sched, x0, t, eps),
              ab.sqrt() * x0 + (1 - ab).sqrt() * eps, atol=1e-6, source="float32 schedule values", mistakes={
                  "alpha_bar and 1 - alpha_bar without square roots": ab * x0 + (1 - ab) * eps,
                  "coefficients of x0 and noise swapped": (1 - ab).sqrt() * x0 + ab.sqrt() * eps,
                  "x0 not scaled (variance-exploding)": x0 + (1 - ab).sqrt() * eps,
              })


@check("ddpm.2", "exact")
def coefficients_exact(ctx):
    f = ctx.module(P).posterior_coefficients
    ab_t = torch.tensor([0.1, 0.5, 0.9, 0.98], dtype=torch.float64)
    ab_s = torch.tensor([0.2, 0.6, 0.95, 0.999], dtype=torch.float64)
    out = f(ab_t.log(), ab_s.log())
    ctx.require(isinstance(out, tuple) and len(out) == 3, "must return (c_x0, c_xt, variance)")
    c0, ct, v = _coefficients(ab_t, ab_s)
    b = 1 - ab_t / ab_s
    obs = torch.stack([ctx.tensor(n, o, (4,)) for n, o in zip(("c_x0", "c_xt", "variance"), out)])
    ctx.close("(c_x0, c_xt, variance)", obs, torch.stack([c0, ct, v]), atol=1e-12, source=EXACT,
              mistakes={
                  "c_x0 and c_xt swapped": torch.stack([ct, c0, v]),
                  "square root missing on alpha_bar_s in c_x0": torch.stack([ab_s * b / (1 - ab_t), ct, v]),
                  "variance beta_{t|s} instead of the posterior's": torch.stack([c0, ct, b]),
              })


@check("ddpm.2", "property")
def posterior_consistent(ctx):
    """Averaging q(x_s | x_t, x0) over q(x_t | x0) must give q(x_s | x0): mean and variance."""
    f = ctx.module(P).posterior_coefficients
    ab_t = torch.tensor([0.3, 0.7], dtype=torch.float64)
    ab_s = torch.tensor([0.5, 0.9], dtype=torch.float64)
    c0, ct, v = f(ab_t.log(), ab_s.log())
    ctx.close("c_x0 + c_xt sqrt(alpha_bar_t)", c0 + ct * ab_t.sqrt(), ab_s.sqrt(), atol=1e-12,
              source="the marginal mean sqrt(alpha_bar_s) x0")
    ctx.close("variance + c_xt^2 (1 - alpha_bar_t)", v + ct * ct * (1 - ab_t), 1 - ab_s, atol=1e-12,
              source="the marginal variance 1 - alpha_bar_s")


@check("ddpm.3", "exact")
def ddpm_step_exact(ctx):
    f = ctx.module(S).ddpm_step
    xt, x0, z = randn(3, 4, seed=3), randn(3, 4, seed=4), randn(3, 4, seed=5)
    ab_t, ab_s = torch.tensor(0.4, dtype=torch.float64), torch.tensor(0.6, dtype=torch.float64)
    c0, ct, v = _coefficients(ab_t, ab_s)
    mean = c0 * x0 + ct * xt
    ctx.close("ddpm_step(x_t, x0, ..., noise)", f(xt, x0, ab_t.log(), ab_s.log(), z),
              mean + v.sqrt() * z, atol=1e-12, source=EXACT, mistakes={
                  "noise scaled by the variance, not its square root": mean + v * z,
                  "noise left out": mean,
                  "coefficients of x0 and x_t swapped": ct * x0 + c0 * xt + v.sqrt() * z,
              })
    ctx.close("ddpm_step(..., noise=None): the mean", f(xt, x0, ab_t.log(), ab_s.log()), mean,
              atol=1e-12, source=EXACT)
    beta = 1 - ab_t / ab_s
    ctx.close("ddpm_step(..., variance='beta')", f(xt, x0, ab_t.log(), ab_s.log(), z, variance="beta"),
              mean + beta.sqrt() * z, atol=1e-12, source=EXACT)


@check("ddpm.3", "integration")
def ancestral_sampler_gaussian(ctx):
    """The real ``ddpm_sample`` on data N(0, s^2 I) with the exact denoiser E[x0 | x_t].

    With that denoiser every step is linear, x_s = (c_x0 k_t + c_xt) x_t + sqrt(var) z
    (k_t = sqrt(ab_t) s^2 / (ab_t s^2 + 1 - ab_t)), so the variance of the samples
    follows a recursion over the sampler's own time grid: exact, no step-count bias.
    """
    r = ctx.overlaid('''
import json, math, torch
from diffusion_course.models.diffusion.schedules import linear_schedule
from diffusion_course.models.diffusion.sampling import ddpm_sample, _Grid
s2, n = 0.25, 4000
sched = linear_schedule(100)
def model(x, t):
    ab = sched.alpha_bar(t).double()[:, None]
    return ab.sqrt() * s2 / (ab * s2 + 1 - ab) * x        # E[x0 | x_t], predicted as x0
xT = torch.randn(n, 1, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
x = ddpm_sample(model, sched, xT, 20, prediction="x0", generator=torch.Generator().manual_seed(1))
lab = _Grid(sched, 20, "trailing").log_alpha_bar.tolist()
def recursion(noise):
    V = 1.0
    for i in range(len(lab) - 1):
        at, as_ = math.exp(lab[i]), math.exp(lab[i + 1])
        b = 1 - at / as_
        c0, ct = math.sqrt(as_) * b / (1 - at), math.sqrt(at / as_) * (1 - as_) / (1 - at)
        v = (1 - as_) / (1 - at) * b
        k = math.sqrt(at) * s2 / (at * s2 + 1 - at)
        V = (c0 * k + ct) ** 2 * V + (noise(v) if i + 2 < len(lab) else 0.0)
    return V
print(json.dumps({"var": x.var().item(), "n": n, "exact": recursion(lambda v: v),
                  "var_as_std": recursion(lambda v: v * v), "no_noise": recursion(lambda v: 0.0)}))
''')
    ctx.within("variance of DDPM samples of N(0, 0.25)", r["var"], r["exact"],
               r["exact"] * math.sqrt(2 / r["n"]), k=4.0,
               source="4 standard errors of a Gaussian sample variance of 4000 draws",
               mistakes={"noise scaled by the variance, not its square root": r["var_as_std"],
                         "noise left out": r["no_noise"]})
