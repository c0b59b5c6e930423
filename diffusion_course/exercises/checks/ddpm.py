"""Checkers of the DDPM exercise."""

from __future__ import annotations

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
