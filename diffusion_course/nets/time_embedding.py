"""Sinusoidal time embeddings (Vaswani et al. 2017, as used by Ho et al. 2020).

A network conditioned on a diffusion time takes ``tau in [0, 1]`` (the
schedule's time divided by its end), scaled here by 1000 so that the
frequencies resolve single steps of a 1000-step schedule.
"""

from __future__ import annotations

import math

import torch
from torch import nn

__all__ = ["sinusoidal_embedding", "TimeEmbedding"]


def sinusoidal_embedding(tau: torch.Tensor, dim: int, scale: float = 1000.0) -> torch.Tensor:
    """``(batch,) -> (batch, dim)``: ``[sin(s tau w_k), cos(s tau w_k)]``, ``w_k = 10000^(-k/half)``."""
    if dim < 2 or dim % 2:
        raise ValueError(f"dim: must be an even number >= 2, got {dim}")
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=tau.device) / half)
    arg = scale * tau.float()[:, None] * freqs[None, :]
    return torch.cat([arg.sin(), arg.cos()], dim=1)


class TimeEmbedding(nn.Module):
    """Sinusoidal features followed by a two-layer SiLU MLP: ``(batch,) -> (batch, dim)``."""

    def __init__(self, dim: int):
        super().__init__()
        self.dim = dim
        self.mlp = nn.Sequential(nn.Linear(dim, dim), nn.SiLU(), nn.Linear(dim, dim))

    def forward(self, tau: torch.Tensor) -> torch.Tensor:
        return self.mlp(sinusoidal_embedding(tau, self.dim))
