"""Bayesian inference with stochastic-gradient MCMC: posterior collection from an
optimizer run, posterior-predictive averaging, and the course's worked problems.

Worked problems (each a module with a config dataclass and ``run(cfg, out_dir)``):
``mixture`` (Welling & Teh's bimodal posterior), ``linreg`` (conjugate
regression, the constant-step covariance inflation), ``bnn`` (a Bayesian MLP on
digits with calibration), ``wells`` (escaping local minima). Run one with
``python scripts/sgld.py --config configs/sgld_<name>.yaml``.
"""

from .collect import PosteriorTrace, collect
from .predictive import (
    classification_metrics,
    ensemble_log_probs,
    expected_calibration_error,
    predictive_log_probs,
    reliability,
)

__all__ = ["PosteriorTrace", "collect", "predictive_log_probs", "ensemble_log_probs",
           "reliability", "expected_calibration_error", "classification_metrics"]
