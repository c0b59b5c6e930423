"""Checkers of the path-tracing exercise."""

from __future__ import annotations

import math

import torch

from . import check
from ._common import EXACT, furnace_scene, rand

S = "diffusion_course.render.sampling"
M = "diffusion_course.render.mis"
P = "diffusion_course.render.pathtracer"


def _cosine(u0, u1, radius=None, phi_scale=2.0 * math.pi, z=None):
    r = torch.sqrt(u0) if radius is None else radius
    phi = phi_scale * u1
    zz = torch.sqrt(1.0 - u0) if z is None else z
    return torch.stack([r * torch.cos(phi), r * torch.sin(phi), zz], -1)


@check("pathtrace.1", "exact")
def cosine_exact(ctx):
    f = ctx.module(S).square_to_cosine_hemisphere
    u = rand(500, 2, seed=1)
    u0, u1 = u[:, 0], u[:, 1]
    w = f(u)
    ctx.close("square_to_cosine_hemisphere(u)", w, _cosine(u0, u1), atol=1e-12, source=EXACT, mistakes={
        "disk radius u0 instead of sqrt(u0)": _cosine(u0, u1, radius=u0),
        "angle pi u1 (half the circle)": _cosine(u0, u1, phi_scale=math.pi),
        "height 1 - u0 instead of sqrt(1 - u0)": _cosine(u0, u1, z=1.0 - u0),
    })


@check("pathtrace.1", "statistical")
def cosine_moments(ctx):
    """Under p(w) = cos(theta)/pi, E[cos theta] = 2/3 and E[cos^2 theta] = 1/2."""
    f = ctx.module(S).square_to_cosine_hemisphere
    w = f(rand(20000, 2, seed=2))
    z = w[..., 2]
    ctx.require(bool(((w * w).sum(-1) - 1.0).abs().max() < 1e-9), "directions must have unit length")
    n = z.numel()
    sd = math.sqrt(1 / 2 - 4 / 9)  # std of cos theta under the cosine density
    ctx.within("E[cos theta]", z.mean().item(), 2 / 3, sd / math.sqrt(n), k=4.0,
               source="4 standard errors of 20000 draws")


@check("pathtrace.2", "exact")
def power_exact(ctx):
    f = ctx.module(M).power_heuristic
    a, b = rand(50, seed=3), rand(50, seed=4)
    a[:5], b[5:8], a[8:10], b[8:10] = 0.0, 0.0, 0.0, 0.0
    exp = torch.where(a > 0, a * a / (a * a + b * b).clamp_min(1e-300), 0.0)
    cube = torch.where(a > 0, a ** 3 / (a ** 3 + b ** 3).clamp_min(1e-300), 0.0)
    ctx.close("power_heuristic(a, b)", f(a, b), exp, atol=1e-12, source=EXACT, mistakes={
        "balance heuristic (first powers) instead of squares":
            torch.where(a > 0, a / (a + b).clamp_min(1e-300), 0.0),
        "the other technique's weight b^2 / (a^2 + b^2)":
            torch.where(a > 0, b * b / (a * a + b * b).clamp_min(1e-300), 0.0),
        "exponent 3 instead of 2": cube,
    })


@check("pathtrace.2", "property")
def weights_sum_to_one(ctx):
    f = ctx.module(M).power_heuristic
    a, b = rand(200, seed=5), rand(200, seed=6) * 3
    ctx.close("w(a, b) + w(b, a)", f(a, b) + f(b, a), torch.ones(200, dtype=torch.float64),
              atol=1e-12, source="MIS weights of the two techniques sum to 1")


@check("pathtrace.3", "exact")
def roulette_exact(ctx):
    f = ctx.module(P).russian_roulette
    beta, eta, u = rand(40, 3, seed=7) * 1.5, 0.8 + 0.4 * rand(40, seed=8), rand(40, seed=9)
    q = (beta.amax(-1) * eta * eta).clamp(max=0.95)
    out = f(beta, eta, u)
    ctx.require(isinstance(out, tuple) and len(out) == 2, "russian_roulette must return (survive, beta)")
    ctx.tensor("survive", out[0], (40,), torch.bool)
    ctx.close("survive (as 0/1)", out[0].double(), (u < q).double(), atol=0.0, source="exact",
              mistakes={"survives when u > q (test reversed)": (u > q).double()})
    ctx.close("reweighted throughput", out[1], beta / q[:, None], atol=1e-12, source=EXACT, mistakes={
        "throughput multiplied by q instead of divided": beta * q[:, None],
        "divided by 1 - q instead of q": beta / (1 - q[:, None]),
        "throughput not reweighted": beta,
    })


@check("pathtrace.3", "property")
def roulette_unbiased(ctx):
    """E_u[survive * beta / q] = beta: average over a fine grid of u."""
    f = ctx.module(P).russian_roulette
    n = 4000
    u = (torch.arange(n, dtype=torch.float64) + 0.5) / n
    beta = torch.full((n, 3), 0.3, dtype=torch.float64)
    alive, b = f(beta, torch.ones(n, dtype=torch.float64), u)
    est = (alive.double()[:, None] * b).mean(0)
    ctx.close("E[survive * beta / q]", est, beta[0], atol=1e-3,
              source="Russian roulette is unbiased; 1/4000 grid quadrature error")


@check("pathtrace.3", "integration")
def white_furnace(ctx):
    """The real path tracer with NEE + MIS (all three steps) in a white furnace: Le / (1 - rho)."""
    r = ctx.overlaid(furnace_scene(40) + '''
integ = get_integrator("path_mis")
n = 20000
u = torch.rand(n, integ.dimension(scene), generator=torch.Generator().manual_seed(7))
film, value, path = integ.trace(scene, u)
tot = torch.zeros(n, 3, dtype=torch.float64).index_add_(0, path, value.double())[:, 0]
print(json.dumps({"mean": tot.mean().item(), "se": (tot.std() / n ** 0.5).item()}))
''')
    exact = (1 - 0.5 ** 40) / 0.5
    ctx.within("white furnace radiance, albedo 0.5", r["mean"], exact, r["se"], k=4.0,
               floor=1e-4 * exact, source="4 standard errors of 20000 paths")
