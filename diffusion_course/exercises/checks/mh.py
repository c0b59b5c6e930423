"""Checkers of the Metropolis-Hastings exercise."""

from __future__ import annotations

import math

import torch

from . import check
from ._common import EXACT, rand, randn

M = "diffusion_course.samplers.rules"


@check("mh.1", "exact")
def log_ratio_exact(ctx):
    f = ctx.module(M).metropolis_log_ratio
    new, old, qb, qf = (randn(6, seed=s) for s in (1, 2, 3, 4))
    ctx.close("metropolis_log_ratio(new, old) (symmetric proposal)", f(new, old), new - old,
              atol=1e-12, source=EXACT, mistakes={"ratio upside down (old minus new)": old - new})
    ctx.close("metropolis_log_ratio(new, old, log_q_backward, log_q_forward)", f(new, old, qb, qf),
              new - old + qb - qf, atol=1e-12, source=EXACT, mistakes={
                  "Hastings term left out": new - old,
                  "Hastings term with q's arguments swapped": new - old - qb + qf,
                  "ratio upside down (old minus new)": old - new + qb - qf,
              })


@check("mh.1", "property")
def detailed_balance(ctx):
    """p(x) q(y|x) alpha(x, y) = p(y) q(x|y) alpha(y, x) on random pairs.

    Target N(0, 1), asymmetric proposal q(y | x) = N(0.5 x + 1, 0.8^2).
    """
    f = ctx.module(M).metropolis_log_ratio
    x, y = 2.0 * randn(200, seed=7), 2.0 * randn(200, seed=8)
    lp = lambda z: -0.5 * z * z
    lq = lambda to, fr: -0.5 * ((to - 0.5 * fr - 1.0) / 0.8) ** 2
    a_xy = torch.clamp(f(lp(y), lp(x), lq(x, y), lq(y, x)), max=0.0)
    a_yx = torch.clamp(f(lp(x), lp(y), lq(y, x), lq(x, y)), max=0.0)
    ctx.close("log p(x) q(y|x) alpha(x,y) - log p(y) q(x|y) alpha(y,x)",
              lp(x) + lq(y, x) + a_xy - (lp(y) + lq(x, y) + a_yx), torch.zeros(200, dtype=torch.float64),
              atol=1e-9, source="detailed balance holds exactly for the MH ratio")


@check("mh.2", "exact")
def accept_exact(ctx):
    f = ctx.module(M).metropolis_accept
    lr = torch.tensor([-math.inf, -3.0, -0.7, -0.1, 0.0, 0.4, 5.0, -1.2], dtype=torch.float64)
    log_u = torch.log(rand(8, seed=9))
    out = f(lr, log_u)
    ctx.require(isinstance(out, tuple) and len(out) == 2, "metropolis_accept must return "
                "(accepted, accept_prob)")
    acc, prob = out
    ctx.tensor("accepted", acc, (8,), torch.bool)
    ctx.close("accepted (as 0/1)", acc.double(), (log_u < lr).double(), atol=0.0, source="exact", mistakes={
        "accepts when log u > log a (test reversed)": (log_u > lr).double(),
        "log u compared with a instead of log a": (log_u < lr.exp()).double(),
    })
    ctx.close("accept_prob", prob, lr.clamp(max=0.0).exp(), atol=1e-12, source=EXACT, mistakes={
        "acceptance probability not capped at 1": lr.exp(),
    })


@check("mh.1", "integration")
def independence_sampler(ctx):
    """RandomWalkMH with an independence proposal N(1, 1.5^2) on N(0, 1): exact only with Hastings."""
    from ._common import GAUSS_1D
    r = ctx.overlaid(GAUSS_1D + '''
from diffusion_course.samplers import RandomWalkMH
class Indep:
    def sample(self, x, generator):
        return 1.0 + 1.5 * torch.randn(x.shape, generator=generator, dtype=x.dtype)
    def log_prob(self, y, x):
        return -0.5 * (((y - 1.0) / 1.5) ** 2).sum(-1)
print(json.dumps(last_draw_moments(RandomWalkMH(proposal=Indep()), steps=200)))
''')
    ctx.within("independence sampler mean on N(0,1)", r["mean"], 0.0, math.sqrt(1 / r["n"]), k=4.0,
               source="4 standard errors of the mean of 2000 independent chains")
    ctx.within("independence sampler variance on N(0,1)", r["var"], 1.0, math.sqrt(2 / r["n"]),
               k=4.0, source="4 standard errors of the variance of 2000 independent chains")
