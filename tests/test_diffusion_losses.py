"""ELBO terms against their closed forms for Gaussian data, decoders, the simple loss."""

import math

import pytest
import torch

from diffusion_course.models.diffusion import (
    ExactMixtureModel,
    GaussianMixture,
    LearnedGamma,
    LinearGamma,
    bits_per_dim,
    cosine_schedule,
    elbo_terms,
    linear_schedule,
    simple_loss,
    vdm_terms,
)
from diffusion_course.models.diffusion.losses import (
    antithetic_times,
    discretized_gaussian_log_prob,
    gaussian_kl,
)
from diffusion_course.models.diffusion.process import posterior_coefficients

D, M, S = 3, 0.5, 1.5          # data N(M, S^2 I) in D dimensions
GAUSS = GaussianMixture([1.0], [[M] * D], [S * S])


def _within(samples, exact, k=4.0):
    """Mean of per-example values within k standard errors of the exact value."""
    mean = samples.mean().item()
    se = samples.std().item() / math.sqrt(samples.numel())
    return abs(mean - exact) < k * se + 1e-12, (mean, se, exact)


def _posterior_var_x0(sched, t):
    """Var(x_0 | x_t) per dimension for N(M, S^2) data: S^2 sigma^2 / (alpha_bar S^2 + sigma^2)."""
    ab, s2 = sched.alpha_bar(t), sched.sigma2(t)
    return S * S * s2 / (ab * S * S + s2)


@pytest.mark.parametrize("make", [linear_schedule, cosine_schedule])
def test_ddpm_elbo_terms_match_closed_form(make):
    sched = make()
    T = sched.T
    g = torch.Generator().manual_seed(0)
    x0 = GAUSS.sample(20000, g)
    terms = elbo_terms(ExactMixtureModel(GAUSS, sched), sched, x0, generator=g)
    t = torch.arange(T)
    ab, s2 = sched.alpha_bar(t), sched.sigma2(t)
    # Prior: E KL(N(alpha x0, sigma^2) || N(0, 1)) over x0 ~ N(M, S^2).
    prior = D / 2 * (s2[-1] + ab[-1] * (M * M + S * S) - 1 - torch.log(s2[-1]))
    # Reconstruction: decoder N(E[x0|x_1], beta_0): log-normaliser + E(x0 - mean)^2 / 2 beta_0.
    b0 = sched.beta(torch.tensor(0))
    v = _posterior_var_x0(sched, t)
    recon = D / 2 * torch.log(2 * math.pi * b0) + D * v[0] / (2 * b0)
    # Denoising matching with the posterior variance: only the mean term, c_x0^2 Var(x0|x_t).
    tt = torch.arange(1, T)
    c0, _, var = posterior_coefficients(sched.log_alpha_bar(tt), sched.log_alpha_bar(tt - 1))
    diffusion = (c0 ** 2 * D * v[1:] / (2 * var)).sum()
    for key, exact in (("prior", prior), ("recon", recon), ("diffusion", diffusion)):
        ok, info = _within(terms[key], exact.item())
        assert ok, (key, info)
    torch.testing.assert_close(terms["nelbo"], terms["recon"] + terms["prior"] + terms["diffusion"])


def test_ddpm_elbo_with_beta_variance_adds_the_variance_mismatch():
    sched = linear_schedule(T=50, beta_end=0.2)
    g = torch.Generator().manual_seed(1)
    x0 = GAUSS.sample(20000, g)
    terms = elbo_terms(ExactMixtureModel(GAUSS, sched), sched, x0, variance="beta", generator=g)
    t = torch.arange(1, 50)
    c0, _, var = posterior_coefficients(sched.log_alpha_bar(t), sched.log_alpha_bar(t - 1))
    beta = sched.beta(t)
    v = _posterior_var_x0(sched, t)
    exact = (D / 2 * (torch.log(beta / var) + var / beta - 1) + c0 ** 2 * D * v / (2 * beta)).sum()
    ok, info = _within(terms["diffusion"], exact.item())
    assert ok, info


@pytest.mark.parametrize("antithetic", [True, False])
def test_vdm_terms_match_closed_form(antithetic):
    g0, g1 = -13.3, 5.0
    sched = LinearGamma(g0, g1)
    g = torch.Generator().manual_seed(2)
    x0 = GAUSS.sample(20000, g)
    terms = vdm_terms(ExactMixtureModel(GAUSS, sched), sched, x0, antithetic=antithetic, generator=g)
    # 0.5 int gamma' E||eps - eps_hat||^2 dt with Var(eps|z) = S^2 e^-g / (1 + S^2 e^-g):
    # = D/2 [log(1 + S^2 e^{-g0}) - log(1 + S^2 e^{-g1})].
    diffusion = D / 2 * (math.log1p(S * S * math.exp(-g0)) - math.log1p(S * S * math.exp(-g1)))
    a1 = 1 / (1 + math.exp(g1))
    prior = D / 2 * ((1 - a1) + a1 * (M * M + S * S) - 1 - math.log(1 - a1))
    recon = D / 2 * (math.log(2 * math.pi) + g0 + 1)
    for key, exact in (("prior", prior), ("recon", recon), ("diffusion", diffusion)):
        ok, info = _within(terms[key], exact)
        assert ok, (key, info)


def test_antithetic_times_are_stratified():
    t = antithetic_times(64, torch.Generator().manual_seed(3), dtype=torch.float64)
    assert t.min() >= 0 and t.max() < 1
    # Exactly one time in each of the 64 strata [i/64, (i+1)/64).
    assert torch.equal(torch.sort(torch.floor(t * 64)).values, torch.arange(64, dtype=torch.float64))


def test_learned_schedule_receives_gradients_from_the_elbo():
    torch.manual_seed(0)
    sched = LearnedGamma(hidden=16)
    x0 = GAUSS.sample(256, torch.Generator().manual_seed(4)).float()
    net = lambda z, t: torch.zeros_like(z)      # a model that predicts eps = 0
    terms = vdm_terms(net, sched, x0, generator=torch.Generator().manual_seed(5))
    terms["nelbo"].mean().backward()
    assert sched.raw_gamma_0.grad is not None and torch.isfinite(sched.raw_gamma_0.grad)
    assert sched.raw_gamma_1.grad is not None and sched.raw_gamma_1.grad.abs() > 0


def test_simple_loss_of_exact_model_matches_closed_form():
    # E||eps - E[eps|x_t]||^2 per dim = mean over t of Var(eps|x_t) = alpha_bar S^2/(alpha_bar S^2 + sigma^2).
    sched = linear_schedule()
    g = torch.Generator().manual_seed(6)
    x0 = GAUSS.sample(20000, g)
    loss = simple_loss(ExactMixtureModel(GAUSS, sched), sched, x0, generator=g).item()
    t = torch.arange(1000)
    ab, s2 = sched.alpha_bar(t), sched.sigma2(t)
    v = ab * S * S / (ab * S * S + s2)
    exact = v.mean().item()
    # Given t each squared error is v(t) chi^2_1 (variance 2 v^2), the D dims share t:
    # the variance of one example's mean is E_t[2 v^2]/D + Var_t[v]. 4 standard errors.
    se = math.sqrt(((2 * v ** 2).mean() / D + v.var(unbiased=False)).item() / 20000)
    assert abs(loss - exact) < 4 * se, (loss, exact, se)


def test_discretized_gaussian_is_a_pmf_and_stays_finite():
    levels = 17
    centres = torch.linspace(-1, 1, levels, dtype=torch.float64)
    mean = torch.full((levels, 1), 0.3, dtype=torch.float64)
    for std in (1e-3, 0.05, 1.0, 30.0):
        logp = discretized_gaussian_log_prob(centres[:, None], mean, std, levels)
        assert torch.exp(logp).sum().item() == pytest.approx(1.0, abs=1e-9)
    # Against float64 CDF differences at a middle bin.
    delta = 2 / 16
    z = lambda v: 0.5 * (1 + math.erf(v / math.sqrt(2)))
    x = torch.tensor([[0.25]], dtype=torch.float64)
    p = math.log(z((0.25 + delta / 2 - 0.3) / 0.2) - z((0.25 - delta / 2 - 0.3) / 0.2))
    assert discretized_gaussian_log_prob(x, torch.tensor([[0.3]], dtype=torch.float64), 0.2,
                                         levels).item() == pytest.approx(p, rel=1e-10)
    # Far tails: a mean 1e4 away, a tiny std: finite, very negative, never NaN.
    far = discretized_gaussian_log_prob(x.float(), torch.tensor([[1e4]]), 1e-4, levels)
    assert torch.isfinite(far).all() and far.item() < -1e6
    with pytest.raises(ValueError, match="levels"):
        discretized_gaussian_log_prob(x, x, 1.0, 1)


def test_gaussian_kl_closed_form_and_bits():
    mq, mp = torch.tensor([[1.0, 2.0]]), torch.tensor([[0.0, 0.0]])
    kl = gaussian_kl(mq, torch.tensor([0.5]), mp, torch.tensor([2.0])).item()
    exact = 2 * 0.5 * (math.log(2 / 0.5) + 0.5 / 2 - 1) + 0.5 * (1 + 4) / 2
    assert kl == pytest.approx(exact, rel=1e-6)
    assert bits_per_dim(torch.tensor(64 * math.log(2.0)), 64).item() == pytest.approx(1.0)
