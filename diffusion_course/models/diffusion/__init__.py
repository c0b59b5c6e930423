"""Variational diffusion models: schedules, the fixed encoder, losses, samplers, DDPM and VDM.

Read in this order: ``schedules`` (how much noise at each time, the one index
convention), ``process`` (forward process, posterior, parameterisations),
``losses`` (the simple loss, the ELBO's three terms, the continuous VDM ELBO),
``grids`` and ``sampling`` (DDPM, DDIM, Heun, DPM-Solver++(2M)), ``exact``
(Gaussian mixtures with an exact noised score), then ``base`` (what the two models
share) and the models ``ddpm`` and ``vdm``.
"""

from .ddpm import DDPM, DDPMConfig
from .exact import ExactMixtureModel, GaussianMixture, anisotropic_mixture, ring_mixture
from .grids import SPACINGS, time_grid
from .losses import bits_per_dim, elbo_terms, simple_loss, vdm_terms
from .process import convert, from_x0_eps, q_posterior, q_sample, to_x0_eps
from .sampling import (
    SAMPLERS,
    ddim_sample,
    ddim_step,
    ddpm_sample,
    ddpm_step,
    dpmpp_2m_sample,
    heun_sample,
)
from .schedules import (
    ContinuousSchedule,
    DiscreteSchedule,
    LearnedGamma,
    LinearGamma,
    cosine_schedule,
    linear_schedule,
)
from .vdm import VDM, VDMConfig

__all__ = [
    "DDPM", "DDPMConfig", "VDM", "VDMConfig", "simple_loss", "elbo_terms", "vdm_terms",
    "bits_per_dim",
    "DiscreteSchedule", "linear_schedule", "cosine_schedule", "ContinuousSchedule",
    "LinearGamma", "LearnedGamma", "q_sample", "q_posterior", "to_x0_eps", "from_x0_eps",
    "convert", "SPACINGS", "time_grid", "ddpm_sample", "ddim_sample", "heun_sample",
    "dpmpp_2m_sample", "ddpm_step", "ddim_step", "SAMPLERS", "GaussianMixture", "ExactMixtureModel", "ring_mixture",
    "anisotropic_mixture",
]
