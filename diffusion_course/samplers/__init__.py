"""The shared MCMC core: targets, kernels, integrators, adaptation, diagnostics.

Every other package samples through here (SGLD, the EBM's negatives, score
models, the renderer's MCMC integrators). Kernels are batched over chains:
``x: (chains, dim)``: random-walk MH, ULA, MALA, annealed Langevin, HMC (whose
defaults tune themselves), NUTS, ChEES-HMC, and replica exchange around any of
them. Problems of a finished run come as ``SamplerWarning``.
"""

from . import diagnostics, integrators, problems, rules, targets, tempering, trajectory
from .adaptation import (DualAveraging, MassMatrixEstimator, compose_step,
                         find_reasonable_step_size, stan_windows)
from .base import Info, NonFiniteStartError, State, UnsupportedDtypeError
from .chees import ChEESHMC
from .diagnostics import acceptance_rate, divergence_count, ess, mcse_mean, rhat, summary
from .hmc import HMC, Metric, MetricPrecisionError, MetricSizeError, hmc_proposal
from .integrators import brownian_motion, euler_maruyama, leapfrog
from .langevin import (MALA, ULA, AnnealedLangevin, AnnealingSchedule, geometric_temperatures,
                       noise_levels)
from .mh import GaussianRandomWalk, MetropolisHastings, RandomWalkMH
from .nuts import NUTS
from .posteriordb import load_posterior
from .rules import langevin_update, metropolis_accept, metropolis_log_ratio, select
from .problems import SamplerWarning
from .sampling import Adaptation, SampleResult, sample
from .tempering import ReplicaExchange

__all__ = [
    "sample", "SampleResult", "Adaptation",
    "RandomWalkMH", "MetropolisHastings", "GaussianRandomWalk", "ULA", "MALA", "AnnealedLangevin",
    "HMC", "NUTS", "ChEESHMC", "ReplicaExchange", "SamplerWarning", "NonFiniteStartError",
    "UnsupportedDtypeError", "MetricPrecisionError", "MetricSizeError",
    "AnnealingSchedule", "geometric_temperatures", "noise_levels",
    "State", "Info", "Metric", "hmc_proposal",
    "DualAveraging", "MassMatrixEstimator", "find_reasonable_step_size", "compose_step",
    "stan_windows",
    "brownian_motion", "euler_maruyama", "leapfrog",
    "langevin_update", "metropolis_accept", "metropolis_log_ratio", "select",
    "ess", "rhat", "mcse_mean", "acceptance_rate", "divergence_count", "summary",
    "load_posterior",
    "diagnostics", "integrators", "problems", "rules", "targets", "tempering", "trajectory",
]
