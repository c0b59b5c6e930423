"""posteriordb targets: log densities against scipy.stats, gradients against autograd,
and HMC with adaptation reproducing the reference means and standard deviations."""

import math

import numpy as np
import pytest
import torch

from diffusion_course.samplers import diagnostics as D
from diffusion_course.samplers.posteriordb import POSTERIORS, load_posterior

stats = pytest.importorskip("scipy.stats")


# ---------------------------------------------------------------------------
# Independent log densities, one point at a time, from the model statements
# in each data folder's README.


def scipy_log_density(name, x):
    p = load_posterior(name)
    if name.startswith("eight_schools"):
        z, mu, tau = x[:8], x[8], math.exp(x[9])
        theta = mu + tau * z
        return (stats.norm.logpdf(z).sum() + stats.norm.logpdf(mu, 0, 5)
                + stats.halfcauchy.logpdf(tau, scale=5) + x[9]
                + stats.norm.logpdf(p.y.numpy(), theta, p.sigma.numpy()).sum())
    w, sigma = x[:-1], math.exp(x[-1])
    Z, y = p.Z.numpy(), p.y.numpy()
    if name.startswith("kidiq"):  # flat prior on beta
        prior = stats.halfcauchy.logpdf(sigma, scale=2.5)
    elif name.startswith("sblrc"):
        prior = stats.norm.logpdf(w, 0, 10).sum() + stats.halfnorm.logpdf(sigma, scale=10)
    else:  # arK: build the lagged regression directly from the series
        prior = stats.norm.logpdf(w, 0, 10).sum() + stats.halfcauchy.logpdf(sigma, scale=2.5)
        series = np.array(load_json_y(name))
        k = len(w) - 1
        means = [w[0] + sum(w[j] * series[t - j] for j in range(1, k + 1))
                 for t in range(k, len(series))]
        return prior + x[-1] + stats.norm.logpdf(series[k:], means, sigma).sum()
    return prior + x[-1] + stats.norm.logpdf(y, Z @ w, sigma).sum()


def load_json_y(name):
    import json

    from diffusion_course.samplers.posteriordb import DATA_DIR

    with open(DATA_DIR / name / "data.json") as f:
        return json.load(f)["y"]


def unconstrained_reference(p, rows):
    """Reference draws mapped back to the sampling space, ``(len(rows), dim)``."""
    c = torch.as_tensor(p.reference_array().reshape(-1, len(p.param_names))[rows])
    if p.name.startswith("eight_schools"):
        mu, tau = c[:, 8], c[:, 9]
        return torch.cat([(c[:, :8] - mu[:, None]) / tau[:, None], mu[:, None],
                          tau.log()[:, None]], 1)
    return torch.cat([c[:, :-1], c[:, -1:].log()], 1)


@pytest.mark.parametrize("name", sorted(POSTERIORS))
def test_log_density_matches_scipy(name):
    p = load_posterior(name)
    g = torch.Generator().manual_seed(0)
    # Points near the posterior and points far from it (scales tiny or huge).
    near = unconstrained_reference(p, [0, 4321, 9999])
    near = near + 0.3 * torch.randn(near.shape, generator=g, dtype=torch.float64)
    far = 3.0 * torch.randn(3, p.dim, generator=g, dtype=torch.float64)
    x = torch.cat([near, far])
    ours = p.log_prob(x).numpy()
    ref = np.array([scipy_log_density(name, xi) for xi in x.numpy()])
    np.testing.assert_allclose(ours, ref, rtol=1e-10)
    # Batched over any leading shape.
    assert p.log_prob(x.reshape(2, 3, p.dim)).shape == (2, 3)


@pytest.mark.parametrize("name", sorted(POSTERIORS))
def test_gradient_matches_autograd(name):
    p = load_posterior(name)
    x = unconstrained_reference(p, [1, 5000]) + 0.1
    x = torch.cat([x, torch.randn(2, p.dim, generator=torch.Generator().manual_seed(1),
                                  dtype=torch.float64)])
    xr = x.clone().requires_grad_(True)
    (auto,) = torch.autograd.grad(p.log_prob(xr).sum(), xr)
    lp, grad = p.log_prob_and_grad(x)
    np.testing.assert_allclose(grad.numpy(), auto.numpy(), rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(lp.numpy(), p.log_prob(x).numpy())
    # The score alone (what a leapfrog's interior points ask for) is the same gradient.
    none, alone = p.log_prob_and_grad(x, need_log_prob=False)
    assert none is None and torch.equal(alone, grad) and torch.equal(p.grad_log_prob(x), grad)
    # float32 inputs get float32 outputs.
    assert p.log_prob(x.float()).dtype == torch.float32


def test_reference_draws_and_constrain():
    p = load_posterior("eight_schools_noncentered")
    assert p.name == "eight_schools-eight_schools_noncentered"
    draws = p.reference_draws()
    assert list(draws) == p.param_names and draws["tau"].shape == (1000, 10)
    # The README's reference values: mu 4.41 (sd 3.31), tau 3.60 (sd 3.20).
    np.testing.assert_allclose(p.reference_mean[-2:], [4.41, 3.60], atol=0.01)
    np.testing.assert_allclose(p.reference_sd[-2:], [3.31, 3.20], atol=0.01)
    # constrain inverts the map used above, draw by draw.
    x = unconstrained_reference(p, [7, 8])
    np.testing.assert_allclose(p.constrain(x).numpy(), p.reference_array().reshape(-1, 10)[[7, 8]])
    assert p.reference_info()["diagnostics"]["nchains"] == 10
    with pytest.raises(ValueError, match="unknown posterior name"):
        load_posterior("radon")
    with pytest.raises(ValueError, match=r"\(\.\.\., 10\)"):
        p.log_prob(torch.zeros(3, 9))


# ---------------------------------------------------------------------------
# HMC against the reference draws


def mean_sd_and_errors(draws):
    """Means, sds and their Monte Carlo standard errors from ``(n, chains, k)`` draws.

    se(mean) = MCSE of the mean; se(sd) by the delta method, sd(s) ~ sd((x - m)^2)
    / (2 s sqrt(ESS)), with the ESS of the squared deviations.
    """
    flat = draws.reshape(-1, draws.shape[-1])
    mean, sd = flat.mean(0), flat.std(0, ddof=1)
    dev2 = (draws - mean) ** 2
    se_sd = dev2.reshape(-1, draws.shape[-1]).std(0, ddof=1) / (2 * sd * np.sqrt(D.ess(dev2, "mean")))
    return mean, sd, D.mcse_mean(draws), se_sd


def check_against_reference(p, draws, k=4.0):
    """|ours - reference| < k combined standard errors for every mean and sd."""
    m, s, se_m, se_s = mean_sd_and_errors(draws)
    rm, rs, rse_m, rse_s = mean_sd_and_errors(p.reference_array())
    z_mean = (m - rm) / np.sqrt(se_m**2 + rse_m**2)
    z_sd = (s - rs) / np.sqrt(se_s**2 + rse_s**2)
    assert np.abs(z_mean).max() < k, dict(zip(p.param_names, z_mean.round(2)))
    assert np.abs(z_sd).max() < k, dict(zip(p.param_names, z_sd.round(2)))


def run_hmc(name, mass, chains, warmup, num_samples, seed=1):
    from diffusion_course.samplers import HMC, sample
    from diffusion_course.samplers.sampling import Adaptation

    p = load_posterior(name)
    # Chains start at reference draws taken from different reference chains:
    # this checks the stationary law HMC samples, not how fast warm-up finds it.
    x0 = unconstrained_reference(p, np.arange(chains) * (10_000 // chains) + 17)
    result = sample(HMC(0.1, 10, jitter=0.2), p, x0, num_samples, warmup=warmup,
                    adapt=Adaptation(mass=mass), seed=seed)
    return p, p.constrain(result.samples).numpy(), result


# With 13 checked moments per model, k = 4 standard errors gives a family-wise
# false-alarm rate near 1e-3 if the MCSEs were exact; ESS estimates are noisy
# at the 10% level, which k = 4 also absorbs.


def test_hmc_reproduces_eight_schools_noncentered():
    p, draws, result = run_hmc("eight_schools_noncentered", "diag", 8, 300, 500)
    check_against_reference(p, draws)
    assert np.max(D.rhat(draws)) < 1.05  # R-hat's own noise at ESS ~ 2000 is ~0.005


def test_hmc_with_dense_mass_reproduces_kidiq():
    # beta_1 and beta_2 are correlated at -0.99: the dense metric absorbs it.
    p, draws, result = run_hmc("kidscore_momiq", "dense", 8, 300, 500)
    check_against_reference(p, draws)
    assert result.divergences == 0


@pytest.mark.slow
@pytest.mark.parametrize("name,mass", [("eight_schools_noncentered", "diag"),
                                       ("kidscore_momiq", "dense"), ("blr", "dense"),
                                       ("arK", "dense")])
def test_hmc_reproduces_reference_long(name, mass):
    p, draws, result = run_hmc(name, mass, 8, 1000, 2000, seed=2)
    check_against_reference(p, draws)
    assert np.max(D.rhat(draws)) < 1.01
