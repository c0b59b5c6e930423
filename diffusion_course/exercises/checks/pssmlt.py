"""Checkers of the primary-sample-space MLT exercise."""

from __future__ import annotations

import math

import torch

from ..runner import Failure
from . import check
from ._common import EXACT, furnace_scene, rand

P = "diffusion_course.render.pss"
M = "diffusion_course.render.pssmlt"
S1, S2 = 1.0 / 1024.0, 1.0 / 64.0


def _wrap(v):
    w = v - torch.floor(v)
    return torch.where(w >= 1.0, w - 1.0, w)


def _edge_points(n=400, d=3):
    """``(n, d)`` float64 points, a quarter of the rows within 1e-3 of 0 or of 1."""
    u = rand(n, d, seed=31)
    u[: n // 8] = 1e-4 * u[: n // 8]
    u[n // 8: n // 4] = 1.0 - 1e-4 * u[n // 8: n // 4]
    return u


@check("pssmlt.1", "exact")
def small_step_exact(ctx):
    mut = ctx.module(P).KelemenMutation(p_large=0.0)
    u = _edge_points()
    out = mut.small_step(u, torch.Generator().manual_seed(3))
    # The same generator state gives the same r in [0, 2), drawn before the region.
    r = torch.rand(u.shape, generator=torch.Generator().manual_seed(3), dtype=torch.float64) * 2.0
    low = r < 1.0
    xi = torch.where(low, r, r - 1.0)
    k = math.log(S2 / S1)
    off = S2 * torch.exp(-k * xi)
    signed = torch.where(low, off, -off)
    ctx.close("KelemenMutation().small_step(u)", out, _wrap(u + signed), atol=1e-12, source=EXACT,
              mistakes={
                  "not wrapped to [0, 1)": u + signed,
                  "always a positive offset (no random sign)": _wrap(u + off),
                  "exponent with the wrong sign (offsets from s2 up to s2^2 / s1)":
                      _wrap(u + torch.where(low, 1, -1) * S2 * torch.exp(k * xi)),
                  "xi not reduced mod 1 (xi = 2r)":
                      _wrap(u + torch.where(low, 1, -1) * S2 * torch.exp(-k * r)),
                  "s1 in place of s2 (offsets from s1 down to s1^2 / s2)":
                      _wrap(u + torch.where(low, 1, -1) * S1 * torch.exp(-k * xi)),
              })


def _torus_offsets(ctx, n=20000, seed=4):
    mut = ctx.module(P).KelemenMutation(p_large=0.0)
    u = _edge_points(n, 1)
    out = ctx.tensor("small_step(u)", mut.small_step(u, torch.Generator().manual_seed(seed)),
                     (n, 1), torch.float64)
    d = out - u
    return u, out, (d + 0.5) - torch.floor(d + 0.5) - 0.5   # signed offset on the torus


@check("pssmlt.1", "property")
def small_step_on_torus(ctx):
    """u' stays in [0, 1); the offset on the torus lies in [s1, s2] in size."""
    _, out, d = _torus_offsets(ctx)
    ctx.require(bool(((out >= 0) & (out < 1)).all()),
                f"small_step(u) left [0, 1): min {out.min().item():.6g}, max {out.max().item():.6g}"
                " (primary samples live on the unit torus: wrap them)")
    a = d.abs()
    ctx.require(bool((a >= S1 * (1 - 1e-9)).all() and (a <= S2 * (1 + 1e-9)).all()),
                f"offsets on the torus range over [{a.min().item():.4g}, {a.max().item():.4g}]; "
                f"Kelemen's lie in [s1, s2] = [{S1:.4g}, {S2:.4g}]")


@check("pssmlt.1", "statistical")
def small_step_symmetric(ctx):
    """A symmetric proposal: the offset and its negative have the same law (mean 0, half positive)."""
    _, _, d = _torus_offsets(ctx, seed=5)
    n = d.numel()
    ctx.within("mean signed offset", d.mean().item(), 0.0, d.std().item() / math.sqrt(n), k=4.0,
               source="4 standard errors of 20000 small steps")
    ctx.within("fraction of positive offsets", (d > 0).double().mean().item(), 0.5,
               0.5 / math.sqrt(n), k=4.0, source="4 binomial standard errors of 20000 steps")


@check("pssmlt.2", "exact")
def weights_exact(ctx):
    f = ctx.module(M).expected_value_weights
    a, cx, cy = rand(60, seed=41), 0.1 + rand(60, seed=42), rand(60, seed=43)
    cy[:10] = 0.0
    a[:5] = 0.0
    out = f(a, cx, cy)
    ctx.require(isinstance(out, tuple) and len(out) == 2, "expected_value_weights must return (w_x, w_y)")
    obs = torch.stack([ctx.tensor(n, o, (60,)) for n, o in zip(("w_x", "w_y"), out)])
    ok = cy > 0
    div = lambda num, c: torch.where(ok, num / c.clamp_min(1e-300), 0.0)  # noqa: E731
    ctx.close("(w_x, w_y)", obs, torch.stack([(1 - a) / cx, div(a, cy)]), atol=1e-12, rtol=1e-12,
              source=EXACT, mistakes={
                  "weights swapped: a for the current state, 1 - a for the proposal":
                      torch.stack([a / cx, div(1 - a, cy)]),
                  "luminance not divided out (weights 1 - a and a)":
                      torch.stack([1 - a, torch.where(ok, a, 0.0)]),
                  "the proposal's weight over the current state's c":
                      torch.stack([(1 - a) / cx, torch.where(ok, a / cx, 0.0)]),
              })


@check("pssmlt.2", "property")
def splat_conserves_luminance(ctx):
    """Each step splats luminance exactly 1: w_x c(x) + w_y c(y) = (1 - a) + a."""
    f = ctx.module(M).expected_value_weights
    a, cx, cy = rand(100, seed=44), 0.05 + rand(100, seed=45) * 5, 0.05 + rand(100, seed=46) * 5
    w_x, w_y = f(a, cx, cy)
    ctx.close("w_x c(x) + w_y c(y)", w_x * cx + w_y * cy, torch.ones(100, dtype=torch.float64),
              atol=1e-12, source="the image's luminance sums to b * num_pixels exactly")


def _b_floats(ctx, out):
    ctx.require(isinstance(out, tuple) and len(out) == 2, "normalisation must return (b, b_se)")
    try:
        return torch.tensor([float(out[0]), float(out[1])], dtype=torch.float64)
    except (TypeError, ValueError, RuntimeError):
        raise Failure(f"normalisation must return two numbers (b, b_se), got "
                      f"({type(out[0]).__name__}, {type(out[1]).__name__})") from None


@check("pssmlt.3", "exact")
def normalisation_exact(ctx):
    f = ctx.module(M).normalisation
    passes, npix = 10, 16
    c = rand(passes * npix, seed=51) * 3.0
    c[rand(passes * npix, seed=52) < 0.3] = 0.0          # paths that carry nothing
    per = c.reshape(passes, npix).mean(1)
    se = per.std() / math.sqrt(passes)
    b = c.mean()
    got = _b_floats(ctx, f(c, passes))
    ctx.close(f"normalisation(c, passes={passes}) = (b, b_se)", got, torch.stack([b, se]),
              atol=0.0, rtol=1e-12, source=EXACT, mistakes={
                  "b from the sum of c, not the mean": torch.stack([c.sum(), se]),
                  "b as the mean over paths with c > 0 only": torch.stack([c[c > 0].mean(), se]),
                  "standard error not divided by sqrt(passes)": torch.stack([b, per.std()]),
              })
    c3 = c[: 3 * npix]
    n = c3.numel()
    got = _b_floats(ctx, f(c3, 3))
    iid = c3.std() / math.sqrt(n)
    ctx.close("normalisation(c, passes=3) = (b, b_se), i.i.d. error", got,
              torch.stack([c3.mean(), iid]), atol=0.0, rtol=1e-12, source=EXACT, mistakes={
                  "i.i.d. error over n instead of sqrt(n)": torch.stack([c3.mean(), c3.std() / n]),
                  "b as the mean over paths with c > 0 only": torch.stack([c3[c3 > 0].mean(), iid]),
              })
    one = f(c[:1] + 1.0, 1)
    ctx.require(isinstance(one, tuple) and len(one) == 2 and float(one[1]) == math.inf,
                "normalisation of a single path: its error must be inf (no spread to measure)")


@check("pssmlt.3", "integration")
def white_furnace_pssmlt(ctx):
    """The real ``pssmlt`` renderer (all three steps) in a white furnace: radiance Le / (1 - rho).

    b is the mean luminance of the bootstrap's paths, so it must match the exact
    radiance within its own standard error; the image's mean is b (every splat
    carries luminance 1), and the chains only move it over the film.
    """
    r = ctx.overlaid(furnace_scene(12) + '''
import warnings
from diffusion_course.render.pss_kernels import MCMCOptions
from diffusion_course.render.pssmlt import render_markov
from diffusion_course.render.pss import luminance
with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    res = render_markov(scene, get_integrator("pssmlt"), spp=4,
                        options=MCMCOptions(chains=64, bootstrap=4096))
img = luminance(res.image.reshape(-1, 3).double())
print(json.dumps({"b": res.bootstrap.b, "se": res.bootstrap.b_se, "image_mean": img.mean().item(),
                  "acc": res.stats.acceptance.mean().item()}))
''')
    exact = (1 - 0.5 ** 12) / 0.5
    ctx.within("b in a white furnace, albedo 0.5", r["b"], exact, r["se"], k=4.0,
               floor=1e-4 * exact, source="4 standard errors of the bootstrap's b")
    ctx.within("mean luminance of the image", r["image_mean"], r["b"], 0.0, k=0.0,
               floor=1e-4 * r["b"], source="every splat carries luminance 1: the image mean is b "
               "(float32 image)")
