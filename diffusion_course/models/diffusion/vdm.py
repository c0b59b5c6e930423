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

from dataclasses import dataclass
from typing import Literal

import torch

from .base import DiffusionConfig, DiffusionModel
from .denoiser import Denoiser
from .losses import vdm_terms
from .schedules import LearnedGamma, LinearGamma

__all__ = ["VDMConfig", "VDM"]


@dataclass
class VDMConfig(DiffusionConfig):
    """VDM settings (network and data settings: ``DiffusionConfig``); ``gamma_min/max``
    are the initial (or fixed) ends of ``gamma``."""

    gamma_min: float = -13.3
    gamma_max: float = 5.0
    learned_schedule: bool = False
    prediction: Literal["eps", "v"] = "eps"
    antithetic: bool = True
    nfe: int = 200

    def __post_init__(self) -> None:
        super().__post_init__()
        if not -30 < self.gamma_min < self.gamma_max < 30:
            raise ValueError(f"gamma_min must satisfy -30 < gamma_min < gamma_max < 30, "
                             f"got {self.gamma_min}, {self.gamma_max}")
        if self.nfe < 1:
            raise ValueError(f"nfe must be >= 1, got {self.nfe}")


class VDM(DiffusionModel):
    """Continuous-time diffusion model; the contract of ``DiffusionModel``.

    ``evaluate`` adds the schedule's ends ``gamma_0``, ``gamma_1``.
    """

    Config = VDMConfig

    def __init__(self, cfg: VDMConfig, data_shape: tuple[int, ...]):
        super().__init__(cfg, data_shape)
        self.schedule = (LearnedGamma(cfg.gamma_min, cfg.gamma_max) if cfg.learned_schedule
                         else LinearGamma(cfg.gamma_min, cfg.gamma_max))
        self.net = Denoiser(self.data_shape, 1.0, cfg.width, cfg.depth, cfg.channels, cfg.emb_dim)

    def _elbo_terms(self, batch: torch.Tensor) -> dict[str, torch.Tensor]:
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
    def evaluate(self, batch: torch.Tensor) -> dict[str, float]:
        """Held-out ELBO terms (nats per example), bpd for discrete data, gamma ends."""
        out = super().evaluate(batch)
        ends = self.schedule.gamma(torch.tensor([0.0, 1.0], device=batch.device))
        out["gamma_0"], out["gamma_1"] = float(ends[0]), float(ends[1])
        return out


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
