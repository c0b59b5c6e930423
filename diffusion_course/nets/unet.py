"""A small UNet with time embedding, for diffusion models of small images.

Residual blocks (GroupNorm, SiLU, 3x3 convolutions, the time embedding added
between the two convolutions; Ho et al. 2020, App. B, without attention),
one resolution level per entry of ``channels``, skip connections by
concatenation. Image sides must be divisible by ``2^(len(channels) - 1)``
(8x8 digits: two levels; 28x28 MNIST: up to three).
"""

from __future__ import annotations

import torch
from torch import nn

from .time_embedding import TimeEmbedding

__all__ = ["UNet"]


def _norm(channels: int) -> nn.GroupNorm:
    return nn.GroupNorm(min(8, channels), channels)


class _ResBlock(nn.Module):
    def __init__(self, cin: int, cout: int, emb_dim: int):
        super().__init__()
        self.norm1, self.conv1 = _norm(cin), nn.Conv2d(cin, cout, 3, padding=1)
        self.emb = nn.Linear(emb_dim, cout)
        self.norm2, self.conv2 = _norm(cout), nn.Conv2d(cout, cout, 3, padding=1)
        self.skip = nn.Conv2d(cin, cout, 1) if cin != cout else nn.Identity()
        self.act = nn.SiLU()

    def forward(self, x: torch.Tensor, emb: torch.Tensor) -> torch.Tensor:
        h = self.conv1(self.act(self.norm1(x)))
        h = h + self.emb(emb)[:, :, None, None]
        h = self.conv2(self.act(self.norm2(h)))
        return self.skip(x) + h


class UNet(nn.Module):
    """``(x (batch, C, H, W), tau (batch,)) -> (batch, C, H, W)``, ``tau in [0, 1]``.

    Args:
        in_channels: image channels. channels: width per resolution level.
        emb_dim: time-embedding width (even).
    """

    def __init__(self, in_channels: int = 1, channels: tuple[int, ...] = (32, 64),
                 emb_dim: int = 64):
        super().__init__()
        if in_channels < 1 or not channels or any(c < 1 for c in channels):
            raise ValueError(f"in_channels, channels: must be >= 1, got {in_channels}, {channels}")
        self.levels = len(channels)
        self.embed = TimeEmbedding(emb_dim)
        self.inp = nn.Conv2d(in_channels, channels[0], 3, padding=1)
        self.down = nn.ModuleList()
        prev = channels[0]
        for c in channels:
            self.down.append(_ResBlock(prev, c, emb_dim))
            prev = c
        self.pool = nn.AvgPool2d(2)
        self.mid = _ResBlock(prev, prev, emb_dim)
        self.up = nn.ModuleList()
        for c in reversed(channels):
            self.up.append(_ResBlock(prev + c, c, emb_dim))
            prev = c
        self.out = nn.Sequential(_norm(prev), nn.SiLU(), nn.Conv2d(prev, in_channels, 3, padding=1))
        nn.init.zeros_(self.out[-1].weight)
        nn.init.zeros_(self.out[-1].bias)

    def forward(self, x: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        factor = 2 ** (self.levels - 1)
        if x.shape[-1] % factor or x.shape[-2] % factor:
            raise ValueError(f"x: image sides must be divisible by {factor}, got {tuple(x.shape)}")
        emb = self.embed(tau)
        h = self.inp(x)
        skips = []
        for i, block in enumerate(self.down):
            h = block(h, emb)
            skips.append(h)
            if i + 1 < self.levels:
                h = self.pool(h)
        h = self.mid(h, emb)
        for i, block in enumerate(self.up):
            if i > 0:
                h = nn.functional.interpolate(h, scale_factor=2, mode="nearest")
            h = block(torch.cat([h, skips.pop()], dim=1), emb)
        return self.out(h)
