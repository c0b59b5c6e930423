"""Stochastic gradient Langevin dynamics (Welling & Teh 2011) as a torch optimizer.

SGLD is the unadjusted Langevin step of ``samplers/rules.py`` driven by a
minibatch estimate of the score: nothing here re-derives that rule.
"""

from __future__ import annotations

from ..samplers.rules import langevin_update
from ._base import StochasticGradientMCMC


class SGLD(StochasticGradientMCMC):
    r"""Stochastic gradient Langevin dynamics.

    The update, per parameter tensor, with ``xi ~ N(0, I)``:

    .. math::
        \theta \leftarrow \theta - \tfrac{\eta}{2}\,\nabla\tilde L(\theta) + \sqrt{\eta T}\,\xi,
        \qquad
        \tilde L(\theta) = -\log p(\theta) - \tfrac{N}{n}\sum_{i\in\text{batch}} \log p(x_i\mid\theta).

    ``lr`` is ``eta``. The loss handed to ``backward`` must be ``L~``, the
    minibatch estimate of the full-data negative log posterior: the sum over the
    ``n`` examples of the batch is scaled by ``N / n`` so that its expectation
    over random batches is the full-data sum (build it with
    :func:`diffusion_course.optim.minibatch_loss`). A *mean* loss, as usual in
    deep learning, would sample from a posterior tempered by ``N``.

    With ``h = eta / 2`` and ``score = -grad L~`` this is exactly
    ``langevin_update(theta, score, h, noise)``, ``theta + h score + sqrt(2h) noise``:
    the Euler–Maruyama step of ``d theta = grad log p dt + sqrt(2) dW`` whose
    stationary law is the posterior, as the step size goes to zero.

    Where it departs from the paper:

    * Welling & Teh write the step as ``eps_t / 2`` with noise ``N(0, eps_t)``;
      ``lr`` is that ``eps_t``. Their decaying schedule ``a (b + t)^-gamma`` is
      :class:`diffusion_course.optim.PolynomialDecay`, attached with
      :class:`diffusion_course.optim.ScheduleLR`; a constant ``lr`` gives the
      biased-but-practical constant-step chain (its covariance is inflated by a
      factor ``(1 - eta lambda / 4)^-1`` along each Hessian eigenvalue
      ``lambda`` of a Gaussian posterior, before minibatch noise).
    * ``temperature`` ``T`` scales the noise variance (``T = 1`` is the
      posterior, ``T < 1`` a "cold" posterior). ``T = 0`` removes the noise: the
      update is then exactly gradient descent with step ``eta / 2`` — MAP
      estimation with SGD, the course's baseline.
    * ``grad_clip`` (not in the paper) clamps each gradient component to
      ``[-grad_clip, grad_clip]`` before the update, so a single wild minibatch
      (a gradient of ``1e8``) cannot throw the chain out of the typical set.
      Clipping biases the stationary law wherever it is active.
    * The paper's Metropolis-free chain simply keeps going when it explodes;
      here a non-finite update raises :class:`DivergenceError` and the
      parameters stay at their last finite values.

    Args:
        params: parameters or param groups.
        lr: ``eta > 0``.
        temperature: ``T >= 0`` (default 1).
        grad_clip: ``None`` or ``> 0``.
        generator: ``torch.Generator`` for the noise (default: torch's global one).
    """

    name = "SGLD"

    def __init__(self, params, lr: float, temperature: float = 1.0,
                 grad_clip: float | None = None, generator=None):
        defaults = dict(lr=lr, temperature=temperature, grad_clip=grad_clip)
        super().__init__(params, defaults, generator)

    def _propose(self, p, grad, group, state):
        noise = self._noise(p, group["temperature"])
        ### BEGIN SOLUTION sgld.2
        return langevin_update(p, -grad, 0.5 * group["lr"], noise), {}
        ### END SOLUTION
        #: # TODO(sgld.2): theta - (lr/2) grad + sqrt(lr) noise, through the one Langevin rule.
        #: raise NotImplementedError("sgld.2")


__all__ = ["SGLD"]
