"""Score-based generative models (Song & Ermon 2019, 2020; Song et al. 2021) on the shared core.

Read in this order: ``sde`` (VP, sub-VP and VE SDEs as data), ``sampling``
(reverse SDE with the core's Euler–Maruyama step, reverse-diffusion and
ancestral predictors, predictor–corrector with the core's Langevin rule),
``ode`` (the probability-flow ODE: Euler, Heun, adaptive dopri5),
``likelihood`` (exact log-likelihood and bits/dim through the ODE), ``ncsn``
(annealed Langevin with the core's ``AnnealedLangevin``), ``losses`` (denoising
and sliced score matching) and ``model`` (the trainable ``ScoreModel``).
Conversions between eps, x0, v and the score are those of
``diffusion_course.models.parameterisation``, shared with ``models/diffusion``.
"""

from .likelihood import bits_per_dim, divergence, ode_log_likelihood
from .losses import dsm_loss, sample_times, ssm_loss
from .model import ScoreConfig, ScoreModel
from .ncsn import (NoiseConditionalScore, annealed_langevin_sample, geometric_sigmas,
                   sigma_max_from_data, ve_prior_kl, ve_sigma_max)
from .ode import pf_ode_sample, pf_velocity
from .sampling import (ScoreFn, ancestral_sample, pc_sample, reverse_diffusion_sample,
                       reverse_sde_sample, tweedie_x0)
from .sde import SDE, SDES, SubVPSDE, VESDE, VPSDE, make_sde

__all__ = [
    "SDE", "VPSDE", "SubVPSDE", "VESDE", "SDES", "make_sde",
    "ScoreFn", "tweedie_x0", "reverse_sde_sample", "reverse_diffusion_sample",
    "ancestral_sample", "pc_sample", "pf_ode_sample", "pf_velocity",
    "divergence", "ode_log_likelihood", "bits_per_dim",
    "sigma_max_from_data", "ve_prior_kl", "ve_sigma_max", "geometric_sigmas", "NoiseConditionalScore",
    "annealed_langevin_sample",
    "sample_times", "dsm_loss", "ssm_loss",
    "ScoreConfig", "ScoreModel",
]
