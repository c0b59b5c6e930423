"""The Markovian hierarchical VAE: T latent layers, each tied only to its neighbours.

Generative model, top-down (z_0 = x):

    p(x, z_1..z_T) = p(z_T) prod_{t=2..T} p(z_{t-1} | z_t) p(x | z_1),   p(z_T) = N(0, I)

Inference model, bottom-up:  q(z_1..z_T | x) = q(z_1 | x) prod_{t=2..T} q(z_t | z_{t-1}).
All conditionals are diagonal Gaussians (decoder: Bernoulli or Gaussian). This
is the hierarchy that, with fixed linear encoders, becomes a diffusion model
(Luo 2022, "Understanding Diffusion Models", Eq. 23-29).

ELBO per data point, with one reparameterized path z_1 .. z_T ~ q:

    ELBO = E_q[log p(x|z_1)] - sum_t KL_t,
    KL_t = E_q[log q(z_t|z_{t-1}) - log p(z_t|z_{t+1})]   (t < T, single-draw MC)
    KL_T = E_q[KL(q(z_T|z_{T-1}) || N(0, I))]              (closed form given z_{T-1})

Only the top term has a closed form: below it, p(z_t|z_{t+1}) is evaluated at
a z_{t+1} drawn *given* z_t, so the analytic Gaussian KL would be the wrong
quantity. Each KL_t is logged separately (``kl_1`` ... ``kl_T``).

Against posterior collapse the training loss (not the reported ELBO) uses
KL warm-up, beta = min(1, updates / kl_warmup_steps) (Sønderby et al. 2016),
and free bits per layer, max(lambda, batch-mean KL_t) (Kingma et al. 2016,
Eq. 15). Active units per layer follow Burda et al. (2016), with E_q[z_t|x]
taken along the mean path mu_t(mu_{t-1}(... mu_1(x))) (exact for linear layers).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from diffusion_course.models.vae import (
    Decoder,
    EncoderDecoderConfig,
    GaussianLayer,
    check_unit_interval,
    iwae_from_log_weights,
    kl_normal,
    linear_marginal,
    log_normal,
    reparameterize,
)

__all__ = ["HierarchicalVAE", "HVAEConfig", "ACTIVE_THRESHOLD"]


@dataclass
class HVAEConfig(EncoderDecoderConfig):
    """HVAE settings. ``latent_dims`` lists z_1 (next to x) ... z_T (top); T = its length.

    ``variance``: how every latent Gaussian gets its log-variance: from the
    net (``network``) or as a learned per-dimension parameter
    (``parameter``; with ``hidden=[]`` the model is linear-Gaussian and its
    exact likelihood is available). ``kl_warmup_steps`` (0 = off) and
    ``free_bits`` (nats per layer, 0 = off) shape the training loss only.
    """

    latent_dims: tuple[int, ...] = (16, 8)
    kl_warmup_steps: int = 0
    free_bits: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.latent_dims or any(d < 1 for d in self.latent_dims):
            raise ValueError(f"latent_dims must be a non-empty list of sizes >= 1, got "
                             f"{list(self.latent_dims)}")
        if self.kl_warmup_steps < 0:
            raise ValueError(f"kl_warmup_steps must be >= 0, got {self.kl_warmup_steps}")
        if self.free_bits < 0:
            raise ValueError(f"free_bits must be >= 0, got {self.free_bits}")


# Burda et al. (2016, Sec. 5.2): a unit is active when Cov_x(E_q[u|x]) exceeds 10^-2
ACTIVE_THRESHOLD = 0.01


class HierarchicalVAE(nn.Module):
    """Markovian HVAE over data of any shape (flattened to ``D`` values).

    ``loss(x)``: negative (warmed-up, free-bits) ELBO, batch mean;
    ``elbo(x)``, ``iwae(x, k)``: ``(batch,)`` in nats; ``sample(n)``:
    decoder means ``(n, *data_shape)`` after ancestral sampling of z_T .. z_1.
    """

    Config = HVAEConfig

    def __init__(self, cfg: HVAEConfig, data_shape: tuple[int, ...]) -> None:
        super().__init__()
        self.cfg, self.data_shape = cfg, tuple(data_shape)
        self.data_dim = math.prod(self.data_shape)
        dims, lat = list(cfg.latent_dims), (cfg.logvar_min, cfg.logvar_max)
        below = [self.data_dim, *dims[:-1]]  # the input of each q(z_t | z_{t-1})
        enc_var = "network" if cfg.variance == "network" else "parameter"
        # q(z_t | z_{t-1}), t = 1..T
        self.encoders = nn.ModuleList(
            GaussianLayer(i, o, cfg.hidden, cfg.activation, enc_var, lat)
            for i, o in zip(below, dims))
        # p(z_{t-1} | z_t), t = 2..T (priors[t-2] produces z_{t-1})
        self.priors = nn.ModuleList(
            GaussianLayer(dims[t], dims[t - 1], tuple(reversed(cfg.hidden)), cfg.activation,
                          enc_var, lat) for t in range(1, len(dims)))
        self.decoder = Decoder(dims[0], self.data_dim, tuple(reversed(cfg.hidden)),
                               cfg.activation, cfg.likelihood, cfg.decoder_var,
                               (cfg.decoder_logvar_min, cfg.logvar_max))
        # optimizer updates seen, for KL warm-up; a buffer so checkpoints keep it
        self.register_buffer("num_updates", torch.zeros((), dtype=torch.long))
        self.last_terms: dict[str, float] = {}

    @classmethod
    def from_config(cls, cfg: HVAEConfig, data_shape: tuple[int, ...]) -> HierarchicalVAE:
        return cls(cfg, data_shape)

    @property
    def num_layers(self) -> int:
        return len(self.cfg.latent_dims)

    def _flat(self, x: torch.Tensor) -> torch.Tensor:
        if tuple(x.shape[1:]) != self.data_shape:
            raise ValueError(f"x must have shape (batch, {', '.join(map(str, self.data_shape))})"
                             f", got {tuple(x.shape)}")
        return x.reshape(len(x), self.data_dim)

    # -- one reparameterized path and its terms -------------------------------
    def _terms(self, x: torch.Tensor, num_draws: int = 1):
        """Returns ``log p(x|z_1)`` ``(K, batch)``, the per-layer KL estimates
        (list of T tensors ``(K, batch)``) and the log weights ``(K, batch)``."""
        flat = self._flat(x)
        h = flat.expand(num_draws, *flat.shape)
        zs, qs = [], []
        for enc in self.encoders:
            mu, logvar = enc(h)
            h = reparameterize(mu, logvar, torch.randn_like(mu))
            zs.append(h)
            qs.append((mu, logvar))
        log_px = self.decoder.log_prob(flat, zs[0])
        kls, log_w = [], log_px
        for t in range(self.num_layers - 1):  # layers 1 .. T-1 (0-based t)
            mu_p, logvar_p = self.priors[t](zs[t + 1])
            ### BEGIN SOLUTION vae.4
            log_q = log_normal(zs[t], *qs[t])
            log_p = log_normal(zs[t], mu_p, logvar_p)
            kls.append(log_q - log_p)
            ### END SOLUTION
            #: # TODO(vae.4): this level's one-draw KL estimate, log q(z_t | z_{t-1}) - log p(z_t | z_{t+1}).
            #: raise NotImplementedError("vae.4")
            log_w = log_w + log_p - log_q
        mu_T, logvar_T = qs[-1]
        kls.append(kl_normal(mu_T, logvar_T))  # closed form given z_{T-1}
        z_T = zs[-1]
        log_w = log_w + log_normal(z_T, torch.zeros_like(z_T), torch.zeros_like(z_T)) \
            - log_normal(z_T, mu_T, logvar_T)
        return log_px, kls, log_w

    # -- bounds ----------------------------------------------------------------
    def elbo(self, x: torch.Tensor, num_draws: int = 1) -> torch.Tensor:
        """ELBO per data point, ``(batch,)`` (averaged over ``num_draws`` paths)."""
        log_px, kls, _ = self._terms(x, num_draws)
        return (log_px - sum(kls)).mean(0)

    def log_weights(self, x: torch.Tensor, k: int) -> torch.Tensor:
        """log p(x, z_{1:T}) - log q(z_{1:T}|x) for k paths, ``(k, batch)``."""
        return self._terms(x, k)[2]

    def iwae(self, x: torch.Tensor, k: int) -> torch.Tensor:
        """IWAE_k per data point (one group of k paths), ``(batch,)``."""
        return iwae_from_log_weights(self.log_weights(x, k), k)

    def kl_weight(self) -> float:
        """beta of the KL warm-up at the current update count (1 without warm-up)."""
        if not self.cfg.kl_warmup_steps:
            return 1.0
        return min(1.0, float(self.num_updates) / self.cfg.kl_warmup_steps)

    def loss(self, batch: torch.Tensor) -> torch.Tensor:
        """-(E log p(x|z_1) - beta sum_t max(free_bits, KL_t)), batch mean."""
        check_unit_interval(batch, self.cfg.likelihood)
        log_px, kls, _ = self._terms(batch)
        recon = log_px.mean()
        kl_means = [kl.mean() for kl in kls]
        penalty = sum(torch.clamp(kl, min=self.cfg.free_bits) for kl in kl_means)
        beta = self.kl_weight()
        if self.training:
            self.num_updates += 1
        self.last_terms = {"recon": float(recon.detach()), "beta": beta,
                           **{f"kl_{t + 1}": float(kl.detach()) for t, kl in enumerate(kl_means)}}
        return -(recon - beta * penalty)

    @torch.no_grad()
    def mean_path(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Posterior means along the mean path, one ``(batch, d_t)`` per layer."""
        h, out = self._flat(x), []
        for enc in self.encoders:
            h = enc(h)[0]
            out.append(h)
        return out

    @torch.no_grad()
    def unit_activity(self, x: torch.Tensor, num_draws: int = 100) -> list[torch.Tensor]:
        """Burda et al. (2016, Sec. 5.2)'s activity A_u = Cov_x(E_q[z_u | x]) per layer, ``(d_t,)``.

        For layer 1, E_q[z_1 | x] is the encoder mean mu_1(x). Above it the
        posterior mean marginalizes the layers below, E_q[z_t | x] =
        E_{z_{t-1} ~ q(z_{t-1}|x)}[mu_t(z_{t-1})]: estimated from ``num_draws``
        ancestral draws, and its Monte Carlo noise (the within-x variance over
        the draws, divided by ``num_draws``) subtracted from the variance over
        x, so noise alone does not make a unit look active. Plugging the lower
        means into mu_t (the "mean path") measures something else: a mu_t that
        varies with z_{t-1}'s noise but not with x would count as active. Units
        with A_u > 0.01 are active; for the top layer each one carries at least
        A_u / 2 nats of KL (Jensen), so the count agrees with ``kl_T``.
        ``x``: ``(batch, *data_shape)`` with batch >= 2.
        """
        flat = self._flat(x)
        if len(flat) < 2:
            return [torch.zeros(d, device=flat.device) for d in self.cfg.latent_dims]
        h = flat.expand(num_draws, *flat.shape)
        out = []
        for t, enc in enumerate(self.encoders):
            mu, logvar = enc(h)  # (K, batch, d_t)
            if t == 0:  # no randomness below layer 1: every draw has the same mean
                out.append(mu[0].var(0))
            else:
                noise = mu.var(0).mean(0) / num_draws if num_draws > 1 else 0.0
                out.append((mu.mean(0).var(0) - noise).clamp(min=0.0))
            h = mu + torch.exp(0.5 * logvar) * torch.randn_like(mu)
        return out

    @torch.no_grad()
    def evaluate(self, batch: torch.Tensor) -> dict[str, float]:
        """ELBO, IWAE-k (same ``iwae_k`` paths), per-layer KL and active units."""
        k = self.cfg.iwae_k
        log_px, kls, log_w = self._terms(batch, k)
        out = {"elbo": float((log_px - sum(kls)).mean()),
               f"iwae{k}": float(iwae_from_log_weights(log_w, k).mean())}
        for t, kl in enumerate(kls):
            out[f"kl_{t + 1}"] = float(kl.mean())
        for t, activity in enumerate(self.unit_activity(batch, k)):
            out[f"active_{t + 1}"] = float((activity > ACTIVE_THRESHOLD).sum())
        return out

    @torch.no_grad()
    def sample(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """Ancestral sampling z_T ~ N(0, I), z_{t-1} ~ p(z_{t-1}|z_t); decoder means
        E[x|z_1], ``(n, *data_shape)``."""
        p = next(self.parameters())
        z = torch.randn(n, self.cfg.latent_dims[-1], generator=generator, device=p.device,
                        dtype=p.dtype)
        for prior in reversed(self.priors):
            mu, logvar = prior(z)
            eps = torch.randn(mu.shape, generator=generator, device=p.device, dtype=p.dtype)
            z = reparameterize(mu, logvar, eps)
        return self.decoder.mean(z).reshape(n, *self.data_shape)

    @torch.no_grad()
    def reconstruct(self, x: torch.Tensor) -> torch.Tensor:
        """Decoder mean at the mean of q(z_1|x), ``(batch, *data_shape)``."""
        return self.decoder.mean(self.mean_path(x)[0]).reshape(x.shape)

    def linear_gaussian_marginal(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Exact Gaussian p(x) of a linear-Gaussian HVAE (``hidden=[]``,
        ``variance: parameter``, Gaussian likelihood): mean ``(D,)``, covariance
        ``(D, D)``, by pushing N(0, I) down through every affine layer."""
        if self.cfg.hidden or self.cfg.variance != "parameter" or \
                self.cfg.likelihood != "gaussian":
            raise ValueError("linear_gaussian_marginal needs hidden=[], variance=parameter and "
                             "a gaussian likelihood")
        d = self.cfg.latent_dims[-1]
        mean, cov = torch.zeros(d), torch.eye(d)
        for prior in reversed(self.priors):
            mean, cov = linear_marginal(prior, mean, cov)
        return linear_marginal(self.decoder.gauss, mean, cov)
