"""Preconditioned SGLD (Li, Chen, Carlson & Carin 2016): SGLD with an RMSprop metric.

The same Langevin rule as SGLD (imported from ``samplers/rules.py``), with a
per-coordinate step size: RMSprop's diagonal preconditioner.
"""

from __future__ import annotations

import torch

from ..samplers.rules import langevin_update
from ._base import StochasticGradientMCMC, check_common, check_number


class pSGLD(StochasticGradientMCMC):  # noqa: N801  (the paper's name)
    r"""RMSprop-preconditioned stochastic gradient Langevin dynamics.

    With ``g = grad L~(theta)`` (see :class:`~diffusion_course.optim.SGLD` for
    ``L~``) and ``xi ~ N(0, I)``, elementwise (Li et al. 2016, Algorithm 1):

    .. math::
        V \leftarrow \alpha V + (1-\alpha)\, g\odot g, \qquad
        G = 1 \oslash (\lambda + \sqrt{V}),

        \theta \leftarrow \theta - \tfrac{\eta}{2}\, G\odot g + \sqrt{\eta T\, G}\odot\xi .

    That is ``langevin_update(theta, -g, eta * G / 2, sqrt(T) xi)``: a Langevin
    step whose step size is ``eta G / 2`` per coordinate, so flat directions
    (small gradients) take long steps and steep ones short steps.

    Where it departs from the paper:

    * The paper's correction term ``Gamma(theta) = sum_j d G_ij / d theta_j``
      is dropped, as the paper does in its experiments (it is small when
      ``alpha`` is close to 1 and ``V`` changes slowly); the chain is biased
      by it.
    * ``V`` tracks the squared gradient of ``L~`` itself (RMSprop's convention),
      where the paper averages the per-example gradient; the two differ by a
      factor ``N`` in ``G``, which a different ``lr`` absorbs.
    * ``temperature`` and ``grad_clip`` as in SGLD; ``V`` starts at zero and is
      updated before use, as in torch's RMSprop.

    Args:
        params: parameters or param groups.
        lr: ``eta > 0``.
        alpha: ``V``'s decay, ``0 <= alpha < 1`` (default 0.99).
        eps: ``lambda > 0``, the preconditioner's floor (default 1e-5).
        temperature, grad_clip, generator: as for SGLD.
    """

    name = "pSGLD"

    def __init__(self, params, lr: float, alpha: float = 0.99, eps: float = 1e-5,
                 temperature: float = 1.0, grad_clip: float | None = None, generator=None):
        defaults = dict(lr=lr, alpha=alpha, eps=eps, temperature=temperature,
                        grad_clip=grad_clip)
        super().__init__(params, defaults, generator)

    def _check_group(self, group):
        check_common(group["lr"], group["temperature"], group["grad_clip"])
        check_number("alpha", group["alpha"], low=0.0, high=1.0, high_open=True)
        check_number("eps", group["eps"], low=0.0, low_open=True)

    def _propose(self, p, grad, group, state):
        square_avg = state.get("square_avg")
        if square_avg is None:
            square_avg = torch.zeros_like(p, memory_format=torch.preserve_format)
        alpha = group["alpha"]
        square_avg = alpha * square_avg + (1.0 - alpha) * grad * grad
        precond = 1.0 / (group["eps"] + square_avg.sqrt())
        noise = self._noise(p, group["temperature"])
        new_p = langevin_update(p, -grad, 0.5 * group["lr"] * precond, noise)
        return new_p, {"square_avg": square_avg}


__all__ = ["pSGLD"]
