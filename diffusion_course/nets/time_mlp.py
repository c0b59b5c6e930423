"""An MLP with time embedding, for diffusion models of low-dimensional (2-D) data.

Residual SiLU blocks; the embedding of the time is added inside every block,
so the network can change its function of ``x`` with the noise level.
"""

from __future__ import annotations

import torch
from torch import nn

from .time_embedding import TimeEmbedding

__all__ = ["TimeMLP"]


class _Block(nn.Module):
    def __init__(self, width: int, emb_dim: int):
        super().__init__()
        self.inp = nn.Linear(width, width)
        self.emb = nn.Linear(emb_dim, width)
        self.out = nn.Linear(width, width)
        self.act = nn.SiLU()

    def forward(self, h: torch.Tensor, emb: torch.Tensor) -> torch.Tensor:
        return h + self.out(self.act(self.inp(self.act(h)) + self.emb(emb)))


class TimeMLP(nn.Module):
    """``(x (batch, dim), tau (batch,)) -> (batch, dim)``, ``tau in [0, 1]``.

    Args:
        dim: data dimension. width: hidden width. depth: residual blocks.
        emb_dim: time-embedding width (even).
    """

    def __init__(self, dim: int, width: int = 128, depth: int = 3, emb_dim: int = 64):
        super().__init__()
        if dim < 1 or width < 1 or depth < 1:
            raise ValueError(f"dim, width, depth: must be >= 1, got {dim}, {width}, {depth}")
        self.embed = TimeEmbedding(emb_dim)
        self.inp = nn.Linear(dim, width)
        self.blocks = nn.ModuleList(_Block(width, emb_dim) for _ in range(depth))
        self.out = nn.Sequential(nn.SiLU(), nn.Linear(width, dim))

    def forward(self, x: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        emb = self.embed(tau)
        h = self.inp(x)
        for block in self.blocks:
            h = block(h, emb)
        return self.out(h)
