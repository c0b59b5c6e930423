"""Training losses and the variational bound, term by term.

The diffusion model is a hierarchical VAE with the fixed encoder of
``process.py``, so its negative ELBO splits into the course's three terms
(Eq. 33; Ho et al. 2020 Eq. 5, in this package's index convention where code
step ``t`` is the paper's ``t + 1``):

    -ELBO = E[-log p(x_0 | x at t=0)]                              reconstruction
          + KL(q(x at T-1 | x_0) || N(0, I))                        prior matching
          + sum_{t=1}^{T-1} E KL(q(x_{t-1} | x_t, x_0) || p(x_{t-1} | x_t))  denoising matching

The sum is estimated without bias by one uniformly drawn ``t`` per example,
times ``T - 1``. The continuous-time VDM (Kingma et al. 2021, Eq. 17) replaces
the sum by ``0.5 E_t[gamma'(t) ||eps - eps_hat(z_t, t)||^2]`` with antithetic
(low-discrepancy) times ``t_i = (u + i/B) mod 1``.

Discrete data, stated once: ``K`` levels ``k = 0..K-1`` sit at the bin centres
``x = lo + k (hi - lo)/(K - 1)``; the decoder is a Gaussian discretised over
those bins, the outer bins reaching to infinity (Ho et al. 2020, Eq. 13). It is
a proper probability mass function, so the bound is on the *discrete*
log-likelihood and no dequantisation noise is added:
``bits/dim = -ELBO / (D ln 2)``. For continuous data (``levels=None``) the
decoder is a Gaussian density and the bound is on a density (no bits/dim).

Every term is returned per example, shape ``(batch,)``, in nats, as a cost.
"""

from __future__ import annotations

import math

import torch

from .process import expand, from_x0_eps, q_posterior, q_sample, to_x0_eps

# ---------------------------------------------------------------------------
# Decoders and Gaussian KL


def _sum_dims(x: torch.Tensor) -> torch.Tensor:
    return x.reshape(x.shape[0], -1).sum(1)


def gaussian_log_prob(x: torch.Tensor, mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    """``log N(x; mean, std^2)`` summed over all but the first dim: ``(batch, ...) -> (batch,)``."""
    std = expand(std, x)
    return _sum_dims(-0.5 * ((x - mean) / std) ** 2 - torch.log(std) - 0.5 * math.log(2 * math.pi))


def discretized_gaussian_log_prob(x: torch.Tensor, mean: torch.Tensor, std, levels: int,
                                  lo: float = -1.0, hi: float = 1.0) -> torch.Tensor:
    """``log P(x)`` of ``N(mean, std^2)`` discretised over ``levels`` bins of ``[lo, hi]``.

    Bin ``k`` covers ``x_k +- delta/2``, ``delta = (hi - lo)/(levels - 1)``, the
    first and last extended to ``-inf``/``+inf``. The mass ``Phi(b) - Phi(a)`` is
    taken in the log domain on the tail where it does not cancel, and where it
    underflows even there the midpoint rule ``delta * pdf`` is used: the result is
    finite for every finite input.

    Args:
        x: ``(batch, ...)`` on the bin centres; mean: same shape; std: ``(batch,)`` or scalar.
    Returns:
        ``(batch,)``.
    """
    if levels < 2:
        raise ValueError(f"levels: need at least 2 levels, got {levels}")
    std = expand(std, x)
    delta = (hi - lo) / (levels - 1)
    a = (x - delta / 2 - mean) / std
    b = (x + delta / 2 - mean) / std
    # Outer bins reach to -+inf; a finite stand-in at least 40 standard deviations out
    # (Phi(-40) ~ 1e-350) keeps every gradient finite (log_ndtr's derivative at -inf is NaN).
    a = torch.where(x < lo + delta / 2, torch.minimum(b - 1, torch.full_like(b, -40.0)), a)
    b = torch.where(x > hi - delta / 2, torch.maximum(a + 1, torch.full_like(a, 40.0)), b)
    # Work on the side of zero where the larger CDF is small: flip when a > 0.
    flip = a > 0
    lo_z, hi_z = torch.where(flip, -b, a), torch.where(flip, -a, b)
    log_hi = torch.special.log_ndtr(hi_z)
    log_lo = torch.special.log_ndtr(lo_z)
    log_mass = log_hi + torch.log(-torch.expm1((log_lo - log_hi).clamp(max=0.0)))
    centre = (x - mean) / std
    midpoint = (math.log(delta) - torch.log(std) - 0.5 * centre ** 2 - 0.5 * math.log(2 * math.pi))
    log_mass = torch.where(torch.isfinite(log_mass), log_mass, midpoint)
    return _sum_dims(log_mass)


def gaussian_kl(mean_q, var_q, mean_p, var_p) -> torch.Tensor:
    """``KL(N(mean_q, var_q I) || N(mean_p, var_p I))`` summed over dims: ``(batch,)``.

    Args:
        mean_q, mean_p: ``(batch, ...)``; var_q, var_p: ``(batch,)`` (or scalars).
    """
    var_q, var_p = expand(var_q, mean_q), expand(var_p, mean_q)
    per_dim = 0.5 * (torch.log(var_p / var_q) + var_q / var_p - 1) \
        + 0.5 * (mean_q - mean_p) ** 2 / var_p
    return _sum_dims(per_dim.expand_as(mean_q))


def _decoder_nll(x0, mean, std, levels, data_range):
    if levels is None:
        return -gaussian_log_prob(x0, mean, std)
    return -discretized_gaussian_log_prob(x0, mean, std, levels, *data_range)


def _randint(high: int, n: int, generator, device) -> torch.Tensor:
    gdev = generator.device if generator is not None else device
    return torch.randint(0, high, (n,), generator=generator, device=gdev).to(device)


def _randn_like(x, generator):
    gdev = generator.device if generator is not None else x.device
    return torch.randn(x.shape, generator=generator, device=gdev, dtype=x.dtype).to(x.device)


def bits_per_dim(nats: torch.Tensor, dim: int) -> torch.Tensor:
    """Convert a per-example cost in nats over ``dim`` discrete values to bits/dim."""
    return nats / (dim * math.log(2.0))


# ---------------------------------------------------------------------------
# Discrete time (DDPM)


def simple_loss(model, schedule, x0: torch.Tensor, prediction: str = "eps",
                generator: torch.Generator | None = None) -> torch.Tensor:
    """Ho et al. (2020) Eq. 14: ``E_{t, eps} ||target - model(x_t, t)||^2`` (mean over all).

    ``t`` uniform on ``{0..T-1}``; the target is ``eps`` (the paper), or ``x0``
    / ``v`` for those parameterisations (same weighting, unweighted MSE).

    Args:
        x0: ``(batch, ...)``.
    Returns:
        scalar.
    """
    t = _randint(schedule.T, x0.shape[0], generator, x0.device)
    eps = _randn_like(x0, generator)
    x_t = q_sample(schedule, x0, t, eps)
    target = from_x0_eps(x0, eps, schedule.alpha(t), schedule.sigma(t), prediction)
    return ((model(x_t, t) - target) ** 2).mean()


def elbo_terms(model, schedule, x0: torch.Tensor, prediction: str = "eps",
               variance: str = "posterior", levels: int | None = None,
               data_range: tuple[float, float] = (-1.0, 1.0),
               generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
    """The three terms of the discrete-time negative ELBO, each ``(batch,)`` in nats.

    Args:
        x0: ``(batch, ...)``.
        variance: the reverse variance: ``"posterior"`` (``beta~_t``) or ``"beta"``.
        levels: number of discrete data levels (``None``: continuous data).
    Returns:
        ``{"recon", "prior", "diffusion", "nelbo"}``. The decoder at ``t = 0`` is
        ``N(x0_hat, beta(0))`` (Ho et al. 2020, Sec. 3.3), discretised if ``levels``.
    """
    if variance not in ("posterior", "beta"):
        raise ValueError(f"variance: must be 'posterior' or 'beta', got {variance!r}")
    B, T, device = x0.shape[0], schedule.T, x0.device
    # Prior matching: q(x_{T-1} | x_0) = N(alpha x_0, sigma^2) against N(0, I).
    t_last = torch.full((B,), T - 1, device=device, dtype=torch.long)
    prior = gaussian_kl(expand(schedule.alpha(t_last), x0) * x0, schedule.sigma2(t_last).to(x0.dtype),
                        torch.zeros_like(x0), torch.ones(B, dtype=x0.dtype, device=device))
    # Reconstruction at code step 0 (the paper's x_1).
    t0 = torch.zeros(B, dtype=torch.long, device=device)
    x_1 = q_sample(schedule, x0, t0, _randn_like(x0, generator))
    x0_hat, _ = to_x0_eps(model(x_1, t0), x_1, schedule.alpha(t0), schedule.sigma(t0), prediction)
    recon = _decoder_nll(x0, x0_hat, schedule.beta(t0).sqrt().to(x0.dtype), levels, data_range)
    # Denoising matching: (T - 1) KL_t at one t ~ U{1..T-1} per example.
    if T > 1:
        t = 1 + _randint(T - 1, B, generator, device)
        x_t = q_sample(schedule, x0, t, _randn_like(x0, generator))
        mean_q, var_q = q_posterior(schedule, x0, x_t, t)
        x0_hat, _ = to_x0_eps(model(x_t, t), x_t, schedule.alpha(t), schedule.sigma(t), prediction)
        mean_p, _ = q_posterior(schedule, x0_hat, x_t, t)
        var_p = var_q if variance == "posterior" else schedule.beta(t).to(x0.dtype)
        diffusion = (T - 1) * gaussian_kl(mean_q, var_q, mean_p, var_p)
    else:
        diffusion = torch.zeros_like(prior)
    return {"recon": recon, "prior": prior, "diffusion": diffusion,
            "nelbo": recon + prior + diffusion}


# ---------------------------------------------------------------------------
# Continuous time (VDM)


def antithetic_times(n: int, generator: torch.Generator | None = None,
                     device=None, dtype=torch.float32) -> torch.Tensor:
    """``t_i = (u + i/n) mod 1``: ``n`` stratified times in ``[0, 1)`` from one uniform ``u``."""
    gdev = generator.device if generator is not None else device
    u = torch.rand((), generator=generator, device=gdev).to(device)
    return torch.remainder(u + torch.arange(n, device=device) / n, 1.0).to(dtype)


def vdm_terms(model, schedule, x0: torch.Tensor, prediction: str = "eps",
              levels: int | None = None, data_range: tuple[float, float] = (-1.0, 1.0),
              antithetic: bool = True,
              generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
    """Continuous-time negative ELBO of Kingma et al. (2021), term by term, ``(batch,)``.

    ``diffusion = 0.5 gamma'(t) ||eps - eps_hat(z_t, t)||^2`` (Eq. 17), the prior
    ``KL(q(z_1|x) || N(0,I))`` and ``recon = -log p(x | z_0)`` with the decoder
    ``N(z_0/alpha_0, (sigma_0/alpha_0)^2)``, discretised if ``levels``.
    ``schedule`` needs ``gamma(t)`` and ``gamma_prime(t)``; gradients flow into
    a learned schedule.
    """
    B, device, dtype = x0.shape[0], x0.device, x0.dtype
    if antithetic:
        t = antithetic_times(B, generator, device, dtype)
    else:
        gdev = generator.device if generator is not None else device
        t = torch.rand(B, generator=generator, device=gdev).to(device=device, dtype=dtype)
    gamma_t = schedule.gamma(t).to(dtype)
    alpha_t = torch.sqrt(torch.sigmoid(-gamma_t))
    sigma_t = torch.sqrt(torch.sigmoid(gamma_t))
    eps = _randn_like(x0, generator)
    z_t = expand(alpha_t, x0) * x0 + expand(sigma_t, x0) * eps
    _, eps_hat = to_x0_eps(model(z_t, t), z_t, alpha_t, sigma_t, prediction)
    diffusion = 0.5 * schedule.gamma_prime(t).to(dtype) * _sum_dims((eps - eps_hat) ** 2)
    ends = torch.tensor([0.0, 1.0], device=device, dtype=dtype)
    gamma_0, gamma_1 = schedule.gamma(ends).to(dtype)
    # Prior: q(z_1|x) = N(alpha_1 x, sigma_1^2) against N(0, I).
    prior = gaussian_kl(torch.sqrt(torch.sigmoid(-gamma_1)) * x0, torch.sigmoid(gamma_1),
                        torch.zeros_like(x0), torch.ones((), dtype=dtype, device=device))
    # Reconstruction from z_0; mean z_0/alpha_0 = x + exp(gamma_0/2) eps0 (sigma/alpha = e^{gamma/2}).
    scale = torch.exp(0.5 * gamma_0)
    mean = x0 + scale * _randn_like(x0, generator)
    recon = _decoder_nll(x0, mean, scale, levels, data_range)
    return {"recon": recon, "prior": prior.expand(B) if prior.dim() == 0 else prior,
            "diffusion": diffusion, "nelbo": recon + prior + diffusion}


__all__ = [
    "gaussian_log_prob",
    "discretized_gaussian_log_prob",
    "gaussian_kl",
    "bits_per_dim",
    "simple_loss",
    "elbo_terms",
    "antithetic_times",
    "vdm_terms",
]
