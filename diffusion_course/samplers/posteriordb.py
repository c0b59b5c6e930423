"""Posteriors from posteriordb with reference draws, as batched torch targets.

Four models whose data and reference draws are copied under
``samplers/data/posteriordb/`` (see the README there for source commit and
license): ``eight_schools-eight_schools_noncentered``, ``kidiq-kidscore_momiq``,
``sblrc-blr`` and ``arK-arK``. Each loads, with ``load_posterior(name)``, as a
target over an unconstrained space (positive scales sampled as ``log sigma``,
with the log-Jacobian ``log sigma`` added) offering ``log_prob``,
``grad_log_prob`` and ``log_prob_and_grad`` on ``x: (..., dim)``, and carries
the reference posterior (Stan NUTS, 10 chains x 1000 draws) in the
constrained space through ``constrain``, ``param_names``,
``reference_draws()``, ``reference_mean`` and ``reference_sd``.

Log densities are written in full, normalizing constants of every
distribution included (Stan drops them; it changes nothing but makes the
values checkable against ``scipy.stats``). A flat prior contributes 0.
The gradients are written by hand (each model is a Gaussian linear model
with a scale parameter) and tested against autograd.
"""

from __future__ import annotations

import abc
import json
import math
from functools import cached_property
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

__all__ = ["Posterior", "LinearRegressionPosterior", "EightSchoolsNoncentered", "POSTERIORS",
           "load_posterior", "DATA_DIR"]

DATA_DIR = Path(__file__).resolve().parent / "data" / "posteriordb"
_LOG_2PI = math.log(2.0 * math.pi)

# ---------------------------------------------------------------------------
# Pieces of log densities, in the unconstrained coordinate l = log(scale)


def _normal_log_pdf(x, sd: float):
    """log N(x | 0, sd^2) elementwise."""
    return -0.5 * _LOG_2PI - math.log(sd) - 0.5 * (x / sd) ** 2


def _scale_prior(l: torch.Tensor, kind: str, scale: float, need_log_prob: bool = True):
    """log p(sigma) + log |d sigma / d l| (``None`` unless needed) and its l-derivative, sigma = exp(l).

    ``l: (...)``. half_cauchy: p(sigma) = 2 / (pi A (1 + (sigma/A)^2)); log(1 + (sigma/A)^2)
    is softplus(2 (l - log A)), stable for any l. half_normal: p(sigma) =
    2 N(sigma | 0, S^2). The Jacobian term log sigma = l adds 1 to the derivative.
    """
    if kind == "half_cauchy":
        u = 2.0 * (l - math.log(scale))
        lp = math.log(2.0 / (math.pi * scale)) - F.softplus(u) + l if need_log_prob else None
        return lp, 1.0 - 2.0 * torch.sigmoid(u)
    if kind == "half_normal":
        s2 = torch.exp(2.0 * l) / scale**2
        lp = math.log(2.0) - 0.5 * _LOG_2PI - math.log(scale) - 0.5 * s2 + l if need_log_prob else None
        return lp, 1.0 - s2
    raise ValueError(f"unknown scale prior {kind!r}")


def _normal_lik(residual: torch.Tensor, l: torch.Tensor, need_log_prob: bool = True):
    """sum_n log N(r_n | 0, exp(l)^2) (``None`` unless needed) and its derivatives in r and l.

    ``residual: (..., N)``.
    """
    n = residual.shape[-1]
    inv_var = torch.exp(-2.0 * l)
    ss = residual.square().sum(-1)
    lp = -0.5 * n * _LOG_2PI - n * l - 0.5 * ss * inv_var if need_log_prob else None
    return lp, -residual * inv_var[..., None], ss * inv_var - n


def _load_json(path: Path):
    with open(path, encoding="utf-8") as f:
        return json.load(f)


# ---------------------------------------------------------------------------
# The shared interface


class Posterior(abc.ABC):
    """A posteriordb posterior: unconstrained target plus constrained reference draws.

    Subclasses set ``name``, ``dim``, ``unconstrained_names``, ``param_names``
    and implement ``log_prob_and_grad`` and ``constrain``.
    """

    name: str
    dim: int
    unconstrained_names: list[str]
    param_names: list[str]

    @abc.abstractmethod
    def log_prob_and_grad(self, x: torch.Tensor, need_log_prob: bool = True):
        """``(..., dim) -> (...), (..., dim)``: log density (``None`` unless needed) and its gradient."""

    @abc.abstractmethod
    def constrain(self, x: torch.Tensor) -> torch.Tensor:
        """``(..., dim) -> (..., len(param_names))``: the quantities of the reference draws."""

    def log_prob(self, x: torch.Tensor) -> torch.Tensor:
        """Unnormalized log posterior density in the unconstrained space, ``(..., dim) -> (...)``."""
        return self.log_prob_and_grad(x)[0]

    def grad_log_prob(self, x: torch.Tensor) -> torch.Tensor:
        """Its gradient, ``(..., dim) -> (..., dim)``."""
        return self.log_prob_and_grad(x, need_log_prob=False)[1]

    def _check(self, x: torch.Tensor) -> None:
        if x.shape[-1:] != (self.dim,):
            raise ValueError(f"x must have shape (..., {self.dim}) for {self.name}, "
                             f"got {tuple(x.shape)}")

    # -- reference posterior ------------------------------------------------

    @property
    def folder(self) -> Path:
        return DATA_DIR / self.name

    @cached_property
    def _reference(self) -> dict[str, np.ndarray]:
        chains = _load_json(self.folder / "reference_draws.json")
        # posteriordb stores a list of chains, each {name: draws}; ours is (draws, chains).
        return {k: np.stack([np.asarray(c[k], dtype=np.float64) for c in chains], axis=1)
                for k in self.param_names}

    def reference_draws(self) -> dict[str, np.ndarray]:
        """Reference draws in the constrained space: ``{name: (num_draws, num_chains)}``."""
        return {k: v.copy() for k, v in self._reference.items()}

    def reference_array(self) -> np.ndarray:
        """The same as one array ``(num_draws, num_chains, len(param_names))``."""
        return np.stack([self._reference[k] for k in self.param_names], axis=-1)

    @property
    def reference_mean(self) -> np.ndarray:
        """``(len(param_names),)`` posterior means from the reference draws."""
        return self.reference_array().reshape(-1, len(self.param_names)).mean(0)

    @property
    def reference_sd(self) -> np.ndarray:
        """``(len(param_names),)`` posterior standard deviations (ddof 1)."""
        return self.reference_array().reshape(-1, len(self.param_names)).std(0, ddof=1)

    def reference_info(self) -> dict:
        """How the reference draws were made and their diagnostics (posteriordb's record)."""
        return _load_json(self.folder / "reference_info.json")

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r}, dim={self.dim})"


# ---------------------------------------------------------------------------
# Gaussian linear models with a scale: kidiq, sblrc-blr, arK


class LinearRegressionPosterior(Posterior):
    """y ~ N(Z w, sigma^2 I), w_d ~ N(0, weight_sd^2) (flat if ``None``), sigma ~ scale prior.

    Unconstrained ``x = (w, log sigma)``, ``dim = Z.shape[1] + 1``.

    Args:
        name: posteriordb name.
        Z: ``(N, p)`` design matrix, y: ``(N,)``.
        weight_names: the ``p`` names of w; ``sigma`` is the last parameter.
        weight_sd: prior sd of each weight, or ``None`` for a flat prior.
        scale_prior: ``("half_cauchy", A)`` or ``("half_normal", S)``.
    """

    def __init__(self, name, Z, y, weight_names, weight_sd, scale_prior):
        self.name = name
        self.Z = torch.as_tensor(Z, dtype=torch.float64)
        self.y = torch.as_tensor(y, dtype=torch.float64)
        if self.Z.ndim != 2 or self.y.shape != (self.Z.shape[0],):
            raise ValueError(f"Z must be (N, p) and y (N,); got {tuple(self.Z.shape)}, "
                             f"{tuple(self.y.shape)}")
        self.weight_sd = weight_sd
        self.scale_prior = scale_prior
        self.dim = self.Z.shape[1] + 1
        self.param_names = list(weight_names) + ["sigma"]
        self.unconstrained_names = list(weight_names) + ["log_sigma"]

    def log_prob_and_grad(self, x: torch.Tensor, need_log_prob: bool = True):
        """``(..., dim) -> (...), (..., dim)``; one product with Z serves both."""
        self._check(x)
        Z, y = self.Z.to(x), self.y.to(x)
        w, l = x[..., :-1], x[..., -1]
        lik, d_residual, d_l = _normal_lik(y - w @ Z.T, l, need_log_prob)
        prior_l, d_prior_l = _scale_prior(l, *self.scale_prior, need_log_prob)
        grad_w = -d_residual @ Z  # the residual is y - Z w
        if self.weight_sd is not None:
            grad_w = grad_w - w / self.weight_sd**2
        grad = torch.cat([grad_w, (d_l + d_prior_l)[..., None]], dim=-1)
        if not need_log_prob:
            return None, grad
        lp = lik + prior_l
        if self.weight_sd is not None:
            lp = lp + _normal_log_pdf(w, self.weight_sd).sum(-1)
        return lp, grad

    def constrain(self, x: torch.Tensor) -> torch.Tensor:
        """``(..., dim) -> (..., dim)``: (w, sigma)."""
        self._check(x)
        return torch.cat([x[..., :-1], torch.exp(x[..., -1:])], dim=-1)


def _kidiq(name: str) -> LinearRegressionPosterior:
    """kid_score ~ N(beta_1 + beta_2 mom_iq, sigma), flat beta, sigma ~ HalfCauchy(0, 2.5)."""
    d = _load_json(DATA_DIR / name / "data.json")
    mom_iq = torch.tensor(d["mom_iq"], dtype=torch.float64)
    Z = torch.stack([torch.ones_like(mom_iq), mom_iq], dim=1)
    return LinearRegressionPosterior(name, Z, d["kid_score"], ["beta[1]", "beta[2]"], None,
                                     ("half_cauchy", 2.5))


def _blr(name: str) -> LinearRegressionPosterior:
    """y ~ N(X beta, sigma), beta_d ~ N(0, 10), sigma ~ HalfNormal(0, 10)."""
    d = _load_json(DATA_DIR / name / "data.json")
    names = [f"beta[{i + 1}]" for i in range(d["D"])]
    return LinearRegressionPosterior(name, d["X"], d["y"], names, 10.0, ("half_normal", 10.0))


def _ark(name: str) -> LinearRegressionPosterior:
    """y_t ~ N(alpha + sum_k beta_k y_{t-k}, sigma), t > K; alpha, beta ~ N(0, 10), sigma ~ HalfCauchy(0, 2.5)."""
    d = _load_json(DATA_DIR / name / "data.json")
    y, lags = torch.tensor(d["y"], dtype=torch.float64), int(d["K"])
    # Row t (0-based, t >= K): [1, y_{t-1}, ..., y_{t-K}]; the first K values are conditioned on.
    columns = [torch.ones(len(y) - lags, dtype=torch.float64)]
    columns += [y[lags - k:len(y) - k] for k in range(1, lags + 1)]
    names = ["alpha"] + [f"beta[{k}]" for k in range(1, lags + 1)]
    return LinearRegressionPosterior(name, torch.stack(columns, 1), y[lags:], names, 10.0,
                                     ("half_cauchy", 2.5))


# ---------------------------------------------------------------------------
# Eight schools, non-centered


class EightSchoolsNoncentered(Posterior):
    """theta_j = mu + tau * theta_trans_j, y_j ~ N(theta_j, sigma_j).

    Priors: theta_trans_j ~ N(0, 1), mu ~ N(0, 5), tau ~ HalfCauchy(0, 5).
    Unconstrained ``x = (theta_trans_1..J, mu, log tau)``; the reference draws
    are of ``(theta_1..J, mu, tau)``.
    """

    def __init__(self, name: str = "eight_schools-eight_schools_noncentered"):
        d = _load_json(DATA_DIR / name / "data.json")
        self.name = name
        self.y = torch.tensor(d["y"], dtype=torch.float64)
        self.sigma = torch.tensor(d["sigma"], dtype=torch.float64)
        self.num_schools = int(d["J"])
        self.dim = self.num_schools + 2
        schools = range(1, self.num_schools + 1)
        self.param_names = [f"theta[{j}]" for j in schools] + ["mu", "tau"]
        self.unconstrained_names = [f"theta_trans[{j}]" for j in schools] + ["mu", "log_tau"]

    def log_prob_and_grad(self, x: torch.Tensor, need_log_prob: bool = True):
        """``(..., 10) -> (...), (..., 10)``."""
        self._check(x)
        y, sigma = self.y.to(x), self.sigma.to(x)
        z, mu, l = x[..., :-2], x[..., -2], x[..., -1]
        tau = torch.exp(l)
        theta = mu[..., None] + tau[..., None] * z
        # Weighted residual r_j / sigma_j^2 is d log N(y_j | theta_j, sigma_j) / d theta_j.
        pull = (y - theta) / sigma**2
        prior_tau, d_prior_l = _scale_prior(l, "half_cauchy", 5.0, need_log_prob)
        grad_z = tau[..., None] * pull - z
        grad_mu = pull.sum(-1) - mu / 25.0
        grad_l = tau * (pull * z).sum(-1) + d_prior_l
        grad = torch.cat([grad_z, grad_mu[..., None], grad_l[..., None]], dim=-1)
        if not need_log_prob:
            return None, grad
        lik = (-0.5 * _LOG_2PI - torch.log(sigma) - 0.5 * ((y - theta) / sigma) ** 2).sum(-1)
        lp = lik + _normal_log_pdf(z, 1.0).sum(-1) + _normal_log_pdf(mu, 5.0) + prior_tau
        return lp, grad

    def constrain(self, x: torch.Tensor) -> torch.Tensor:
        """``(..., 10) -> (..., 10)``: (theta_1..J, mu, tau)."""
        self._check(x)
        mu, tau = x[..., -2:-1], torch.exp(x[..., -1:])
        return torch.cat([mu + tau * x[..., :-2], mu, tau], dim=-1)


# ---------------------------------------------------------------------------
# Public API

POSTERIORS = {
    "eight_schools-eight_schools_noncentered": EightSchoolsNoncentered,
    "kidiq-kidscore_momiq": _kidiq,
    "sblrc-blr": _blr,
    "arK-arK": _ark,
}


def load_posterior(name: str) -> Posterior:
    """Load a posterior by its posteriordb name (``"data-model"``) or model name alone.

    ``load_posterior("eight_schools-eight_schools_noncentered")`` and
    ``load_posterior("eight_schools_noncentered")`` are the same target.
    Available: the keys of ``POSTERIORS``.
    """
    full = name if name in POSTERIORS else {k.split("-", 1)[1]: k for k in POSTERIORS}.get(name)
    if full is None:
        raise ValueError(f"unknown posterior name {name!r}; available: {sorted(POSTERIORS)}")
    if not (DATA_DIR / full).is_dir():
        raise ValueError(f"posterior {full!r} has no data folder at {DATA_DIR / full}")
    return POSTERIORS[full](full)
