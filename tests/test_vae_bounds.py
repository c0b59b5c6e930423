"""Bounds against exact likelihoods: linear-Gaussian VAE / HVAE on probabilistic-PCA data.

With affine nets and input-free variances the models are linear-Gaussian, so
log p(x) is a closed-form Gaussian (``linear_gaussian_marginal``), and the
maximum-likelihood PPCA fit is closed form too (Tipping & Bishop 1999, Eq. 7-8):
sigma^2 = mean of the d - k smallest eigenvalues of the sample covariance,
W W^T = U_k (Lambda_k - sigma^2) U_k^T. A trained model must reach that
likelihood, and its bounds must obey ELBO ~ IWAE_1 <= IWAE_10 <= IWAE_100 <= log p(x).

Training maximizes the ELBO at fixed reparameterization noise (common random
numbers, 4 draws per point) with L-BFGS: a smooth sample-average objective
that L-BFGS solves in tens of iterations, where Adam needs thousands of
noisy steps to settle the slow rotation direction of the decoder.
"""

import functools
import math

import pytest
import torch

from diffusion_course.models.hvae import HierarchicalVAE, HVAEConfig
from diffusion_course.models.vae import VAE, VAEConfig, iwae_from_log_weights

D, K, N = 10, 2, 500


def ppca_data(seed=0):
    g = torch.Generator().manual_seed(seed)
    w = torch.randn(D, K, generator=g) * torch.tensor([1.0, 0.5])
    mu = torch.randn(D, generator=g)
    z = torch.randn(N, K, generator=g)
    return (z @ w.T + mu + 0.5**0.5 * torch.randn(N, D, generator=g)).double()


def gaussian_loglik(x, mean, cov):
    """Per-point exact log N(x; mean, cov), ``(N,)``."""
    return torch.distributions.MultivariateNormal(mean, cov).log_prob(x)


def ppca_mle_loglik(x):
    """Mean log-likelihood of the closed-form PPCA maximum-likelihood fit."""
    s = torch.cov(x.T, correction=0)
    lam, u = torch.linalg.eigh(s)
    lam, u = lam.flip(0), u.flip(1)
    sigma2 = lam[K:].mean()
    w = u[:, :K] * (lam[:K] - sigma2).sqrt()
    cov = w @ w.T + sigma2 * torch.eye(D, dtype=x.dtype)
    return gaussian_loglik(x, x.mean(0), cov).mean().item()


def make(kind):
    if kind == "vae":
        cfg = VAEConfig(latent_dim=K, hidden=(), likelihood="gaussian", decoder_var="shared",
                        variance="parameter")
        return VAE(cfg, (D,)).double()
    cfg = HVAEConfig(latent_dims=(K, K), hidden=(), likelihood="gaussian",
                     decoder_var="shared", variance="parameter")
    return HierarchicalVAE(cfg, (D,)).double()


def fit(model, x, iters):
    torch.manual_seed(0)
    opt = torch.optim.LBFGS(model.parameters(), lr=1, max_iter=iters, history_size=50,
                            line_search_fn="strong_wolfe", tolerance_grad=1e-10,
                            tolerance_change=1e-14)

    def closure():
        torch.manual_seed(1)  # the same noise every evaluation: a fixed smooth objective
        opt.zero_grad()
        loss = -model.elbo(x, 4).mean()
        loss.backward()
        return loss

    opt.step(closure)
    return model


def exact_loglik(model, x):
    mean, cov = model.linear_gaussian_marginal()
    return gaussian_loglik(x, mean, cov)


@functools.cache
def fitted(kind, iters):
    return fit(make(kind), ppca_data(), iters)


@pytest.fixture(scope="module")
def data():
    return ppca_data()


@pytest.fixture(scope="module", params=["vae", "hvae"])
def trained(request):
    return fitted(request.param, 150)


def test_marginal_matches_monte_carlo(data):
    """linear_gaussian_marginal against the model's own ancestral samples."""
    model = make("hvae")
    mean, cov = model.linear_gaussian_marginal()
    gen = torch.Generator().manual_seed(3)
    # sample() returns decoder means; add the decoder noise to get x ~ p(x)
    n = 40000
    with torch.no_grad():
        m = model.sample(n, gen)
        _, logvar = model.decoder.gauss(torch.zeros(1, K, dtype=torch.float64))
        x = m + logvar.exp().sqrt() * torch.randn(n, D, generator=gen, dtype=torch.float64)
    se = (torch.diagonal(cov) / n).sqrt()
    assert ((x.mean(0) - mean).abs() < 5 * se).all()  # 5 standard errors per coordinate
    # covariance entries: SE of a sample covariance ~ sqrt((S_ii S_jj + S_ij^2)/n)
    sd = torch.diagonal(cov).sqrt()
    se_cov = ((sd[:, None] * sd[None, :]) ** 2 + cov**2).div(n).sqrt()
    assert ((torch.cov(x.T) - cov).abs() < 5 * se_cov).all()


def test_trained_loglik_reaches_ppca_mle(trained, data):
    mle = ppca_mle_loglik(data)
    ll = exact_loglik(trained, data).mean().item()
    # The model family contains the MLE and nothing better: within 1e-6 above it
    # (round-off), at most 0.05 nats/point below it (the tolerance).
    assert ll <= mle + 1e-6
    assert mle - ll < 0.05


@pytest.mark.parametrize("iters", [8, 150], ids=["partly_trained", "trained"])
@pytest.mark.parametrize("kind", ["vae", "hvae"])
def test_bound_ordering(kind, iters, data):
    model = fitted(kind, iters)
    torch.manual_seed(7)
    with torch.no_grad():
        log_w = model.log_weights(data, 100)  # (100, N): all bounds on the same draws
        elbo = model.elbo(data, 100)
    exact = exact_loglik(model, data)
    iw = {k: iwae_from_log_weights(log_w, k) for k in (1, 10, 100)}
    # Jensen on the same draws: exact inequalities, point by point.
    assert (iw[1] <= iw[10] + 1e-9).all() and (iw[10] <= iw[100] + 1e-9).all()
    gaps = {k: exact - iw[k] for k in iw}
    # log p(x) >= IWAE_100 in expectation: the mean gap is >= -4 standard errors.
    g100 = gaps[100]
    assert g100.mean() > -4 * g100.std() / math.sqrt(N)
    # The gap closes as k grows (strictly, for a posterior that is not exact).
    assert gaps[1].mean() > gaps[10].mean() > gaps[100].mean()
    # ELBO (analytic top KL, fresh draws) and IWAE_1 estimate the same number:
    # they agree within 4 standard errors, and the ELBO is below log p(x).
    diff = elbo - iw[1]
    assert diff.mean().abs() < 4 * diff.std() / math.sqrt(N) + 1e-12
    assert (exact - elbo).mean() > -4 * (exact - elbo).std() / math.sqrt(N)
    if iters == 8:
        # Under-trained: the posterior is visibly wrong, the k=1 gap well above noise.
        assert gaps[1].mean() > 10 * gaps[1].std() / math.sqrt(N)
