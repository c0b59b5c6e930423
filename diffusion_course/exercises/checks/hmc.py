"""Checkers of the leapfrog and HMC exercise."""

from __future__ import annotations

import math

import torch

from . import check
from ._common import EXACT, DiagGaussian, leapfrog_reference, randn

I = "diffusion_course.samplers.integrators"
H = "diffusion_course.samplers.hmc"


def _target():
    return DiagGaussian(randn(3, seed=1), 0.5 + randn(3, seed=2).abs())


def _full_kicks(x, p, t, h, n):
    for _ in range(n):
        p = p + h * t.grad_log_prob(x)
        x = x + h * p
    return x, p


def _drift_first(x, p, t, h, n):
    for _ in range(n):
        x = x + 0.5 * h * p
        p = p + h * t.grad_log_prob(x)
        x = x + 0.5 * h * p
    return x, p


@check("hmc.1", "exact")
def leapfrog_exact(ctx):
    lf = ctx.module(I).leapfrog
    t = _target()
    x, p, h, n = randn(4, 3, seed=3), randn(4, 3, seed=4), 0.1, 5
    out = lf(x, p, t.both, h, n)
    ctx.require(isinstance(out, tuple) and len(out) == 4, "leapfrog must return (x, p, log_prob, score)")
    ex, ep = leapfrog_reference(x, p, t, h, n)
    half_missing = ep - 0.5 * h * t.grad_log_prob(ex)
    for what, obs, exp, k in (("position", out[0], ex, 0), ("momentum", out[1], ep, 1)):
        ctx.close(f"leapfrog {what} after 5 steps", obs, exp, atol=1e-10, source=EXACT, mistakes={
            "full kicks at both ends instead of half kicks": _full_kicks(x, p, t, h, n)[k],
            "drift-kick-drift (position half steps) instead of kick-drift-kick": _drift_first(x, p, t, h, n)[k],
            "final half kick missing": (ex, half_missing)[k],
        })
    ctx.close("log_prob returned at the end point", out[2], t.log_prob(ex), atol=1e-10, source=EXACT)
    ctx.close("score returned at the end point", out[3], t.grad_log_prob(ex), atol=1e-10, source=EXACT)


@check("hmc.1", "property")
def leapfrog_reversible_second_order(ctx):
    lf = ctx.module(I).leapfrog
    t = _target()
    x, p = randn(4, 3, seed=5), randn(4, 3, seed=6)
    y, q, _, _ = lf(x, p, t.both, 0.2, 7)
    x2, p2, _, _ = lf(y, -q, t.both, 0.2, 7)
    ctx.close("reversibility: leapfrog(flip(leapfrog(x, p))) position", x2, x, atol=1e-10,
              source="leapfrog is exactly reversible; float64 round-off")
    # Second order: on N(0, 1) the exact flow is a rotation; halving h at fixed
    # time t = 1 divides the global error by 4 (ratio in [3, 5] allows O(h^3) terms).
    std = DiagGaussian(torch.zeros(1, dtype=torch.float64), torch.ones(1, dtype=torch.float64))
    x0, p0 = torch.ones(1, 1, dtype=torch.float64), torch.zeros(1, 1, dtype=torch.float64)
    err = []
    for n in (10, 20):
        xe, _, _, _ = lf(x0, p0, std.both, 1.0 / n, n)
        err.append(abs(xe.item() - math.cos(1.0)))
    ratio = err[0] / max(err[1], 1e-300)
    ctx.require(3.0 <= ratio <= 5.0, f"second order: the error at t = 1 should shrink 4x when h "
                f"halves (accepted 3..5); observed {err[0]:.3g} -> {err[1]:.3g}, ratio {ratio:.3g}",
                looks_like="full kicks at both ends instead of half kicks" if ratio < 3 else None)


@check("hmc.2", "exact")
def proposal_flip(ctx):
    prop = ctx.module(H).hmc_proposal
    t = _target()
    x, p = randn(4, 3, seed=7), randn(4, 3, seed=8)
    out = prop(x, p, t.both, 0.15, 4)
    ctx.require(isinstance(out, tuple) and len(out) == 2, "hmc_proposal must return (x', p')")
    ex, ep = leapfrog_reference(x, p, t, 0.15, 4)
    ctx.close("hmc_proposal position", out[0], ex, atol=1e-10, source=EXACT,
              mistakes={"position negated instead of the momentum": -ex})
    ctx.close("hmc_proposal momentum", out[1], -ep, atol=1e-10, source=EXACT, mistakes={
        "momentum not flipped": ep, "position negated instead of the momentum": ep})


@check("hmc.2", "property")
def proposal_involution(ctx):
    prop = ctx.module(H).hmc_proposal
    t = _target()
    x, p = randn(4, 3, seed=9), randn(4, 3, seed=10)
    y, q = prop(*prop(x, p, t.both, 0.15, 4), t.both, 0.15, 4)
    ctx.close("involution: proposal(proposal(x, p)) momentum", q, p, atol=1e-10,
              source="the HMC proposal map is its own inverse; float64 round-off",
              mistakes={"momentum not flipped": leapfrog_reference(*leapfrog_reference(x, p, t, 0.15, 4), t, 0.15, 4)[1]})


@check("hmc.3", "exact")
def energy_in_test(ctx):
    mod = ctx.module(H)
    t = _target()
    x, h, n = randn(6, 3, seed=11), 0.25, 3
    kernel = mod.HMC(step_size=h, num_leapfrog=n, jitter=0.0)
    _, info = kernel.step(kernel.init(x, t), t, torch.Generator().manual_seed(5))
    p0, _ = mod.Metric().sample_momentum(x, torch.Generator().manual_seed(5))
    y, p1 = leapfrog_reference(x, p0, t, h, n)
    k0, k1 = 0.5 * (p0 * p0).sum(-1), 0.5 * (p1 * p1).sum(-1)
    lx, ly = t.log_prob(x), t.log_prob(y)
    ctx.close("HMC energy error H(end) - H(start)", info.energy_error, (k1 - ly) - (k0 - lx),
              atol=1e-9, source=EXACT, mistakes={
                  "kinetic energy left out of the test": lx - ly,
                  "kinetic energy added to log p instead of subtracted": (lx + k0) - (ly + k1),
                  "end and start swapped": (k0 - lx) - (k1 - ly),
              })


@check("hmc.3", "integration")
def hmc_kernel_moments(ctx):
    """The real HMC kernel (the student's leapfrog, flip and test) on N(0, 1)."""
    from ._common import GAUSS_1D
    r = ctx.overlaid(GAUSS_1D + "from diffusion_course.samplers import HMC\n"
                     "print(json.dumps(last_draw_moments(HMC(step_size=0.6, num_leapfrog=3, jitter=0.0), "
                     "steps=100)))")
    ctx.within("HMC mean on N(0,1)", r["mean"], 0.0, math.sqrt(1 / r["n"]), k=4.0,
               source="4 standard errors of the mean of 2000 independent chains")
    ctx.within("HMC variance on N(0,1)", r["var"], 1.0, math.sqrt(2 / r["n"]), k=4.0,
               source="4 standard errors of the variance of 2000 independent chains")
