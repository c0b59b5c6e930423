"""DDPM (Ho et al. 2020): the discrete-time diffusion model behind the training contract.

``loss`` is the simple eps loss (or the full negative ELBO, per dimension),
``evaluate`` reports the ELBO's three terms separately and, for discrete data,
bits per dimension (``losses.py`` states the discretised decoder), and
``sample`` runs any sampler of ``sampling.py`` with the trained network.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import torch
from torch import nn

from .denoiser import Denoiser
from .losses import bits_per_dim, elbo_terms, simple_loss
from .sampling import SAMPLERS
from .schedules import cosine_schedule, linear_schedule

__all__ = ["DDPMConfig", "DDPM"]


@dataclass
class DDPMConfig:
    """DDPM settings. ``data_levels = 0`` means continuous data (no bits/dim);
    digits are 17 levels on ``data_range``. ``nfe = 0`` samples with every step.
    ``clip_x0`` clips x_0 predictions to ``data_range`` while sampling (off by default)."""

    schedule: Literal["linear", "cosine"] = "linear"
    T: int = 1000
    beta_start: float = 1e-4
    beta_end: float = 0.02
    prediction: Literal["eps", "x0", "v"] = "eps"
    loss: Literal["simple", "elbo"] = "simple"
    variance: Literal["posterior", "beta"] = "posterior"
    width: int = 128
    depth: int = 3
    channels: tuple[int, ...] = (32, 64)
    emb_dim: int = 64
    sampler: Literal["ddpm", "ddim", "heun", "dpmpp_2m"] = "ddpm"
    nfe: int = 0
    data_levels: int = 0
    data_range: tuple[float, float] = (-1.0, 1.0)
    clip_x0: bool = False

    def __post_init__(self) -> None:
        if self.T < 2:
            raise ValueError(f"T must be >= 2, got {self.T}")
        if not 0 < self.beta_start <= self.beta_end < 1:
            raise ValueError(f"beta_start must be in (0, beta_end], got {self.beta_start}")
        if self.nfe < 0:
            raise ValueError(f"nfe must be >= 0, got {self.nfe}")
        if self.data_levels == 1 or self.data_levels < 0:
            raise ValueError(f"data_levels must be 0 (continuous) or >= 2, got {self.data_levels}")
        if len(self.data_range) != 2 or not self.data_range[0] < self.data_range[1]:
            raise ValueError(f"data_range must be [lo, hi] with lo < hi, got {self.data_range}")


class DDPM(nn.Module):
    """Discrete-time diffusion model on data of shape ``data_shape``.

    ``loss(batch (B, *data_shape)) -> scalar``; ``evaluate(batch) -> {"nelbo",
    "recon", "prior", "diffusion", "simple"[, "bpd"]}`` (nats per example);
    ``sample(n, generator) -> (n, *data_shape)``.
    """

    Config = DDPMConfig

    def __init__(self, cfg: DDPMConfig, data_shape: tuple[int, ...]):
        super().__init__()
        self.cfg, self.data_shape = cfg, tuple(data_shape)
        self.data_dim = math.prod(self.data_shape)
        make = linear_schedule if cfg.schedule == "linear" else cosine_schedule
        self.schedule = (make(cfg.T, cfg.beta_start, cfg.beta_end) if cfg.schedule == "linear"
                         else make(cfg.T))
        self.net = Denoiser(self.data_shape, cfg.T - 1, cfg.width, cfg.depth, cfg.channels,
                            cfg.emb_dim)
        self.last_terms: dict[str, float] = {}

    @classmethod
    def from_config(cls, cfg: DDPMConfig, data_shape: tuple[int, ...]) -> DDPM:
        return cls(cfg, data_shape)

    def forward(self, x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """The network's prediction (``cfg.prediction``) at ``(x_t, t)``."""
        return self.net(x_t, t)

    def _check(self, batch: torch.Tensor) -> None:
        if tuple(batch.shape[1:]) != self.data_shape:
            raise ValueError(f"batch: expected shape (B, {self.data_shape}), got {tuple(batch.shape)}")

    def _terms(self, batch: torch.Tensor) -> dict[str, torch.Tensor]:
        return elbo_terms(self, self.schedule, batch, self.cfg.prediction, self.cfg.variance,
                          self.cfg.data_levels or None, self.cfg.data_range)

    def loss(self, batch: torch.Tensor) -> torch.Tensor:
        """Simple loss (Ho et al. Eq. 14) or the negative ELBO per dimension."""
        self._check(batch)
        if self.cfg.loss == "simple":
            loss = simple_loss(self, self.schedule, batch, self.cfg.prediction)
            self.last_terms = {"simple": float(loss.detach())}
            return loss
        terms = self._terms(batch)
        self.last_terms = {k: float(v.detach().mean()) for k, v in terms.items()}
        return terms["nelbo"].mean() / self.data_dim

    @torch.no_grad()
    def elbo(self, batch: torch.Tensor) -> torch.Tensor:
        """Per-example ELBO in nats, ``(B, *data_shape) -> (B,)`` (one-sample estimate)."""
        self._check(batch)
        return -self._terms(batch)["nelbo"]

    @torch.no_grad()
    def evaluate(self, batch: torch.Tensor) -> dict[str, float]:
        """Held-out ELBO terms (one t per example), simple loss and, for discrete data, bpd."""
        self._check(batch)
        out = {k: float(v.mean()) for k, v in self._terms(batch).items()}
        out["simple"] = float(simple_loss(self, self.schedule, batch, self.cfg.prediction))
        if self.cfg.data_levels:
            out["bpd"] = float(bits_per_dim(torch.tensor(out["nelbo"]), self.data_dim))
        return out

    @torch.no_grad()
    def sample(self, n: int, generator: torch.Generator | None = None, nfe: int | None = None,
               sampler: str | None = None) -> torch.Tensor:
        """``(n, *data_shape)`` samples with ``cfg.sampler`` (or ``sampler``) at ``nfe``."""
        device = next(self.parameters()).device
        gdev = generator.device if generator is not None else device
        x_T = torch.randn((n, *self.data_shape), generator=generator, device=gdev).to(device)
        name = sampler or self.cfg.sampler
        steps = nfe or self.cfg.nfe or (self.cfg.T if name in ("ddpm", "ddim") else 20)
        kwargs = {"prediction": self.cfg.prediction,
                  "clip_x0": self.cfg.data_range if self.cfg.clip_x0 else None}
        if name in ("ddpm", "ddim"):
            kwargs["generator"] = generator
        if name == "ddpm":
            kwargs["variance"] = self.cfg.variance
        return SAMPLERS[name](self, self.schedule, x_T, steps, **kwargs)
