"""Checkers of the VAE / HVAE exercise."""

from __future__ import annotations

import torch
from torch.distributions import Normal, kl_divergence

from . import check
from ._common import EXACT, rand, randn

V = "diffusion_course.models.vae"
H = "diffusion_course.models.hvae"


@check("vae.1", "exact")
def reparam_exact(ctx):
    f = ctx.module(V).reparameterize
    mu, logvar, eps = randn(4, 3, seed=1), randn(4, 3, seed=2), randn(2, 4, 3, seed=3)
    ctx.close("reparameterize(mu, logvar, eps)", f(mu, logvar, eps), mu + (0.5 * logvar).exp() * eps,
              atol=1e-12, source=EXACT, mistakes={
                  "exp(logvar), the variance, used as the standard deviation": mu + logvar.exp() * eps,
                  "logvar used as the standard deviation": mu + logvar * eps,
                  "mean left out": (0.5 * logvar).exp() * eps,
              })


@check("vae.1", "property")
def reparam_gradient(ctx):
    f = ctx.module(V).reparameterize
    mu = randn(4, 3, seed=4).requires_grad_()
    logvar = randn(4, 3, seed=5).requires_grad_()
    eps = randn(4, 3, seed=6)
    z = f(mu, logvar, eps)
    ctx.require(isinstance(z, torch.Tensor) and z.requires_grad,
                "z must be a differentiable function of mu and logvar (no detach, no fresh draw)")
    gm, gl = torch.autograd.grad(z.sum(), (mu, logvar), allow_unused=True)
    ctx.require(gm is not None and gl is not None, "z must depend on both mu and logvar")
    ctx.close("dz/dlogvar", gl, 0.5 * (0.5 * logvar.detach()).exp() * eps, atol=1e-12,
              source="d/dlogvar of exp(logvar / 2) eps; float64 round-off")


@check("vae.2", "exact")
def kl_exact(ctx):
    f = ctx.module(V).kl_normal
    mq, lq, mp, lp = randn(5, 4, seed=7), randn(5, 4, seed=8), randn(5, 4, seed=9), randn(5, 4, seed=10)
    q, p = Normal(mq, (0.5 * lq).exp()), Normal(mp, (0.5 * lp).exp())
    exp = kl_divergence(q, p).sum(-1)
    alt_mean = 0.5 * (lp - lq + lq.exp() / lp.exp() + (mq - mp) ** 2 - 1).sum(-1)
    ctx.close("kl_normal(mu_q, logvar_q, mu_p, logvar_p)", f(mq, lq, mp, lp), exp, atol=1e-10,
              source="torch.distributions.kl_divergence in float64", mistakes={
                  "reverse KL(p || q)": kl_divergence(p, q).sum(-1),
                  "the -1 left out": exp + 0.5 * 4,
                  "squared mean difference not divided by the prior variance": alt_mean,
              })
    std = Normal(torch.zeros_like(mq), torch.ones_like(mq))
    ctx.close("kl_normal(mu_q, logvar_q) against N(0, I)", f(mq, lq), kl_divergence(q, std).sum(-1),
              atol=1e-10, source="torch.distributions.kl_divergence in float64")


def _vae(mod):
    torch.manual_seed(0)
    return mod.VAE(mod.VAEConfig(latent_dim=2, hidden=(8,)), (4,)).double()


@check("vae.3", "exact")
def elbo_exact(ctx):
    mod = ctx.module(V)
    model = _vae(mod)
    x = rand(6, 4, seed=11)
    torch.manual_seed(1)
    log_px, _, _, kl = model._terms(x, 3)
    torch.manual_seed(1)
    elbo = model.elbo(x, 3)
    ctx.close("VAE.elbo(x, num_draws=3)", elbo, (log_px.mean(0) - kl).detach(), atol=1e-9,
              source=EXACT + " (the same draws)", mistakes={
                  "KL added instead of subtracted": (log_px.mean(0) + kl).detach(),
                  "reconstruction summed over the draws, not averaged": (log_px.sum(0) - kl).detach(),
                  "KL left out": log_px.mean(0).detach(),
              })


@check("vae.4", "exact")
def hvae_level_kl(ctx):
    mod, vae = ctx.module(H), ctx.module(V)
    torch.manual_seed(0)
    model = mod.HierarchicalVAE(mod.HVAEConfig(latent_dims=(3, 2), hidden=(8,)), (4,)).double()
    x = rand(5, 4, seed=12)
    torch.manual_seed(2)
    _, kls, _ = model._terms(x, 2)
    # The same draws by hand: the encoders consume the generator in the same order.
    torch.manual_seed(2)
    with torch.no_grad():
        h = x.expand(2, *x.shape)
        zs, qs = [], []
        for enc in model.encoders:
            mu, logvar = enc(h)
            h = mu + torch.exp(0.5 * logvar) * torch.randn_like(mu)
            zs.append(h)
            qs.append((mu, logvar))
        mu_p, lv_p = model.priors[0](zs[1])
        log_q = vae.log_normal(zs[0], *qs[0])
        zero = torch.zeros_like(zs[0])
        exp = log_q - vae.log_normal(zs[0], mu_p, lv_p)
    ctx.require(isinstance(kls, list) and len(kls) == 2, "the HVAE must report one KL term per level")
    ctx.close("level-1 KL estimate", kls[0].detach(), exp, atol=1e-9, source=EXACT + " (the same draws)",
              mistakes={
                  "sign flipped: log p - log q": -exp,
                  "N(0, I) instead of the learned prior p(z_1 | z_2)": log_q - vae.log_normal(zs[0], zero, zero),
                  "closed-form KL to N(0, I) instead of the learned prior": vae.kl_normal(*qs[0]),
              })
