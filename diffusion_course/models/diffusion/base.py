"""What DDPM and VDM share: the network and data settings, and the model contract.

Both are hierarchical VAEs with a fixed Gaussian encoder and one denoising
network; they differ only in time (discrete steps or continuous t), in their
ELBO terms and in sampling defaults. ``DiffusionConfig`` holds the common
settings, ``DiffusionModel`` the common contract — ``loss``, ``elbo``,
``evaluate``, ``sample`` — so each model file says only what is its own.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass
from typing import Literal

import torch
from torch import nn

from .losses import bits_per_dim
from .sampling import SAMPLERS

__all__ = ["DiffusionConfig", "DiffusionModel"]


@dataclass
class DiffusionConfig:
    """Network (``width``, ``depth``, ``channels``, ``emb_dim``), sampler and data settings.

    ``data_levels = 0`` means continuous data (no bits/dim); digits are 17
    levels on ``data_range``. ``clip_x0`` clips x_0 predictions to
    ``data_range`` while sampling (off by default).
    """

    width: int = 128
    depth: int = 3
    channels: tuple[int, ...] = (32, 64)
    emb_dim: int = 64
    sampler: Literal["ddpm", "ddim", "heun", "dpmpp_2m", "dpmpp_3m", "unipc"] = "ddpm"
    data_levels: int = 0
    data_range: tuple[float, float] = (-1.0, 1.0)
    clip_x0: bool = False

    def __post_init__(self) -> None:
        if self.data_levels == 1 or self.data_levels < 0:
            raise ValueError(f"data_levels must be 0 (continuous) or >= 2, got {self.data_levels}")
        if len(self.data_range) != 2 or not self.data_range[0] < self.data_range[1]:
            raise ValueError(f"data_range must be [lo, hi] with lo < hi, got {self.data_range}")


class DiffusionModel(nn.Module, abc.ABC):
    """A diffusion model on data of shape ``data_shape`` with network ``self.net``.

    ``loss(batch (B, *data_shape)) -> scalar``; ``elbo(batch) -> (B,)`` nats;
    ``evaluate(batch) -> {"nelbo", "recon", "prior", "diffusion"[, "bpd"], ...}``
    (nats per example); ``sample(n, generator) -> (n, *data_shape)``. Subclasses
    give ``_elbo_terms``, ``loss`` and the sampler's step count and options.
    """

    def __init__(self, cfg: DiffusionConfig, data_shape: tuple[int, ...]):
        super().__init__()
        self.cfg, self.data_shape = cfg, tuple(data_shape)
        self.data_dim = math.prod(self.data_shape)
        self.last_terms: dict[str, float] = {}

    @classmethod
    def from_config(cls, cfg: DiffusionConfig, data_shape: tuple[int, ...]):
        return cls(cfg, data_shape)

    def forward(self, x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """The network's prediction (``cfg.prediction``) at ``(x_t, t)``."""
        return self.net(x_t, t)

    def _check(self, batch: torch.Tensor) -> None:
        if tuple(batch.shape[1:]) != self.data_shape:
            raise ValueError(f"batch: expected shape (B, {self.data_shape}), got {tuple(batch.shape)}")

    @abc.abstractmethod
    def _elbo_terms(self, batch: torch.Tensor) -> dict[str, torch.Tensor]:
        """Per-example ELBO terms in nats, each ``(B,)``, with ``"nelbo"`` their sum."""

    def _terms(self, batch: torch.Tensor) -> dict[str, torch.Tensor]:
        self._check(batch)
        return self._elbo_terms(batch)

    @torch.no_grad()
    def elbo(self, batch: torch.Tensor) -> torch.Tensor:
        """Per-example ELBO in nats, ``(B, *data_shape) -> (B,)`` (one-sample estimate)."""
        return -self._terms(batch)["nelbo"]

    @torch.no_grad()
    def evaluate(self, batch: torch.Tensor) -> dict[str, float]:
        """Held-out ELBO terms (nats per example) and, for discrete data, bits per dimension.

        Each is a one-sample estimate per example (one ``t``, one noise draw), so
        ``nelbo`` (and ``bpd``) come with their standard error over the batch,
        ``nelbo_se`` (``bpd_se``) = sd / sqrt(B), and the mean square ``nelbo_sq``
        (``bpd_sq``) from which ``train.evaluate_model`` pools the error over chunks.
        """
        terms = self._terms(batch)
        out = {k: float(v.mean()) for k, v in terms.items()}
        per = {"nelbo": terms["nelbo"].double()}
        if self.cfg.data_levels:
            per["bpd"] = bits_per_dim(per["nelbo"], self.data_dim)
            out["bpd"] = float(per["bpd"].mean())
        for k, v in per.items():
            out[f"{k}_sq"] = float((v * v).mean())
            out[f"{k}_se"] = float(v.std() / math.sqrt(v.numel())) if v.numel() > 1 else float("nan")
        return out

    def _sampler_steps(self, name: str, nfe: int | None) -> int:
        return nfe or self.cfg.nfe

    def _sampler_options(self, name: str) -> dict:
        return {}

    @torch.no_grad()
    def sample(self, n: int, generator: torch.Generator | None = None, nfe: int | None = None,
               sampler: str | None = None) -> torch.Tensor:
        """``(n, *data_shape)`` samples with ``cfg.sampler`` (or ``sampler``) at ``nfe``."""
        device = next(self.parameters()).device
        gdev = generator.device if generator is not None else device
        x_T = torch.randn((n, *self.data_shape), generator=generator, device=gdev).to(device)
        name = sampler or self.cfg.sampler
        kwargs = {"prediction": self.cfg.prediction,
                  "clip_x0": self.cfg.data_range if self.cfg.clip_x0 else None,
                  **self._sampler_options(name)}
        if name in ("ddpm", "ddim"):
            kwargs["generator"] = generator
        return SAMPLERS[name](self, self.schedule, x_T, self._sampler_steps(name, nfe), **kwargs)
