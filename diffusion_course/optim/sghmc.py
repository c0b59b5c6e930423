"""Stochastic gradient Hamiltonian Monte Carlo with friction (Chen, Fox & Guestrin 2014).

The momentum step is written with the one Langevin rule of ``samplers/rules.py``
(see the class docstring for why that is exact), and the position step is the
Euler step ``theta + v``; no update rule is derived anew here.
"""

from __future__ import annotations

import torch

from ..samplers.rules import langevin_update
from ._base import StochasticGradientMCMC, check_common, check_number


class SGHMC(StochasticGradientMCMC):
    r"""Stochastic gradient HMC, in the paper's "SGD with momentum" form (Eq. 15).

    With ``g = grad L~(theta)`` (see :class:`~diffusion_course.optim.SGLD`),
    learning rate ``eta``, friction ``alpha`` and ``xi ~ N(0, I)``:

    .. math::
        v \leftarrow v - \eta\, g - \alpha v + \sqrt{2 \alpha \eta T}\, \xi, \qquad
        \theta \leftarrow \theta + v .

    In the paper's continuous variables, ``eta = eps^2 / M`` and
    ``alpha = eps C / M`` (step ``eps``, mass ``M``, friction ``C``);
    ``v = eps r / M`` is the scaled momentum, whose stationary law is
    ``N(0, eta T)``.

    Why the momentum step is ``langevin_update``: for a fixed gradient, friction
    plus noise relax ``v`` towards ``m = -(eta / alpha) g`` (the terminal
    velocity) with variance ``eta T``. Writing the step as
    ``langevin_update(v, -(v - m) / eta, alpha * eta, sqrt(T) xi)`` gives
    ``v - alpha (v - m) + sqrt(2 alpha eta T) xi`` — the line above, term by term.
    So the momentum does one Langevin step of size ``alpha eta`` on its
    conditional equilibrium, and the rule of ``samplers/rules.py`` is reused
    rather than written again.

    Special cases (tested): ``T = 0`` is torch's SGD with ``momentum = 1 - alpha``
    and ``lr = eta``; ``alpha = 1`` is SGLD with ``lr = 2 eta``.

    Where it departs from the paper:

    * The gradient-noise estimate ``beta_hat`` is taken as 0, the paper's own
      choice in its experiments; the injected noise is then slightly too large
      by the minibatch noise, which vanishes with ``eta``.
    * ``v`` starts at zero (like SGD's momentum buffer) instead of a draw from
      ``N(0, eta)``, and is never resampled; ``v`` is updated before ``theta``
      (semi-implicit Euler).
    * ``temperature``, ``grad_clip`` and the divergence check as in SGLD.

    Args:
        params: parameters or param groups.
        lr: ``eta > 0``.
        friction: ``alpha``, ``0 < alpha <= 1`` (default 0.1).
        temperature, grad_clip, generator: as for SGLD.
    """

    name = "SGHMC"

    def __init__(self, params, lr: float, friction: float = 0.1, temperature: float = 1.0,
                 grad_clip: float | None = None, generator=None):
        defaults = dict(lr=lr, friction=friction, temperature=temperature, grad_clip=grad_clip)
        super().__init__(params, defaults, generator)

    def _check_group(self, group):
        check_common(group["lr"], group["temperature"], group["grad_clip"])
        check_number("friction", group["friction"], low=0.0, high=1.0, low_open=True)

    def _propose(self, p, grad, group, state):
        eta, alpha = group["lr"], group["friction"]
        v = state.get("momentum_buffer")
        if v is None:
            v = torch.zeros_like(p, memory_format=torch.preserve_format)
        terminal = -(eta / alpha) * grad
        noise = self._noise(p, group["temperature"])
        v = langevin_update(v, -(v - terminal) / eta, alpha * eta, noise)
        return p + v, {"momentum_buffer": v}


__all__ = ["SGHMC"]
