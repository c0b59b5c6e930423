"""The variational autoencoder (Kingma & Welling 2014) and its Gaussian helpers.

Generative model p(z) = N(0, I), p(x|z) Bernoulli (logits from a decoder net)
or Gaussian N(mu(z), diag sigma^2); inference model q(z|x) = N(mu(x), diag
sigma^2(x)). Per data point, in nats,

    ELBO(x) = E_q[log p(x|z)] - KL(q(z|x) || p(z))                      (KW Eq. 10)

with the KL in closed form (``kl_normal``) and the expectation estimated with
reparameterized draws z = mu + sigma * eps, eps ~ N(0, I). The importance-
weighted bound (Burda et al. 2016, Eq. 8) is

    IWAE_k(x) = E[log (1/k) sum_j p(x, z_j) / q(z_j|x)],  z_j ~ q(z|x),

with ELBO = IWAE_1 in expectation and IWAE_k non-decreasing in k, -> log p(x).

Log-variances pass through ``soft_clamp``: the identity well inside
[lo, hi], smoothly saturating at the ends, so an encoder output of +-1e4 gives
a finite variance and finite (tiny) gradients rather than overflow or NaN.

This file also holds the pieces the hierarchical VAE reuses (``soft_clamp``,
``log_normal``, ``kl_normal``, ``GaussianLayer``, ``Decoder``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import torch
import torch.nn.functional as F
from torch import nn

from diffusion_course.nets.mlp import MLP

__all__ = [
    "VAE",
    "VAEConfig",
    "EncoderDecoderConfig",
    "soft_clamp",
    "log_normal",
    "reparameterize",
    "kl_normal",
    "GaussianLayer",
    "Decoder",
    "iwae_from_log_weights",
    "count_active_units",
    "check_unit_interval",
    "linear_marginal",
]

_LOG_2PI = math.log(2 * math.pi)


# ----------------------------------------------------------------------------
# Gaussian helpers
# ----------------------------------------------------------------------------
def soft_clamp(x: torch.Tensor, lo: float, hi: float) -> torch.Tensor:
    """Smooth clamp: ``hi - softplus(hi - (lo + softplus(x - lo)))``.

    The result lies in (lo - eps, hi), eps = log(1 + exp(lo - hi)) (3e-7 for
    the default range of 14). Equal to ``x`` (to ~7e-3) when
    ``lo + 5 < x < hi - 5``; finite, with a finite gradient, for any finite
    input (softplus is linear for large input).
    """
    return hi - F.softplus(hi - (lo + F.softplus(x - lo)))


def log_normal(x: torch.Tensor, mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """log N(x; mu, diag exp(logvar)) summed over the last dimension: ``(..., d) -> (...)``."""
    return -0.5 * (_LOG_2PI + logvar + (x - mu) ** 2 * torch.exp(-logvar)).sum(-1)


def reparameterize(mu: torch.Tensor, logvar: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
    """The reparameterization trick: ``z = mu + exp(logvar / 2) * eps``, ``eps ~ N(0, I)``.

    ``mu, logvar: (..., d)``; ``eps`` broadcasts against them (e.g. ``(K, batch, d)``).
    """
    ### BEGIN SOLUTION vae.1
    return mu + torch.exp(0.5 * logvar) * eps
    ### END SOLUTION
    #: # TODO(vae.1): a draw of N(mu, diag exp(logvar)) as a differentiable function of eps.
    #: raise NotImplementedError("vae.1")


def kl_normal(mu_q: torch.Tensor, logvar_q: torch.Tensor, mu_p: torch.Tensor | None = None,
              logvar_p: torch.Tensor | None = None) -> torch.Tensor:
    """KL(N(mu_q, diag var_q) || N(mu_p, diag var_p)) in closed form, ``(..., d) -> (...)``.

    0.5 sum(logvar_p - logvar_q + (var_q + (mu_q - mu_p)^2) / var_p - 1);
    the prior defaults to N(0, I).
    """
    if mu_p is None:
        mu_p = torch.zeros_like(mu_q)
    if logvar_p is None:
        logvar_p = torch.zeros_like(logvar_q)
    ### BEGIN SOLUTION vae.2
    return 0.5 * (logvar_p - logvar_q + (logvar_q.exp() + (mu_q - mu_p) ** 2)
                  * torch.exp(-logvar_p) - 1.0).sum(-1)
    ### END SOLUTION
    #: # TODO(vae.2): the closed-form KL between two diagonal Gaussians, summed over d.
    #: raise NotImplementedError("vae.2")


def iwae_from_log_weights(log_w: torch.Tensor, k: int) -> torch.Tensor:
    """IWAE_k per data point from ``log_w`` of shape ``(K, batch)``, K divisible by k.

    The K draws are split into K/k disjoint groups of k; each group gives one
    IWAE_k estimate, log mean exp of its weights, and the groups are averaged.
    So IWAE_1 is the average single-draw bound and IWAE_K uses all draws:
    every k is judged on the same samples. Returns ``(batch,)``.
    """
    K = log_w.shape[0]
    if k < 1 or K % k:
        raise ValueError(f"k must divide the number of draws {K}, got {k}")
    groups = log_w.reshape(K // k, k, -1)
    return (torch.logsumexp(groups, 1) - math.log(k)).mean(0)


def count_active_units(mean: torch.Tensor, threshold: float = 0.01) -> int:
    """Active units (Burda et al. 2016, Sec. 5.2): latent dimensions u whose
    posterior mean varies over the data, Cov_x(E_q[u|x]) > threshold.
    ``mean``: ``(batch, latent_dim)``."""
    if mean.shape[0] < 2:
        return 0
    return int((mean.var(0) > threshold).sum())


class GaussianLayer(nn.Module):
    """A diagonal Gaussian whose mean is a net of the input: ``h -> (mu, logvar)``.

    ``variance="network"``: the net also outputs the log-variance;
    ``"parameter"``: one learned log-variance per output dimension, the same
    for every input (linear-Gaussian models need this); ``"shared"``: one
    learned scalar. Shapes ``(..., in_dim) -> 2 x (..., out_dim)``.
    """

    def __init__(self, in_dim: int, out_dim: int, hidden=(256, 256), activation="silu",
                 variance: str = "network", logvar_range=(-10.0, 4.0)) -> None:
        super().__init__()
        if variance not in ("network", "parameter", "shared"):
            raise ValueError(f"variance must be network, parameter or shared, got {variance!r}")
        self.variance, self.out_dim, self.logvar_range = variance, out_dim, tuple(logvar_range)
        self.net = MLP(in_dim, out_dim * (2 if variance == "network" else 1), hidden, activation)
        if variance != "network":
            self.logvar_raw = nn.Parameter(torch.zeros(out_dim if variance == "parameter" else 1))

    def forward(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.net(h)
        if self.variance == "network":
            mu, raw = out.split(self.out_dim, -1)
        else:
            mu, raw = out, self.logvar_raw.expand_as(out)
        return mu, soft_clamp(raw, *self.logvar_range)


class Decoder(nn.Module):
    """p(x|z): Bernoulli logits or a Gaussian with learned, input-free variance.

    ``log_prob(x, z)`` maps ``x (..., D)`` and ``z (..., L)`` to ``(...)``;
    ``mean(z)`` gives E[x|z], ``(..., D)``.
    """

    def __init__(self, latent_dim: int, data_dim: int, hidden, activation, likelihood: str,
                 decoder_var: str, logvar_range) -> None:
        super().__init__()
        self.likelihood = likelihood
        if likelihood == "bernoulli":
            self.net = MLP(latent_dim, data_dim, hidden, activation)
        else:
            variance = "parameter" if decoder_var == "per_pixel" else "shared"
            self.gauss = GaussianLayer(latent_dim, data_dim, hidden, activation, variance,
                                       logvar_range)

    def log_prob(self, x: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        if self.likelihood == "bernoulli":
            logits = self.net(z)
            return -F.binary_cross_entropy_with_logits(
                logits, x.expand_as(logits), reduction="none").sum(-1)
        mu, logvar = self.gauss(z)
        return log_normal(x, mu, logvar)

    def mean(self, z: torch.Tensor) -> torch.Tensor:
        if self.likelihood == "bernoulli":
            return torch.sigmoid(self.net(z))
        return self.gauss(z)[0]


def check_unit_interval(x: torch.Tensor, likelihood: str) -> None:
    """A Bernoulli likelihood is defined for x in [0, 1] only; say so early."""
    if likelihood == "bernoulli" and (x.min() < 0 or x.max() > 1):
        raise ValueError("batch: the Bernoulli likelihood needs pixel values in [0, 1] "
                         "(set data.pixel_range: unit, or model.likelihood: gaussian)")


# ----------------------------------------------------------------------------
# The model
# ----------------------------------------------------------------------------
@dataclass
class EncoderDecoderConfig:
    """Network and likelihood settings shared by ``VAEConfig`` and ``HVAEConfig``, with their checks."""

    hidden: tuple[int, ...] = (256, 256)
    activation: Literal["relu", "silu", "tanh", "gelu"] = "silu"
    likelihood: Literal["bernoulli", "gaussian"] = "bernoulli"
    decoder_var: Literal["per_pixel", "shared"] = "per_pixel"
    variance: Literal["network", "parameter"] = "network"
    logvar_min: float = -10.0
    logvar_max: float = 4.0
    decoder_logvar_min: float = -6.0
    iwae_k: int = 100

    def __post_init__(self) -> None:
        if any(h < 1 for h in self.hidden):
            raise ValueError(f"hidden sizes must be >= 1, got {list(self.hidden)}")
        if not self.logvar_min < self.logvar_max:
            raise ValueError(f"logvar_min must be < logvar_max, got {self.logvar_min}")
        if not self.decoder_logvar_min < self.logvar_max:
            raise ValueError(f"decoder_logvar_min must be < logvar_max, got "
                             f"{self.decoder_logvar_min}")
        if self.iwae_k < 1:
            raise ValueError(f"iwae_k must be >= 1, got {self.iwae_k}")


@dataclass
class VAEConfig(EncoderDecoderConfig):
    """VAE settings. ``hidden=[]`` makes encoder and decoder affine (linear VAE).

    ``decoder_var`` (Gaussian likelihood): one learned variance per pixel or
    one shared. ``variance``: the encoder's log-variance comes from the net
    (``network``) or is one learned value per latent dimension, the same for
    every x (``parameter``: the exact posterior family of a linear-Gaussian
    model, whose posterior covariance does not depend on x). ``logvar_min/max``: soft-clamp range of the encoder's
    log-variance; ``decoder_logvar_min``: lower end for the Gaussian decoder
    (bounds the density on constant pixels). ``iwae_k``: draws for the
    evaluation bound. ``beta`` weights the KL in the training loss only.
    """

    latent_dim: int = 8
    beta: float = 1.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.latent_dim < 1:
            raise ValueError(f"latent_dim must be >= 1, got {self.latent_dim}")
        if self.beta < 0:
            raise ValueError(f"beta must be >= 0, got {self.beta}")


class VAE(nn.Module):
    """Gaussian-encoder VAE over data of any shape (flattened to ``D`` values).

    ``loss(x)`` is the negative ELBO (nats per data point, batch mean);
    ``elbo(x)``, ``iwae(x, k)`` per point ``(batch,)``; ``sample(n)`` returns
    decoder means ``(n, *data_shape)``.
    """

    Config = VAEConfig

    def __init__(self, cfg: VAEConfig, data_shape: tuple[int, ...]) -> None:
        super().__init__()
        self.cfg, self.data_shape = cfg, tuple(data_shape)
        self.data_dim = math.prod(self.data_shape)
        lat = (cfg.logvar_min, cfg.logvar_max)
        self.encoder = GaussianLayer(self.data_dim, cfg.latent_dim, cfg.hidden, cfg.activation,
                                     cfg.variance, lat)
        self.decoder = Decoder(cfg.latent_dim, self.data_dim, tuple(reversed(cfg.hidden)),
                               cfg.activation, cfg.likelihood, cfg.decoder_var,
                               (cfg.decoder_logvar_min, cfg.logvar_max))
        self.last_terms: dict[str, float] = {}

    @classmethod
    def from_config(cls, cfg: VAEConfig, data_shape: tuple[int, ...]) -> VAE:
        return cls(cfg, data_shape)

    # -- pieces ----------------------------------------------------------------
    def _flat(self, x: torch.Tensor) -> torch.Tensor:
        if tuple(x.shape[1:]) != self.data_shape:
            raise ValueError(f"x must have shape (batch, {', '.join(map(str, self.data_shape))})"
                             f", got {tuple(x.shape)}")
        return x.reshape(len(x), self.data_dim)

    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """q(z|x): ``(batch, *data_shape) -> (mu, logvar)``, each ``(batch, latent_dim)``."""
        return self.encoder(self._flat(x))

    def _terms(self, x: torch.Tensor, num_draws: int = 1):
        """Reparameterized draws and their log-densities, all ``(num_draws, batch)``."""
        flat = self._flat(x)
        mu, logvar = self.encoder(flat)
        eps = torch.randn((num_draws, *mu.shape), device=mu.device, dtype=mu.dtype)
        z = reparameterize(mu, logvar, eps)
        log_px = self.decoder.log_prob(flat, z)
        log_pz = log_normal(z, torch.zeros_like(z), torch.zeros_like(z))
        log_qz = log_normal(z, mu, logvar)
        return log_px, log_pz, log_qz, kl_normal(mu, logvar)

    # -- bounds ----------------------------------------------------------------
    def elbo(self, x: torch.Tensor, num_draws: int = 1) -> torch.Tensor:
        """ELBO per data point, ``(batch,)``: MC reconstruction minus analytic KL."""
        log_px, _, _, kl = self._terms(x, num_draws)
        ### BEGIN SOLUTION vae.3
        return log_px.mean(0) - kl
        ### END SOLUTION
        #: # TODO(vae.3): the ELBO: expected reconstruction log-likelihood minus the KL.
        #: raise NotImplementedError("vae.3")

    def log_weights(self, x: torch.Tensor, k: int) -> torch.Tensor:
        """log p(x, z_j) - log q(z_j|x) for k draws, ``(k, batch)``."""
        log_px, log_pz, log_qz, _ = self._terms(x, k)
        return log_px + log_pz - log_qz

    def iwae(self, x: torch.Tensor, k: int) -> torch.Tensor:
        """IWAE_k per data point (one group of k draws), ``(batch,)``."""
        return iwae_from_log_weights(self.log_weights(x, k), k)

    def loss(self, batch: torch.Tensor) -> torch.Tensor:
        """-(E_q log p(x|z) - beta KL), batch mean, nats per data point."""
        check_unit_interval(batch, self.cfg.likelihood)
        log_px, _, _, kl = self._terms(batch)
        recon, kl = log_px.mean(), kl.mean()
        self.last_terms = {"recon": float(recon.detach()), "kl": float(kl.detach())}
        return -(recon - self.cfg.beta * kl)

    @torch.no_grad()
    def evaluate(self, batch: torch.Tensor) -> dict[str, float]:
        """ELBO and IWAE-k (nats per data point) on the same ``iwae_k`` draws, the
        KL, and the active units of the batch."""
        k = self.cfg.iwae_k
        log_px, log_pz, log_qz, kl = self._terms(batch, k)
        elbo = log_px.mean(0) - kl
        iwae = iwae_from_log_weights(log_px + log_pz - log_qz, k)
        mu, _ = self.encode(batch)
        return {"elbo": float(elbo.mean()), f"iwae{k}": float(iwae.mean()),
                "kl": float(kl.mean()), "active_units": float(count_active_units(mu))}

    @torch.no_grad()
    def sample(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """Decoder means E[x|z] at z ~ N(0, I): ``(n, *data_shape)``."""
        p = next(self.parameters())
        z = torch.randn(n, self.cfg.latent_dim, generator=generator, device=p.device,
                        dtype=p.dtype)
        return self.decoder.mean(z).reshape(n, *self.data_shape)

    @torch.no_grad()
    def reconstruct(self, x: torch.Tensor) -> torch.Tensor:
        """Decoder mean at the posterior mean, ``(batch, *data_shape)``."""
        mu, _ = self.encode(x)
        return self.decoder.mean(mu).reshape(x.shape)

    def linear_gaussian_marginal(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Exact p(x) = N(b, W W^T + diag sigma^2) of a linear-Gaussian VAE.

        Needs ``hidden=[]`` and a Gaussian likelihood. Returns mean ``(D,)`` and
        covariance ``(D, D)``.
        """
        if self.cfg.hidden or self.cfg.likelihood != "gaussian":
            raise ValueError("linear_gaussian_marginal needs model.hidden=[] and a gaussian "
                             "likelihood")
        return linear_marginal(self.decoder.gauss, torch.zeros(self.cfg.latent_dim),
                               torch.eye(self.cfg.latent_dim))


def linear_marginal(layer: GaussianLayer, mean: torch.Tensor, cov: torch.Tensor):
    """Push N(mean, cov) through an affine ``GaussianLayer`` with input-free
    variance: returns ``(A mean + a, A cov A^T + diag var)``."""
    if layer.variance == "network":
        raise ValueError("linear_marginal needs a layer with variance parameter or shared")
    lin = layer.net.net[0]
    with torch.no_grad():
        a, b = lin.weight.double(), lin.bias.double()
        var = soft_clamp(layer.logvar_raw.double(), *layer.logvar_range).exp()
        var = var.expand(layer.out_dim)
        return a @ mean.double() + b, a @ cov.double() @ a.T + torch.diag(var)
