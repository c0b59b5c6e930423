"""Target densities: the protocol every kernel samples from, and test targets.

A target is any object with ``log_prob(x)`` (``x: (..., dim) -> (...)``) and/or
``grad_log_prob(x)`` (the score, ``(..., dim)``). A ``torch.distributions``
distribution qualifies. Targets that compute both from shared work may also
offer ``log_prob_and_grad(x)``; kernels use it when present.

The test targets below carry their ground truth: ``mean``, ``cov`` and
``sample(n, generator)`` where it is exact, and otherwise a note on how it was
obtained. Parameters are stored in float64 and cast to the dtype and device of
the input, so one target serves float32 and float64 chains on any device.
"""

from __future__ import annotations

import abc
import math
from typing import Protocol, runtime_checkable

import torch

# ---------------------------------------------------------------------------
# The protocol and the one place scores are computed


@runtime_checkable
class Target(Protocol):
    """An unnormalized log-density over ``(..., dim)``."""

    def log_prob(self, x: torch.Tensor) -> torch.Tensor: ...


def has_log_prob(target) -> bool:
    """Whether ``target`` can evaluate a log-density (needed by any MH correction)."""
    return callable(getattr(target, "log_prob", None))


def require_log_prob(target, kernel_name: str) -> None:
    """Raise a ``ValueError`` if a kernel with a Metropolis test gets a score-only target."""
    if not has_log_prob(target):
        raise ValueError(f"{kernel_name} needs target.log_prob for its Metropolis correction; "
                         f"{type(target).__name__} only has a score (use ULA or AnnealedLangevin)")


def log_prob_and_score(target, x: torch.Tensor, need_log_prob: bool = True):
    """``(log p(x), grad log p(x))`` for ``x: (chains, dim)``; shapes ``(chains,)``, ``(chains, dim)``.

    Uses ``target.log_prob_and_grad`` or ``target.grad_log_prob`` when present
    (the latter alone when ``need_log_prob`` is false: a score without its
    log-density is cheaper on analytic targets), otherwise autograd on the input
    only (inside a local ``enable_grad`` so it works under ``no_grad``; a model's
    parameters are never touched). The log-prob is ``None`` when
    ``need_log_prob`` is false and it would cost extra.
    """
    both = getattr(target, "log_prob_and_grad", None)
    grad = getattr(target, "grad_log_prob", None)
    if grad is not None and (both is None or not need_log_prob):
        lp = target.log_prob(x) if need_log_prob and has_log_prob(target) else None
        return lp, grad(x)
    if both is not None:
        return both(x)
    with torch.enable_grad():
        xr = x.detach().requires_grad_(True)
        lp = target.log_prob(xr)
        (score,) = torch.autograd.grad(lp.sum(), xr)
    return lp.detach(), score


def score(target, x: torch.Tensor) -> torch.Tensor:
    """``grad log p(x)``, ``(chains, dim)``; see ``log_prob_and_score``."""
    return log_prob_and_score(target, x, need_log_prob=False)[1]


class AnalyticTarget(abc.ABC):
    """A target written as one ``log_prob_and_grad(x, need_log_prob=True)``.

    Subclasses compute the shared work once and return ``(None, score)`` early
    when the log-density is not wanted — which is what a leapfrog's interior
    points ask for. ``log_prob`` and ``grad_log_prob`` follow from it.
    """

    @abc.abstractmethod
    def log_prob_and_grad(self, x: torch.Tensor, need_log_prob: bool = True):
        """``(..., dim) -> (...) or None, (..., dim)``."""

    def log_prob(self, x: torch.Tensor) -> torch.Tensor:
        """``(..., dim) -> (...)``."""
        return self.log_prob_and_grad(x)[0]

    def grad_log_prob(self, x: torch.Tensor) -> torch.Tensor:
        """``(..., dim) -> (..., dim)``."""
        return self.log_prob_and_grad(x, need_log_prob=False)[1]


def _like(t: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    return t.to(dtype=x.dtype, device=x.device)


def _as64(v) -> torch.Tensor:
    if isinstance(v, (list, tuple)) and v and isinstance(v[0], torch.Tensor):
        v = torch.stack([torch.as_tensor(t) for t in v])
    return torch.as_tensor(v, dtype=torch.float64)


# ---------------------------------------------------------------------------
# Gaussians


class Gaussian(AnalyticTarget):
    """N(mean, cov) with exact ground truth. ``mean: (dim,)``, ``cov: (dim, dim)``."""

    def __init__(self, mean, cov):
        self.mean = _as64(mean).reshape(-1)
        self.cov = _as64(cov)
        d = self.mean.numel()
        if self.cov.shape != (d, d):
            raise ValueError(f"cov must have shape ({d}, {d}) to match mean; got {tuple(self.cov.shape)}")
        if not torch.isfinite(self.cov).all():
            raise ValueError("cov must be finite")
        self.cov = 0.5 * (self.cov + self.cov.T)
        try:
            self._chol = torch.linalg.cholesky(self.cov)
        except RuntimeError as err:
            raise ValueError("cov must be symmetric positive definite") from err
        self.precision = torch.cholesky_inverse(self._chol)
        self._log_norm = -0.5 * d * math.log(2 * math.pi) - torch.log(torch.diagonal(self._chol)).sum().item()
        self.dim = d

    def log_prob_and_grad(self, x, need_log_prob: bool = True):
        """Both at once, from one product with the precision. ``x: (..., dim)``."""
        diff = x - _like(self.mean, x)
        pdiff = diff @ _like(self.precision, x)
        if not need_log_prob:
            return None, -pdiff
        return -0.5 * (diff * pdiff).sum(-1) + self._log_norm, -pdiff

    def sample(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """Exact draws, ``(n, dim)`` float64."""
        z = torch.randn(n, self.dim, generator=generator, dtype=torch.float64)
        return self.mean + z @ self._chol.T


class IllConditionedGaussian(Gaussian):
    """A randomly rotated zero-mean Gaussian whose covariance has a given condition number.

    Variances are log-spaced from ``1 / condition_number`` to 1 (six decades for
    the benchmark's 1e6), then rotated by a Haar-random orthogonal matrix drawn
    from ``seed``, so no axis-aligned (diagonal) preconditioner can fix it.
    """

    def __init__(self, dim: int = 100, condition_number: float = 1e6, seed: int = 0):
        if dim < 1:
            raise ValueError(f"dim must be >= 1, got {dim}")
        if not condition_number >= 1:
            raise ValueError(f"condition_number must be >= 1, got {condition_number}")
        g = torch.Generator().manual_seed(seed)
        variances = torch.logspace(-math.log10(condition_number), 0.0, dim, dtype=torch.float64)
        q, r = torch.linalg.qr(torch.randn(dim, dim, generator=g, dtype=torch.float64))
        q = q * torch.sign(torch.diagonal(r))  # Haar measure needs the sign fix
        self.variances, self.rotation = variances, q
        super().__init__(torch.zeros(dim, dtype=torch.float64), (q * variances) @ q.T)


# ---------------------------------------------------------------------------
# Non-Gaussian targets with exact ground truth


class NealsFunnel(AnalyticTarget):
    """Neal's funnel, centered: v ~ N(0, 3^2), x_i | v ~ N(0, exp(v)), i = 1 .. dim-1.

    Coordinate 0 is v. Exact: mean 0, cov diag(9, e^{4.5}, ...), ``sample``.
    The neck (v << 0) needs step sizes far smaller than the mouth: fixed-step
    kernels diverge there, which is the point of this target.
    """

    def __init__(self, dim: int = 10):
        if dim < 2:
            raise ValueError(f"dim must be >= 2 for a funnel, got {dim}")
        self.dim = dim
        self.mean = torch.zeros(dim, dtype=torch.float64)
        self.cov = torch.diag(_as64([9.0] + [math.exp(4.5)] * (dim - 1)))

    def log_prob_and_grad(self, x, need_log_prob: bool = True):
        """``(..., dim) -> (...), (..., dim)``."""
        v, z = x[..., 0], x[..., 1:]
        k = self.dim - 1
        ez = torch.exp(-v)
        sq = (z * z).sum(-1)
        gv = -v / 9.0 - 0.5 * k + 0.5 * sq * ez
        grad = torch.cat([gv.unsqueeze(-1), -z * ez.unsqueeze(-1)], dim=-1)
        if not need_log_prob:
            return None, grad
        lp = -v * v / 18.0 - 0.5 * k * v - 0.5 * sq * ez - 0.5 * self.dim * math.log(2 * math.pi) - math.log(3.0)
        return lp, grad

    def sample(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """Exact draws, ``(n, dim)`` float64."""
        v = 3.0 * torch.randn(n, 1, generator=generator, dtype=torch.float64)
        z = torch.randn(n, self.dim - 1, generator=generator, dtype=torch.float64) * torch.exp(0.5 * v)
        return torch.cat([v, z], dim=-1)


class Rosenbrock(AnalyticTarget):
    """The banana: x1 ~ N(a, 1), x2 | x1 ~ N(x1^2, scale^2), with a = 1, scale = 0.1.

    Exact moments for a = 1: mean (1, 2); Var x1 = 1, Cov = E[x1^3] - 2 = 2,
    Var x2 = Var(x1^2) + scale^2 = 6 + scale^2 (Gaussian moments of N(1, 1)).
    """

    def __init__(self, a: float = 1.0, scale: float = 0.1):
        if scale <= 0:
            raise ValueError(f"scale must be positive, got {scale}")
        self.a, self.scale, self.dim = float(a), float(scale), 2
        m2 = a * a + 1.0
        self.mean = _as64([a, m2])
        cov12 = (a ** 3 + 3 * a) - a * m2
        var2 = (a ** 4 + 6 * a * a + 3) - m2 * m2 + scale * scale
        self.cov = _as64([[1.0, cov12], [cov12, var2]])

    def log_prob_and_grad(self, x, need_log_prob: bool = True):
        """``(..., 2) -> (...), (..., 2)``."""
        x1, x2 = x[..., 0], x[..., 1]
        r = (x2 - x1 * x1) / self.scale
        g2 = -r / self.scale
        g1 = -(x1 - self.a) - 2.0 * x1 * g2
        grad = torch.stack([g1, g2], dim=-1)
        if not need_log_prob:
            return None, grad
        lp = -0.5 * (x1 - self.a) ** 2 - 0.5 * r * r - math.log(2 * math.pi * self.scale)
        return lp, grad

    def sample(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """Exact draws, ``(n, 2)`` float64."""
        x1 = self.a + torch.randn(n, generator=generator, dtype=torch.float64)
        x2 = x1 * x1 + self.scale * torch.randn(n, generator=generator, dtype=torch.float64)
        return torch.stack([x1, x2], dim=-1)


class GaussianMixture(AnalyticTarget):
    """Sum_k w_k N(means[k], covs[k]). ``means: (K, dim)``, ``covs: (K, dim, dim)``, ``weights: (K,)``.

    Exact mean, cov (law of total covariance) and ``sample``.
    """

    def __init__(self, means, covs, weights=None):
        self.means = _as64(means)
        if self.means.dim() != 2:
            raise ValueError(f"means must have shape (K, dim); got {tuple(self.means.shape)}")
        K, d = self.means.shape
        self.covs = _as64(covs)
        if self.covs.shape != (K, d, d):
            raise ValueError(f"covs must have shape ({K}, {d}, {d}); got {tuple(self.covs.shape)}")
        w = torch.full((K,), 1.0 / K, dtype=torch.float64) if weights is None else _as64(weights)
        if w.shape != (K,) or (w < 0).any() or not math.isclose(w.sum().item(), 1.0, rel_tol=1e-9):
            raise ValueError("weights must be K non-negative numbers summing to 1")
        self.weights, self.dim = w, d
        self._chol = torch.linalg.cholesky(self.covs)
        self.precisions = torch.cholesky_inverse(self._chol)
        self._log_norm = (torch.log(w) - 0.5 * d * math.log(2 * math.pi)
                          - torch.log(torch.diagonal(self._chol, dim1=-2, dim2=-1)).sum(-1))
        self.mean = w @ self.means
        second = (w[:, None, None] * (self.covs + self.means[:, :, None] * self.means[:, None, :])).sum(0)
        self.cov = second - torch.outer(self.mean, self.mean)

    @classmethod
    def ring(cls, num_modes: int = 8, radius: float = 4.0 / math.sqrt(2), std: float = 0.5 / math.sqrt(2)):
        """Equal-weight modes on a circle (FFJORD's 8 Gaussians by default)."""
        angles = 2 * math.pi * torch.arange(num_modes, dtype=torch.float64) / num_modes
        means = radius * torch.stack([torch.cos(angles), torch.sin(angles)], dim=-1)
        covs = (std * std) * torch.eye(2, dtype=torch.float64).expand(num_modes, 2, 2)
        return cls(means, covs)

    def component_log_probs(self, x):
        """``(..., dim) -> (..., K)``: log w_k N(x; m_k, C_k)."""
        diff = x.unsqueeze(-2) - _like(self.means, x)  # (..., K, d)
        pdiff = torch.einsum("...kd,kde->...ke", diff, _like(self.precisions, x))
        return -0.5 * (diff * pdiff).sum(-1) + _like(self._log_norm, x), pdiff

    def log_prob_and_grad(self, x, need_log_prob: bool = True):
        """``(..., dim) -> (...), (..., dim)``."""
        comp, pdiff = self.component_log_probs(x)
        resp = torch.softmax(comp, dim=-1)  # posterior responsibilities
        grad = -(resp.unsqueeze(-1) * pdiff).sum(-2)
        return (torch.logsumexp(comp, dim=-1) if need_log_prob else None), grad

    def log_prob(self, x):
        return torch.logsumexp(self.component_log_probs(x)[0], dim=-1)

    def sample(self, n: int, generator: torch.Generator | None = None, return_labels: bool = False):
        """Exact draws ``(n, dim)`` float64 (and their component labels ``(n,)``)."""
        k = torch.multinomial(self.weights, n, replacement=True, generator=generator)
        z = torch.randn(n, self.dim, 1, generator=generator, dtype=torch.float64)
        x = self.means[k] + (self._chol[k] @ z).squeeze(-1)
        return (x, k) if return_labels else x


class BayesianLogisticRegression(AnalyticTarget):
    """Posterior over weights w: w ~ N(0, prior_scale^2 I), y_i ~ Bernoulli(sigmoid(x_i . w)).

    ``X: (rows, features)``, ``y: (rows,)`` in {0, 1}. No closed-form posterior:
    ``true_weights`` (for synthetic data) is the generating vector, and the
    benchmark's reference moments come from a long, converged HMC run (R-hat,
    ESS reported with them).
    """

    def __init__(self, X, y, prior_scale: float = 1.0):
        self.X = _as64(X)
        self.y = _as64(y)
        if self.X.dim() != 2 or self.y.shape != (self.X.shape[0],):
            raise ValueError(f"X must be (rows, features) and y (rows,); got {tuple(self.X.shape)} "
                             f"and {tuple(self.y.shape)}")
        if not ((self.y == 0) | (self.y == 1)).all():
            raise ValueError("y must contain only 0 and 1")
        if prior_scale <= 0:
            raise ValueError(f"prior_scale must be positive, got {prior_scale}")
        self.prior_scale, self.dim = float(prior_scale), self.X.shape[1]
        self.true_weights = None

    @classmethod
    def synthetic(cls, num_rows: int = 1000, num_features: int = 25, seed: int = 0,
                  prior_scale: float = 1.0):
        """The benchmark's data set: standard-normal features, weights from the prior."""
        g = torch.Generator().manual_seed(seed)
        X = torch.randn(num_rows, num_features, generator=g, dtype=torch.float64)
        w = prior_scale * torch.randn(num_features, generator=g, dtype=torch.float64)
        y = torch.bernoulli(torch.sigmoid(X @ w), generator=g)
        target = cls(X, y, prior_scale)
        target.true_weights = w
        return target

    def log_prob_and_grad(self, w, need_log_prob: bool = True):
        """``(..., features) -> (...), (..., features)``; one matmul shared by both."""
        X, y = _like(self.X, w), _like(self.y, w)
        logits = w @ X.T
        inv_var = 1.0 / self.prior_scale ** 2
        grad = (y - torch.sigmoid(logits)) @ X - inv_var * w
        if not need_log_prob:
            return None, grad
        lp = (y * logits - torch.nn.functional.softplus(logits)).sum(-1) - 0.5 * inv_var * (w * w).sum(-1)
        return lp, grad


__all__ = [
    "Target",
    "AnalyticTarget",
    "log_prob_and_score",
    "score",
    "has_log_prob",
    "require_log_prob",
    "Gaussian",
    "IllConditionedGaussian",
    "NealsFunnel",
    "Rosenbrock",
    "GaussianMixture",
    "BayesianLogisticRegression",
]
