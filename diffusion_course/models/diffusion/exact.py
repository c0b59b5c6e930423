"""Gaussian mixtures and their exact noised scores: a diffusion model with no training.

If ``x_0 ~ sum_k w_k N(m_k, C_k)`` then ``x_t = alpha x_0 + sigma eps`` is again
a mixture, ``sum_k w_k N(alpha m_k, alpha^2 C_k + sigma^2 I)``, whose score has
a closed form. So ``eps*(x_t, t) = -sigma grad log p_t(x_t)`` is the *exact*
minimiser of the simple loss, and any error a sampler makes with it is the
sampler's own (discretisation and arithmetic), not the network's.

All arithmetic here is float64 (each covariance is diagonalised once); the
output is cast to the input's dtype.
"""

from __future__ import annotations

import math

import torch

from .process import PREDICTIONS, from_x0_eps

# ---------------------------------------------------------------------------
# The mixture


class GaussianMixture:
    """``sum_k w_k N(m_k, C_k)`` in ``dim`` dimensions.

    Args:
        weights: ``(K,)``, positive (normalised here).
        means: ``(K, dim)``.
        covs: ``(K, dim, dim)`` symmetric positive definite, or ``(K, dim)``
            diagonal variances, or ``(K,)`` isotropic variances.
    """

    def __init__(self, weights, means, covs):
        w = torch.as_tensor(weights, dtype=torch.float64).cpu()
        m = torch.as_tensor(means, dtype=torch.float64).cpu()
        c = torch.as_tensor(covs, dtype=torch.float64).cpu()
        if m.dim() != 2:
            raise ValueError("means: must have shape (K, dim)")
        K, dim = m.shape
        if w.shape != (K,) or not torch.all(w > 0):
            raise ValueError("weights: must be (K,) and positive")
        if c.shape == (K,):
            c = c[:, None, None] * torch.eye(dim, dtype=torch.float64)
        elif c.shape == (K, dim):
            c = torch.diag_embed(c)
        if c.shape != (K, dim, dim):
            raise ValueError("covs: must be (K, dim, dim), (K, dim) or (K,)")
        evals, evecs = torch.linalg.eigh(0.5 * (c + c.transpose(1, 2)))
        if not torch.all(evals > 0):
            raise ValueError("covs: every covariance must be positive definite")
        self.weights = w / w.sum()
        self.means, self.covs = m, c
        self.evals, self.evecs = evals, evecs               # C_k = U diag(l) U^T
        self.num_modes, self.dim = K, dim

    @property
    def mean(self) -> torch.Tensor:
        """``(dim,)``: ``sum_k w_k m_k``."""
        return self.weights @ self.means

    @property
    def cov(self) -> torch.Tensor:
        """``(dim, dim)``: law of total covariance."""
        mean = self.mean
        d = self.means - mean
        return (self.weights[:, None, None] * (self.covs + d[:, :, None] * d[:, None, :])).sum(0)

    def sample(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """``(n, dim)`` float64 exact draws (component, then Gaussian)."""
        k = torch.multinomial(self.weights, n, replacement=True, generator=generator)
        z = torch.randn(n, self.dim, dtype=torch.float64, generator=generator)
        scale = self.evecs[k] * self.evals[k].sqrt()[:, None, :]
        return self.means[k] + torch.einsum("nij,nj->ni", scale, z)

    def _noised_terms(self, x: torch.Tensor, alpha: torch.Tensor, sigma: torch.Tensor):
        """Per-component log-densities ``(batch, K)`` and projected residuals of ``p_t``."""
        a = alpha.reshape(-1, 1, 1)
        variances = a ** 2 * self.evals.to(x.device) + sigma.reshape(-1, 1, 1) ** 2  # (B, K, D)
        resid = x[:, None, :] - a * self.means.to(x.device)                          # (B, K, D)
        proj = torch.einsum("bkd,kde->bke", resid, self.evecs.to(x.device))          # U^T r
        log_comp = (-0.5 * (proj ** 2 / variances).sum(-1) - 0.5 * torch.log(variances).sum(-1)
                    - 0.5 * self.dim * math.log(2 * math.pi)
                    + torch.log(self.weights.to(x.device)))
        return log_comp, proj, variances

    def noised_log_prob(self, x: torch.Tensor, alpha, sigma) -> torch.Tensor:
        """``log p_t(x)`` of ``alpha x_0 + sigma eps``; x ``(batch, dim)``, alpha/sigma ``(batch,)``."""
        x, alpha, sigma = _as64(x, alpha, sigma)
        return torch.logsumexp(self._noised_terms(x, alpha, sigma)[0], dim=1)

    def noised_score(self, x: torch.Tensor, alpha, sigma) -> torch.Tensor:
        """``grad log p_t(x)``, ``(batch, dim)`` float64.

        ``-sum_k r_k(x) (alpha^2 C_k + sigma^2 I)^{-1} (x - alpha m_k)``, with the
        responsibilities ``r_k`` from a log-sum-exp, so far-away ``x`` (|x| = 1e4)
        stays finite.
        """
        x, alpha, sigma = _as64(x, alpha, sigma)
        if x.shape[0] > 1 and bool((alpha == alpha[0]).all() and (sigma == sigma[0]).all()):
            return self._score_one_time(x, float(alpha[0]), float(sigma[0]))
        log_comp, proj, variances = self._noised_terms(x, alpha, sigma)
        resp = torch.softmax(log_comp, dim=1)                                         # (B, K)
        scaled = proj / variances                                                     # (B, K, D)
        back = torch.einsum("bke,kde->bkd", scaled, self.evecs.to(x.device))          # U (.)
        return -(resp[:, :, None] * back).sum(1)

    def _score_one_time(self, x: torch.Tensor, alpha: float, sigma: float) -> torch.Tensor:
        """``noised_score`` when every row shares one ``(alpha, sigma)``: what samplers ask.

        The variances are then ``(K, D)`` rather than ``(B, K, D)`` and both rotations
        become one matrix product each over the stacked eigenvectors (3-4x faster
        at B = 20,000 in 16-D); same arithmetic, float64 round-off apart.
        """
        K, D = self.num_modes, self.dim
        if getattr(self, "_stacked", None) is None or self._stacked[0].device != x.device:
            u = self.evecs.to(x.device)
            u_cat = u.permute(1, 0, 2).reshape(D, K * D).contiguous()        # (D, K*E)
            um = torch.einsum("kd,kde->ke", self.means.to(x.device), u).reshape(K * D)
            self._stacked = (u_cat, um, torch.log(self.weights.to(x.device)),
                             self.evals.to(x.device))
        u_cat, um, log_w, evals = self._stacked
        variances = alpha * alpha * evals + sigma * sigma                            # (K, D)
        proj = torch.addmm(um * -alpha, x, u_cat).view(-1, K, D)                     # U^T (x - a m)
        scaled = proj / variances
        log_comp = -0.5 * (proj * scaled).sum(-1) + (log_w - 0.5 * torch.log(variances).sum(-1))
        resp = torch.softmax(log_comp, dim=1)                                        # (B, K)
        return -((resp[:, :, None] * scaled).view(-1, K * D) @ u_cat.T)

    def log_prob(self, x: torch.Tensor) -> torch.Tensor:
        """Data log-density ``(..., dim) -> (...)``, float64."""
        flat = x.reshape(-1, self.dim).double()
        one = torch.ones(flat.shape[0], dtype=torch.float64, device=flat.device)
        return self.noised_log_prob(flat, one, 0 * one).reshape(x.shape[:-1])

    def assign(self, x: torch.Tensor) -> torch.Tensor:
        """Most responsible component of each point, ``(n, dim) -> (n,)`` long."""
        x = x.double()
        one = torch.ones(x.shape[0], dtype=torch.float64, device=x.device)
        return self._noised_terms(x, one, 0 * one)[0].argmax(1)

    def mode_weight_error(self, x: torch.Tensor) -> float:
        """Total variation ``0.5 sum_k |w_hat_k - w_k|`` between assigned and true weights."""
        counts = torch.bincount(self.assign(x).cpu(), minlength=self.num_modes).double()
        return 0.5 * float((counts / counts.sum() - self.weights).abs().sum())


def _as64(x, alpha, sigma):
    x = torch.as_tensor(x).double()
    alpha = torch.as_tensor(alpha, device=x.device).double().expand(x.shape[0])
    sigma = torch.as_tensor(sigma, device=x.device).double().expand(x.shape[0])
    return x, alpha, sigma


# ---------------------------------------------------------------------------
# The exact model


class ExactMixtureModel:
    """The exact ``model(x_t, t)`` of a Gaussian-mixture data distribution.

    Args:
        mixture: a ``GaussianMixture``.
        schedule: the schedule whose times ``t`` the model receives.
        prediction: what to return: ``"eps"`` (default), ``"x0"``, ``"v"`` or ``"score"``.
    Call:
        ``x_t (batch, dim)``, ``t (batch,)`` -> ``(batch, dim)`` in ``x_t``'s dtype.
    """

    def __init__(self, mixture: GaussianMixture, schedule, prediction: str = "eps"):
        if prediction not in PREDICTIONS:
            raise ValueError(f"prediction: must be one of {PREDICTIONS}, got {prediction!r}")
        self.mixture, self.schedule, self.prediction = mixture, schedule, prediction
        self.calls = 0

    def __call__(self, x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        self.calls += 1
        with torch.no_grad():
            tt = t if self.schedule.discrete else t.double()
            alpha = self.schedule.alpha(tt).double().to(x_t.device)
            sigma = self.schedule.sigma(tt).double().to(x_t.device)
            x = x_t.double()
            score = self.mixture.noised_score(x, alpha, sigma)
            if self.prediction == "score":
                return score.to(x_t.dtype)
            eps = -sigma[:, None] * score
            x0 = (x - sigma[:, None] * eps) / alpha[:, None]
            return from_x0_eps(x0, eps, alpha, sigma, self.prediction).to(x_t.dtype)


# ---------------------------------------------------------------------------
# The benchmark mixtures


def ring_mixture(num_modes: int = 8, radius: float = 4 / math.sqrt(2),
                 std: float = 0.5 / math.sqrt(2)) -> GaussianMixture:
    """The 2-D ring of ``num_modes`` equal-weight modes (FFJORD's 8 Gaussians by default)."""
    angles = 2 * math.pi * torch.arange(num_modes, dtype=torch.float64) / num_modes
    means = radius * torch.stack([angles.cos(), angles.sin()], 1)
    return GaussianMixture(torch.ones(num_modes), means, torch.full((num_modes,), std ** 2))


def anisotropic_mixture(dim: int = 16, num_modes: int = 5, condition_number: float = 100.0,
                        seed: int = 0) -> GaussianMixture:
    """``num_modes`` randomly rotated modes in ``dim`` dimensions, unequal weights.

    Each covariance has eigenvalues log-spaced over ``[0.25 / condition_number, 0.25]``
    (condition number exactly ``condition_number``), means drawn ``N(0, 3^2 I)``
    and weights proportional to ``1, 2, ..., num_modes``: neither unit variance
    nor equal weights.
    """
    g = torch.Generator().manual_seed(seed)
    means = 3.0 * torch.randn(num_modes, dim, generator=g, dtype=torch.float64)
    evals = 0.25 * torch.logspace(-math.log10(condition_number), 0, dim, dtype=torch.float64)
    q, _ = torch.linalg.qr(torch.randn(num_modes, dim, dim, generator=g, dtype=torch.float64))
    covs = q @ torch.diag_embed(evals.expand(num_modes, dim)) @ q.transpose(1, 2)
    weights = torch.arange(1, num_modes + 1, dtype=torch.float64)
    return GaussianMixture(weights, means, covs)


__all__ = ["GaussianMixture", "ExactMixtureModel", "ring_mixture", "anisotropic_mixture"]
