"""A score-based generative model behind the training contract (``dcourse train``).

``ScoreModel`` is a score network on one SDE: ``loss`` is denoising or sliced
score matching (``losses.py``), ``evaluate`` the held-out loss, ``sample`` any
sampler of this package, ``log_likelihood`` / ``bits_per_dim`` the PF-ODE's
exact likelihood. The network is the diffusion package's ``Denoiser``
(``TimeMLP`` for vectors, the small ``UNet`` for images) fed the SDE time ``t``;
with ``output = "ncsnv2"`` the score is ``net(x, t) / sigma(t)`` (Song & Ermon
2020, Technique 3: the network's output keeps a unit scale while the score's
grows like ``1/sigma``), with ``"score"`` it is ``net(x, t)``. EMA of the weights
(NCSNv2 uses 0.999) is the training loop's ``train.ema_decay``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import torch
from torch import nn

from diffusion_course.errors import check_at_least
from diffusion_course.models.diffusion.denoiser import Denoiser
from diffusion_course.models.parameterisation import expand

from .likelihood import bits_per_dim, ode_log_likelihood
from .losses import dsm_loss, ssm_loss
from .ncsn import annealed_langevin_sample
from .ode import pf_ode_sample
from .sampling import ancestral_sample, pc_sample, reverse_diffusion_sample, reverse_sde_sample
from .sde import make_sde

__all__ = ["ScoreConfig", "ScoreModel", "SAMPLER_NAMES"]

SAMPLER_NAMES = ("pc", "euler_maruyama", "reverse_diffusion", "ancestral", "ode_euler",
                 "ode_heun", "ode_rk45", "annealed_langevin")


@dataclass
class ScoreConfig:
    """Settings of a score model: SDE, loss, network, sampler, data.

    ``sde``: ``ve`` (``sigma_min``, ``sigma_max``), ``vp`` or ``subvp``
    (``beta_min``, ``beta_max``); ``t_min = 0`` takes the SDE's default.
    ``levels = 0`` trains in continuous time, ``L >= 2`` on NCSN's ``L`` levels.
    ``weighting``: ``sigma2`` (lambda = sigma^2) or ``likelihood`` (g^2).
    ``loss``: ``dsm`` or ``ssm`` (``projection``, ``num_projections``,
    ``variance_reduction``: SSM-VR).
    ``sampler``/``nfe``: the default sampler; ``snr`` and ``corrector_steps`` for
    ``pc``, ``steps_per_level`` and ``langevin_eps`` for ``annealed_langevin``.
    ``data_levels = 0`` means continuous data; digits are 17 levels on ``data_range``.
    """

    sde: Literal["ve", "vp", "subvp"] = "ve"
    sigma_min: float = 0.01
    sigma_max: float = 10.0
    beta_min: float = 0.1
    beta_max: float = 20.0
    t_min: float = 0.0
    loss: Literal["dsm", "ssm"] = "dsm"
    levels: int = 0
    weighting: Literal["sigma2", "likelihood"] = "sigma2"
    projection: Literal["rademacher", "gaussian"] = "rademacher"
    num_projections: int = 1
    variance_reduction: bool = False
    output: Literal["ncsnv2", "score"] = "ncsnv2"
    width: int = 128
    depth: int = 3
    channels: tuple[int, ...] = (32, 64)
    emb_dim: int = 64
    sampler: Literal["pc", "euler_maruyama", "reverse_diffusion", "ancestral", "ode_euler",
                     "ode_heun", "ode_rk45", "annealed_langevin"] = "pc"
    nfe: int = 200
    snr: float = 0.16
    corrector_steps: int = 1
    steps_per_level: int = 5
    langevin_eps: float = 2e-5
    data_levels: int = 0
    data_range: tuple[float, float] = (-1.0, 1.0)

    def __post_init__(self) -> None:
        if not self.t_min == 0.0 and not 0.0 < self.t_min < 1.0:
            raise ValueError(f"t_min must be 0 (the SDE's default) or in (0, 1), got {self.t_min}")
        if self.levels == 1 or self.levels < 0:
            raise ValueError(f"levels must be 0 (continuous time) or >= 2, got {self.levels}")
        check_at_least(self, 1, "num_projections", "nfe")
        check_at_least(self, 0, "snr", "corrector_steps")
        check_at_least(self, 1, "steps_per_level")
        if not self.langevin_eps > 0:
            raise ValueError(f"langevin_eps must be > 0, got {self.langevin_eps}")
        if self.data_levels == 1 or self.data_levels < 0:
            raise ValueError(f"data_levels must be 0 (continuous) or >= 2, got {self.data_levels}")
        if len(self.data_range) != 2 or not self.data_range[0] < self.data_range[1]:
            raise ValueError(f"data_range must be [lo, hi] with lo < hi, got {self.data_range}")
        self.build_sde()                                   # SDE arguments checked here

    def build_sde(self):
        """The SDE these settings describe (``ValueError`` naming a bad argument)."""
        if self.sde == "ve":
            kw = {"sigma_min": self.sigma_min, "sigma_max": self.sigma_max}
        else:
            kw = {"beta_min": self.beta_min, "beta_max": self.beta_max}
        if self.t_min:
            kw["t_min"] = self.t_min
        return make_sde(self.sde, **kw)


class ScoreModel(nn.Module):
    """Score model on data of shape ``data_shape``: ``forward(x_t, t)`` is the score.

    ``loss(batch (B, *data_shape)) -> scalar`` (per-example loss / D, averaged);
    ``evaluate(batch) -> {"dsm" or "ssm": per-example loss}``;
    ``sample(n, generator, nfe, sampler) -> (n, *data_shape)``;
    ``log_likelihood(x) -> (B,)`` nats; ``bits_per_dim(x) -> dict`` (discrete data).
    """

    Config = ScoreConfig

    def __init__(self, cfg: ScoreConfig, data_shape: tuple[int, ...]):
        super().__init__()
        self.cfg, self.data_shape = cfg, tuple(data_shape)
        self.data_dim = math.prod(self.data_shape)
        self.sde = cfg.build_sde()
        self.net = Denoiser(self.data_shape, 1.0, cfg.width, cfg.depth, cfg.channels, cfg.emb_dim)
        self.last_terms: dict[str, float] = {}

    @classmethod
    def from_config(cls, cfg: ScoreConfig, data_shape: tuple[int, ...]):
        return cls(cfg, data_shape)

    def forward(self, x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """The score ``s(x_t, t)``: ``(B, *data_shape)``, ``t (B,)`` in ``[0, 1]``."""
        out = self.net(x_t, t)
        if self.cfg.output == "ncsnv2":
            out = out / expand(self.sde.sigma(t.double()), out)
        return out

    def _check(self, batch: torch.Tensor) -> None:
        if tuple(batch.shape[1:]) != self.data_shape:
            raise ValueError(f"batch: expected shape (B, {self.data_shape}), got {tuple(batch.shape)}")

    def _per_example(self, batch: torch.Tensor, create_graph: bool = True) -> torch.Tensor:
        self._check(batch)
        cfg = self.cfg
        common = {"levels": cfg.levels, "weighting": cfg.weighting, "t_min": self.sde.t_min}
        if cfg.loss == "dsm":
            return dsm_loss(self, batch, self.sde, **common)
        return ssm_loss(self, batch, self.sde, projection=cfg.projection,
                        num_projections=cfg.num_projections, create_graph=create_graph,
                        variance_reduction=cfg.variance_reduction, **common)

    def loss(self, batch: torch.Tensor) -> torch.Tensor:
        """Mean over the batch of the per-example loss divided by the data dimension."""
        loss = self._per_example(batch).mean() / self.data_dim
        self.last_terms = {self.cfg.loss: float(loss.detach()) * self.data_dim}
        return loss

    def evaluate(self, batch: torch.Tensor) -> dict[str, float]:
        """Held-out score-matching loss per example (the training objective, not divided by D)."""
        with torch.enable_grad() if self.cfg.loss == "ssm" else torch.no_grad():
            value = self._per_example(batch, create_graph=False).mean()
        return {self.cfg.loss: float(value.detach())}

    @torch.no_grad()
    def sample(self, n: int, generator: torch.Generator | None = None, nfe: int | None = None,
               sampler: str | None = None, callback=None) -> torch.Tensor:
        """``(n, *data_shape)`` samples with ``cfg.sampler`` (or ``sampler``) at ``nfe`` evaluations.

        ``pc`` and ``annealed_langevin`` need budgets of a given form (a multiple of
        ``1 + corrector_steps``; ``1 +`` a multiple of ``steps_per_level``): ``nfe`` is
        rounded down to the nearest one. ``ode_rk45`` ignores ``nfe`` (tolerances rule).
        """
        cfg = self.cfg
        name = sampler or cfg.sampler
        if name not in SAMPLER_NAMES:
            raise ValueError(f"sampler: must be one of {SAMPLER_NAMES}, got {name!r}")
        nfe = nfe or cfg.nfe
        device = next(self.parameters()).device
        x_T = self.sde.prior_sample((n, *self.data_shape), generator, device=device)
        common = {"prediction": "score", "callback": callback}
        if name == "pc":
            per = 1 + cfg.corrector_steps
            return pc_sample(self, self.sde, x_T, max(per, nfe - nfe % per), snr=cfg.snr,
                             corrector_steps=cfg.corrector_steps, generator=generator, **common)
        if name == "annealed_langevin":
            k = cfg.steps_per_level
            nfe = max(k + 1, 1 + ((nfe - 1) // k) * k)
            return annealed_langevin_sample(self, self.sde, x_T, nfe, steps_per_level=k,
                                            eps=cfg.langevin_eps, generator=generator, **common)
        if name.startswith("ode_"):
            return pf_ode_sample(self, self.sde, x_T, None if name == "ode_rk45" else nfe,
                                 method=name[4:], **common)
        fn = {"euler_maruyama": reverse_sde_sample, "reverse_diffusion": reverse_diffusion_sample,
              "ancestral": ancestral_sample}[name]
        return fn(self, self.sde, x_T, nfe, generator=generator, **common)

    def log_likelihood(self, x: torch.Tensor, **kwargs) -> torch.Tensor:
        """PF-ODE ``log p(x)`` in nats, ``(B,)`` (``kwargs``: see ``ode_log_likelihood``)."""
        self._check(x)
        return ode_log_likelihood(self, self.sde, x, prediction="score", **kwargs)["log_prob"]

    def bits_per_dim(self, x: torch.Tensor, **kwargs) -> dict:
        """Dequantised PF-ODE bits/dim of discrete data with its standard error (``bits_per_dim``)."""
        if not self.cfg.data_levels:
            raise ValueError("data_levels: bits/dim needs discrete data (data_levels >= 2)")
        self._check(x)
        kwargs.setdefault("divergence_method", "rademacher")
        return bits_per_dim(self, self.sde, x, self.cfg.data_levels, self.cfg.data_range,
                            prediction="score", **kwargs)
