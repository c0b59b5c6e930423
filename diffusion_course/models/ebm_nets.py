"""Energy networks f_theta for the energy-based model p_theta(x) = exp(f_theta(x)) / Z_theta.

Every network here maps flattened inputs ``(..., dim)`` to one number per row,
``(...)``: the *log-density up to a constant*, f = -E (the negative energy).

- ``QuadraticEnergy``: f(x) = -1/2 (x - mu)^T P (x - mu), the Gaussian family,
  with P = L L^T and L lower-triangular with a positive diagonal. CD on it has
  a closed-form fixed point (the data's mean and covariance), which the tests use.
- ``MLPEnergy``: an MLP with a scalar output, optionally spectrally normalized
  (Miyato et al. 2018) to bound its Lipschitz constant, a stabilizer of EBM
  training (Du & Mordatch 2019, Sec. 3.3).

This file is about the networks only; the model, its loss and its negative
sampler are in ``ebm.py``.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from diffusion_course.nets.mlp import MLP

__all__ = ["QuadraticEnergy", "MLPEnergy", "apply_spectral_norm"]


def apply_spectral_norm(module: nn.Module) -> nn.Module:
    """Spectrally normalize every ``nn.Linear`` / ``nn.Conv2d`` weight of ``module`` in place.

    Each weight W is divided by its largest singular value, estimated by one
    power iteration per forward pass in training mode (frozen in eval mode,
    which is how the negative sampler runs it, so the target stays fixed for a
    whole chain). Returns ``module``.
    """
    from torch.nn.utils.parametrizations import spectral_norm

    for name, child in list(module.named_children()):
        if isinstance(child, (nn.Linear, nn.Conv2d)):
            setattr(module, name, spectral_norm(child))
        else:
            apply_spectral_norm(child)
    return module


class QuadraticEnergy(nn.Module):
    """f(x) = -1/2 ||L^T (x - mu)||^2: the Gaussian family N(mu, (L L^T)^{-1}).

    Parameters: ``mean: (dim,)`` and ``raw: (dim, dim)``, whose strict lower
    triangle is L's and whose diagonal is log diag(L) (so L stays invertible).
    Starts at N(0, I).
    """

    def __init__(self, dim: int) -> None:
        super().__init__()
        if dim < 1:
            raise ValueError(f"dim must be >= 1, got {dim}")
        self.mean = nn.Parameter(torch.zeros(dim))
        self.raw = nn.Parameter(torch.zeros(dim, dim))

    def cholesky(self) -> torch.Tensor:
        """L, ``(dim, dim)``, lower-triangular with a positive diagonal."""
        return torch.tril(self.raw, -1) + torch.diag(torch.exp(torch.diagonal(self.raw)))

    def precision(self) -> torch.Tensor:
        """P = L L^T, ``(dim, dim)``."""
        L = self.cholesky()
        return L @ L.T

    def covariance(self) -> torch.Tensor:
        """P^{-1}, ``(dim, dim)``: the covariance of the model's Gaussian."""
        return torch.cholesky_inverse(self.cholesky())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(..., dim) -> (...)``."""
        z = (x - self.mean) @ self.cholesky()  # rows of L^T (x - mu)
        return -0.5 * (z * z).sum(-1)


class MLPEnergy(nn.Module):
    """An MLP ``dim -> hidden... -> 1`` read as f(x); ``(..., dim) -> (...)``.

    A smooth activation (SiLU by default) keeps the score grad f continuous,
    which Langevin samplers need; ReLU gives a piecewise-constant score.
    """

    def __init__(self, dim: int, hidden: Sequence[int] = (128, 128), activation: str = "silu",
                 spectral_norm: bool = False) -> None:
        super().__init__()
        self.net = MLP(dim, 1, hidden=tuple(hidden), activation=activation)
        if spectral_norm:
            apply_spectral_norm(self.net)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(..., dim) -> (...)``."""
        return self.net(x).squeeze(-1)
