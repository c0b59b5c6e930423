"""VDM (Kingma et al. 2021): the continuous-time variational diffusion model.

``loss`` is the continuous-time negative ELBO per dimension (``losses.vdm_terms``:
reconstruction + prior + ``0.5 E gamma'(t) ||eps - eps_hat||^2`` with
antithetic times). With a learned schedule the ELBO trains the ends
``gamma_0, gamma_1`` (the continuous-time diffusion term does not depend on the
shape in between); the shape is trained to reduce the estimator's variance,
as in the paper, but through the simpler surrogate gradient
``E[L d L / d shape]`` with the network's output held fixed (the paper also
differentiates through the network input). The surrogate adds 0 to the loss's value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import torch
from torch import nn

from .denoiser import Denoiser
from .losses import bits_per_dim, vdm_terms
from .sampling import SAMPLERS
from .schedules import LearnedGamma, LinearGamma

__all__ = ["VDMConfig", "VDM"]


@dataclass
class VDMConfig:
    """VDM settings; ``gamma_min/max`` are the initial (or fixed) ends of ``gamma``.
    ``data_levels = 0`` means continuous data. ``clip_x0`` as in ``DDPMConfig``."""

    gamma_min: float = -13.3
    gamma_max: float = 5.0
    learned_schedule: bool = False
    prediction: Literal["eps", "v"] = "eps"
    antithetic: bool = True
    width: int = 128
    depth: int = 3
    channels: tuple[int, ...] = (32, 64)
    emb_dim: int = 64
    sampler: Literal["ddpm", "ddim", "heun", "dpmpp_2m"] = "ddpm"
    nfe: int = 200
    data_levels: int = 0
    data_range: tuple[float, float] = (-1.0, 1.0)
    clip_x0: bool = False

    def __post_init__(self) -> None:
        if not -30 < self.gamma_min < self.gamma_max < 30:
            raise ValueError(f"gamma_min must satisfy -30 < gamma_min < gamma_max < 30, "
                             f"got {self.gamma_min}, {self.gamma_max}")
        if self.nfe < 1:
            raise ValueError(f"nfe must be >= 1, got {self.nfe}")
        if self.data_levels == 1 or self.data_levels < 0:
            raise ValueError(f"data_levels must be 0 (continuous) or >= 2, got {self.data_levels}")
        if len(self.data_range) != 2 or not self.data_range[0] < self.data_range[1]:
            raise ValueError(f"data_range must be [lo, hi] with lo < hi, got {self.data_range}")


class VDM(nn.Module):
    """Continuous-time diffusion model; same contract as ``DDPM``."""

    Config = VDMConfig

    def __init__(self, cfg: VDMConfig, data_shape: tuple[int, ...]):
        super().__init__()
        self.cfg, self.data_shape = cfg, tuple(data_shape)
        self.data_dim = math.prod(self.data_shape)
        self.schedule = (LearnedGamma(cfg.gamma_min, cfg.gamma_max) if cfg.learned_schedule
                         else LinearGamma(cfg.gamma_min, cfg.gamma_max))
        self.net = Denoiser(self.data_shape, 1.0, cfg.width, cfg.depth, cfg.channels, cfg.emb_dim)
        self.last_terms: dict[str, float] = {}

    @classmethod
    def from_config(cls, cfg: VDMConfig, data_shape: tuple[int, ...]) -> VDM:
        return cls(cfg, data_shape)

    def forward(self, z_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        return self.net(z_t, t)

    def _terms(self, batch: torch.Tensor) -> dict[str, torch.Tensor]:
        if tuple(batch.shape[1:]) != self.data_shape:
            raise ValueError(f"batch: expected shape (B, {self.data_shape}), got {tuple(batch.shape)}")
        return vdm_terms(self, self.schedule, batch, self.cfg.prediction,
                         self.cfg.data_levels or None, self.cfg.data_range, self.cfg.antithetic)

    def _variance_surrogate(self, batch: torch.Tensor) -> torch.Tensor:
        """``E[L.detach() L]`` through the schedule's shape only (value subtracted: adds 0)."""
        sched = self.schedule
        frozen = _FrozenEnds(sched)
        terms = vdm_terms(_Detached(self), frozen, batch, self.cfg.prediction, None,
                          self.cfg.data_range, self.cfg.antithetic)
        d = terms["diffusion"]
        surrogate = (d.detach() * d).mean() / self.data_dim ** 2
        return surrogate - surrogate.detach()

    def loss(self, batch: torch.Tensor) -> torch.Tensor:
        """Negative ELBO per dimension (plus the zero-valued variance surrogate if learned)."""
        terms = self._terms(batch)
        self.last_terms = {k: float(v.detach().mean()) for k, v in terms.items()}
        loss = terms["nelbo"].mean() / self.data_dim
        if self.cfg.learned_schedule and torch.is_grad_enabled():
            loss = loss + self._variance_surrogate(batch)
        return loss

    @torch.no_grad()
    def elbo(self, batch: torch.Tensor) -> torch.Tensor:
        """Per-example ELBO in nats, ``(B, *data_shape) -> (B,)`` (one-sample estimate)."""
        return -self._terms(batch)["nelbo"]

    @torch.no_grad()
    def evaluate(self, batch: torch.Tensor) -> dict[str, float]:
        """Held-out ELBO terms (nats per example), bpd for discrete data, gamma ends."""
        out = {k: float(v.mean()) for k, v in self._terms(batch).items()}
        if self.cfg.data_levels:
            out["bpd"] = float(bits_per_dim(torch.tensor(out["nelbo"]), self.data_dim))
        ends = self.schedule.gamma(torch.tensor([0.0, 1.0], device=batch.device))
        out["gamma_0"], out["gamma_1"] = float(ends[0]), float(ends[1])
        return out

    @torch.no_grad()
    def sample(self, n: int, generator: torch.Generator | None = None, nfe: int | None = None,
               sampler: str | None = None) -> torch.Tensor:
        """``(n, *data_shape)`` samples with ``cfg.sampler`` (or ``sampler``) at ``nfe``."""
        device = next(self.parameters()).device
        gdev = generator.device if generator is not None else device
        x_T = torch.randn((n, *self.data_shape), generator=generator, device=gdev).to(device)
        name = sampler or self.cfg.sampler
        kwargs = {"prediction": self.cfg.prediction,
                  "clip_x0": self.cfg.data_range if self.cfg.clip_x0 else None}
        if name in ("ddpm", "ddim"):
            kwargs["generator"] = generator
        return SAMPLERS[name](self, self.schedule, x_T, nfe or self.cfg.nfe, **kwargs)


class _Detached:
    """The model with its output cut from the graph (used by the variance surrogate)."""

    def __init__(self, model):
        self.model = model

    def __call__(self, z_t, t):
        return self.model(z_t.detach(), t).detach()


class _FrozenEnds:
    """A learned schedule whose ends are detached: gradients reach the shape only."""

    discrete = False

    def __init__(self, schedule: LearnedGamma):
        self.schedule = schedule

    def gamma(self, t):
        g0, g1 = (e.detach() for e in self.schedule.ends())
        return g0 + (g1 - g0) * self.schedule.shape(t)

    def gamma_prime(self, t):
        with torch.enable_grad():
            t = t.detach().to(self.schedule.l2.weight.dtype).requires_grad_(True)
            (dg,) = torch.autograd.grad(self.gamma(t).sum(), t, create_graph=True)
        return dg
