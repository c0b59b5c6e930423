"""DDPM (Ho et al. 2020): the discrete-time diffusion model behind the training contract.

``loss`` is the simple eps loss (or the full negative ELBO, per dimension),
``evaluate`` reports the ELBO's three terms separately and, for discrete data,
bits per dimension (``losses.py`` states the discretised decoder), and
``sample`` runs any sampler of ``sampling.py`` with the trained network.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch

from .base import DiffusionConfig, DiffusionModel
from .denoiser import Denoiser
from .losses import elbo_terms, simple_loss
from .schedules import cosine_schedule, linear_schedule

__all__ = ["DDPMConfig", "DDPM"]


@dataclass
class DDPMConfig(DiffusionConfig):
    """DDPM settings (network and data settings: ``DiffusionConfig``).
    ``nfe = 0`` samples with every step."""

    schedule: Literal["linear", "cosine"] = "linear"
    T: int = 1000
    beta_start: float = 1e-4
    beta_end: float = 0.02
    prediction: Literal["eps", "x0", "v"] = "eps"
    loss: Literal["simple", "elbo"] = "simple"
    variance: Literal["posterior", "beta"] = "posterior"
    nfe: int = 0

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.T < 2:
            raise ValueError(f"T must be >= 2, got {self.T}")
        if not 0 < self.beta_start <= self.beta_end < 1:
            raise ValueError(f"beta_start must be in (0, beta_end], got {self.beta_start}")
        if self.nfe < 0:
            raise ValueError(f"nfe must be >= 0, got {self.nfe}")


class DDPM(DiffusionModel):
    """Discrete-time diffusion model on data of shape ``data_shape``.

    The contract of ``DiffusionModel``; ``evaluate`` adds ``"simple"``.
    """

    Config = DDPMConfig

    def __init__(self, cfg: DDPMConfig, data_shape: tuple[int, ...]):
        super().__init__(cfg, data_shape)
        make = linear_schedule if cfg.schedule == "linear" else cosine_schedule
        self.schedule = (make(cfg.T, cfg.beta_start, cfg.beta_end) if cfg.schedule == "linear"
                         else make(cfg.T))
        self.net = Denoiser(self.data_shape, cfg.T - 1, cfg.width, cfg.depth, cfg.channels,
                            cfg.emb_dim)

    def _elbo_terms(self, batch: torch.Tensor) -> dict[str, torch.Tensor]:
        return elbo_terms(self, self.schedule, batch, self.cfg.prediction, self.cfg.variance,
                          self.cfg.data_levels or None, self.cfg.data_range)

    def loss(self, batch: torch.Tensor) -> torch.Tensor:
        """Simple loss (Ho et al. Eq. 14) or the negative ELBO per dimension."""
        if self.cfg.loss == "simple":
            self._check(batch)
            loss = simple_loss(self, self.schedule, batch, self.cfg.prediction)
            self.last_terms = {"simple": float(loss.detach())}
            return loss
        terms = self._terms(batch)
        self.last_terms = {k: float(v.detach().mean()) for k, v in terms.items()}
        return terms["nelbo"].mean() / self.data_dim

    @torch.no_grad()
    def evaluate(self, batch: torch.Tensor) -> dict[str, float]:
        """Held-out ELBO terms (one t per example), simple loss and, for discrete data, bpd."""
        out = super().evaluate(batch)
        out["simple"] = float(simple_loss(self, self.schedule, batch, self.cfg.prediction))
        return out

    def _sampler_steps(self, name: str, nfe: int | None) -> int:
        return nfe or self.cfg.nfe or (self.cfg.T if name in ("ddpm", "ddim") else 20)

    def _sampler_options(self, name: str) -> dict:
        return {"variance": self.cfg.variance} if name == "ddpm" else {}
