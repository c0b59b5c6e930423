"""Checkers of the EBM exercise."""

from __future__ import annotations

import torch

from . import check
from ._common import EXACT, randn

E = "diffusion_course.models.ebm"


@check("ebm.1", "exact")
def cd_loss_exact(ctx):
    f = ctx.module(E).cd_loss
    fd, fn = randn(7, seed=1), randn(9, seed=2) - 1.0
    ctx.close("cd_loss(f_data, f_neg)", f(fd, fn), fn.mean() - fd.mean(), atol=1e-12, source=EXACT,
              mistakes={"sign flipped: data minus negatives": fd.mean() - fn.mean()})
    a = 0.1
    reg = a * ((fd * fd).mean() + (fn * fn).mean())
    ctx.close("cd_loss(f_data, f_neg, energy_reg=0.1)", f(fd, fn, a), fn.mean() - fd.mean() + reg,
              atol=1e-12, source=EXACT, mistakes={
                  "sign flipped: data minus negatives": fd.mean() - fn.mean() + reg,
                  "regularizer left out": fn.mean() - fd.mean(),
                  "regularizer on the data energies only": fn.mean() - fd.mean() + a * (fd * fd).mean(),
              })


@check("ebm.2", "property")
def negatives_detached(ctx):
    mod = ctx.module(E)
    torch.manual_seed(0)
    model = mod.EnergyModel(mod.EnergyConfig(hidden=(8,), init="noise"), (2,)).double()
    data = randn(6, 2, seed=3)
    # Negatives with autograd history, as a chain run with gradients would leave them.
    w = torch.ones((), dtype=torch.float64, requires_grad=True)
    neg = w * randn(5, 2, seed=4)
    loss = model.loss(data, negatives=neg)
    f = model.log_prob_unnormalized
    with torch.no_grad():
        expected = f(neg.detach()).mean() - f(data).mean()
    ctx.close("EnergyModel.loss(data, negatives)", loss.detach(), expected, atol=1e-9, source=EXACT)
    loss.backward()
    ctx.require(w.grad is None or float(w.grad.abs()) == 0.0,
                "the loss's gradient flows back into the negatives (d loss / d x' is not zero)",
                looks_like="negatives not detached: the gradient flows through the MCMC samples")
