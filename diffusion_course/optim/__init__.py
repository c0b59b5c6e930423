"""MCMC in optimization: SGLD, pSGLD and SGHMC as ``torch.optim`` optimizers.

Each optimizer samples the posterior whose negative log density is the loss
it is given, ``L~`` of :func:`minibatch_loss`; at ``temperature=0`` each one
reduces to its plain optimizer (gradient descent, SGD with momentum), which is
how the course compares MAP estimation with posterior sampling. Update rules
come from ``diffusion_course.samplers.rules``.
"""

from ._base import DivergenceError
from .loss import minibatch_loss
from .psgld import pSGLD
from .schedules import ConstantStep, PolynomialDecay, ScheduleLR
from .sghmc import SGHMC
from .sgld import SGLD

__all__ = ["SGLD", "pSGLD", "SGHMC", "DivergenceError", "minibatch_loss",
           "ConstantStep", "PolynomialDecay", "ScheduleLR"]
