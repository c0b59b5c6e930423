"""Samplers driven by the exact Gaussian-mixture model: no training, exact answers.

With the exact eps-model the only errors left are the sampler's own, so
ancestral sampling at T = 1000 must reproduce the data distribution to within
the metric's noise floor, and the ODE solvers must converge at their order.
"""

import math

import pytest
import torch

from diffusion_course.metrics import sliced_wasserstein2
from diffusion_course.models.diffusion import (
    SAMPLERS,
    anisotropic_mixture,
    ExactMixtureModel,
    GaussianMixture,
    LinearGamma,
    cosine_schedule,
    ddim_sample,
    ddpm_sample,
    dpmpp_2m_sample,
    heun_sample,
    linear_schedule,
    ring_mixture,
)
from diffusion_course.models.diffusion.process import posterior_coefficients

RING = ring_mixture()


@pytest.mark.parametrize("variance", ["posterior", "beta"])
def test_ddpm_ancestral_reproduces_the_mixture(variance):
    n = 1500
    g = torch.Generator().manual_seed(11)
    ref = RING.sample(n, g)
    sched = linear_schedule()
    x = ddpm_sample(ExactMixtureModel(RING, sched), sched, torch.randn(n, 2, generator=g),
                    variance=variance, generator=g)
    # Noise floor: SW2 between independent exact sets (same projections). If the
    # sampler is exact, SW2(x, ref) is one more draw of it: accept up to mean + 4 sd.
    proj = lambda a: sliced_wasserstein2(a, ref, 128, torch.Generator().manual_seed(99))
    floor = torch.tensor([proj(RING.sample(n, g)) for _ in range(10)])
    sw = proj(x)
    assert sw < floor.mean() + 4 * floor.std(), (sw, floor)
    # Mode weights: each within 4 binomial standard errors of 1/8.
    k = RING.assign(x)
    counts = torch.bincount(k, minlength=8).double() / n
    assert torch.all((counts - 1 / 8).abs() < 4 * math.sqrt((1 / 8) * (7 / 8) / n)), counts
    # Within-mode covariance is s^2 I exactly; the SE of a variance estimate is
    # s^2 sqrt(2/n), of a covariance s^2/sqrt(n): 4 standard errors each. (This is
    # the sharp part: it catches a 1.3x posterior variance or a 50-step time shift,
    # which the SW2 floor at this n does not.)
    r = x.double() - RING.means[k]
    cov = r.T @ r / n
    s2 = RING.covs[0, 0, 0].item()
    assert torch.all((torch.diagonal(cov) - s2).abs() < 4 * s2 * math.sqrt(2 / n)), cov
    assert abs(cov[0, 1].item()) < 4 * s2 / math.sqrt(n), cov


def test_ddim_error_falls_with_nfe():
    sched = linear_schedule()
    model = ExactMixtureModel(RING, sched)
    g = torch.Generator().manual_seed(0)
    x_T = torch.randn(400, 2, generator=g, dtype=torch.float64)
    ref = ddim_sample(model, sched, x_T, 1000)
    errs = [(ddim_sample(model, sched, x_T, n) - ref).norm(dim=1).mean().item()
            for n in (5, 10, 20, 50, 100)]
    assert all(a > b for a, b in zip(errs, errs[1:])), errs


@pytest.mark.parametrize("sampler,spacing,order", [(ddim_sample, "trailing", 1),
                                                   (dpmpp_2m_sample, "log_snr", 2),
                                                   (heun_sample, "karras", 2)])
def test_ode_solvers_converge_at_their_order(sampler, spacing, order):
    # Continuous schedule: grids are not rounded, so halving the step is exact.
    sched = LinearGamma()
    model = ExactMixtureModel(RING, sched)
    x_T = torch.randn(200, 2, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    ref = sampler(model, sched, x_T, 801 if sampler is heun_sample else 800, spacing=spacing)
    nfes = (41, 81) if sampler is heun_sample else (40, 80)
    e1, e2 = ((sampler(model, sched, x_T, n, spacing=spacing) - ref).norm(dim=1).mean().item()
              for n in nfes)
    # Halving the step divides the error by 2^order; allow the ratio 0.75 * 2^order .. 1.6 * 2^order.
    assert 0.75 * 2 ** order < e1 / e2 < 1.6 * 2 ** order, (e1, e2)


def test_ddim_eta_one_is_ddpm_with_posterior_variance():
    sched = linear_schedule()
    model = ExactMixtureModel(RING, sched)
    x_T = torch.randn(50, 2, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    for nfe in (10, 200):
        a = ddim_sample(model, sched, x_T, nfe, eta=1.0, generator=torch.Generator().manual_seed(5))
        b = ddpm_sample(model, sched, x_T, nfe, generator=torch.Generator().manual_seed(5))
        # Equal in exact arithmetic; float64 rounding accumulated over up to 1000 steps.
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("name", sorted(SAMPLERS))
@pytest.mark.parametrize("nfe", [1, 2, 5, 6])
def test_nfe_is_exact_and_one_step_is_the_x0_prediction(name, nfe):
    sched = linear_schedule()
    model = ExactMixtureModel(RING, sched)
    x_T = torch.randn(30, 2, generator=torch.Generator().manual_seed(4), dtype=torch.float64)
    steps = []
    x = SAMPLERS[name](model, sched, x_T, nfe, callback=steps.append)
    assert model.calls == nfe and steps[-1]["nfe"] == nfe
    assert torch.all(torch.isfinite(x))
    if nfe == 1:
        x0 = ExactMixtureModel(RING, sched, prediction="x0")(x_T, torch.full((30,), 999))
        torch.testing.assert_close(x, x0)


@pytest.mark.parametrize("prediction", ["x0", "v", "score"])
def test_samplers_accept_every_parameterisation(prediction):
    sched = linear_schedule()
    x_T = torch.randn(20, 2, generator=torch.Generator().manual_seed(6), dtype=torch.float64)
    for fn in (ddim_sample, dpmpp_2m_sample, heun_sample):
        a = fn(ExactMixtureModel(RING, sched), sched, x_T, 9)
        b = fn(ExactMixtureModel(RING, sched, prediction), sched, x_T, 9, prediction=prediction)
        torch.testing.assert_close(a, b, rtol=1e-7, atol=1e-7)


# ---------------------------------------------------------------------------
# Stiff and extreme


@pytest.mark.parametrize("name", sorted(SAMPLERS))
@pytest.mark.parametrize("nfe", [1, 2, 10, 999])
def test_cosine_ends_in_float32_never_nan(name, nfe):
    sched = cosine_schedule()
    x_T = torch.randn(64, 2, generator=torch.Generator().manual_seed(7))
    x = SAMPLERS[name](ExactMixtureModel(RING, sched), sched, x_T, nfe)
    assert x.dtype == torch.float32 and torch.all(torch.isfinite(x))


def test_float32_at_sigma_1e4_matches_float64():
    # gamma_min = log(sigma^2/alpha^2) with sigma = 1e-4: the least noisy level is sigma ~ 1e-4.
    sched = LinearGamma(gamma_min=2 * math.log(1e-4), gamma_max=6.0)
    assert sched.sigma(torch.tensor(0.0, dtype=torch.float64)).item() == pytest.approx(1e-4, rel=1e-3)
    x_T = torch.randn(64, 2, generator=torch.Generator().manual_seed(8), dtype=torch.float64)
    for fn in (ddim_sample, dpmpp_2m_sample, heun_sample):
        x64 = fn(ExactMixtureModel(RING, sched), sched, x_T, 50, spacing="log_snr")
        x32 = fn(ExactMixtureModel(RING, sched), sched, x_T.float(), 50, spacing="log_snr")
        assert torch.all(torch.isfinite(x32))
        # float32 relative rounding ~1e-7 per step, amplified by at most ~1/sigma_min over a run.
        torch.testing.assert_close(x32.double(), x64, rtol=0, atol=2e-3)


@pytest.mark.parametrize("name", sorted(SAMPLERS))
def test_far_outside_the_data(name):
    sched = linear_schedule()
    x_T = 1e4 * torch.randn(16, 2, generator=torch.Generator().manual_seed(9))
    x = SAMPLERS[name](ExactMixtureModel(RING, sched), sched, x_T, 10)
    assert torch.all(torch.isfinite(x))
    # One step from |x| = 1e4 equals the float64 computation up to float32 rounding:
    # x0 = (x - sigma eps) / alpha cancels two numbers of size |x|, so its error is
    # about eps32 |x| / alpha; allow 4 times that.
    a = ddim_sample(ExactMixtureModel(RING, sched), sched, x_T, 1)
    b = ddim_sample(ExactMixtureModel(RING, sched), sched, x_T.double(), 1)
    alpha = sched.alpha(torch.tensor(999)).item()
    bound = 4 * torch.finfo(torch.float32).eps * x_T.abs().max().item() / alpha
    assert (a.double() - b).abs().max().item() < bound


def test_gaussian_data_pf_ode_reaches_the_exact_map():
    # For N(0, s^2) data the probability-flow ODE is linear: x_0 = x_T s / sqrt(a^2 s^2 + sig^2).
    s2 = 4.0
    mix = GaussianMixture([1.0], [[0.0]], [s2])
    sched = linear_schedule()
    model = ExactMixtureModel(mix, sched)
    x_T = torch.ones(1, 1, dtype=torch.float64)
    a, sg = sched.alpha(torch.tensor(999)).item(), sched.sigma(torch.tensor(999)).item()
    exact = math.sqrt(s2) / math.sqrt(a * a * s2 + sg * sg)
    assert dpmpp_2m_sample(model, sched, x_T, 100).item() == pytest.approx(exact, rel=2e-3)
    assert heun_sample(model, sched, x_T, 199).item() == pytest.approx(exact, rel=2e-3)


def test_clipping_is_explicit():
    sched = linear_schedule()
    x_T = torch.randn(200, 2, generator=torch.Generator().manual_seed(10))
    free = ddim_sample(ExactMixtureModel(RING, sched), sched, x_T, 10)
    assert free.abs().max() > 1.5          # no silent clipping: the ring reaches |x| ~ 3
    clipped = ddim_sample(ExactMixtureModel(RING, sched), sched, x_T, 10, clip_x0=(-1, 1))
    assert clipped.abs().max() <= 1.0
    with pytest.raises(ValueError, match="clip_x0"):
        ddim_sample(ExactMixtureModel(RING, sched), sched, x_T, 10, clip_x0=(1, -1))


def test_bad_arguments_name_themselves():
    sched = linear_schedule(T=10)
    model = ExactMixtureModel(RING, sched)
    x_T = torch.zeros(2, 2)
    with pytest.raises(ValueError, match="eta"):
        ddim_sample(model, sched, x_T, 5, eta=1.5)
    with pytest.raises(ValueError, match="nfe"):
        ddim_sample(model, sched, x_T, 0)
    with pytest.raises(ValueError, match="num"):
        dpmpp_2m_sample(model, sched, x_T, 11)
    with pytest.raises(ValueError, match="variance"):
        ddpm_sample(model, sched, x_T, 5, variance="large")
    with pytest.raises(ValueError, match="nfe"):
        ddpm_sample(ExactMixtureModel(RING, LinearGamma()), LinearGamma(), x_T)
    with pytest.raises(ValueError, match="prediction"):
        ExactMixtureModel(RING, sched, prediction="noise")


def _ddpm_output_variance(sched, lam: float) -> float:
    """Exact output variance of ancestral DDPM (posterior variance, exact model) on N(0, lam).

    For Gaussian data the chain is linear: x0_hat = k_t x_t with
    k_t = alpha lam / (alpha^2 lam + sigma^2), x_{t-1} = (c_x0 k_t + c_xt) x_t + noise.
    It is *not* lam: the true reverse kernel has variance beta~ + c_x0^2 Var(x0|x_t),
    and the sampler uses beta~ alone (the lower of Ho et al.'s two choices), so
    directions with lam ~ sigma(0)^2 come out narrower.
    """
    t = torch.arange(sched.T)
    ab, s2 = sched.alpha_bar(t), sched.sigma2(t)
    k = ab.sqrt() * lam / (ab * lam + s2)
    c0, ct, var = posterior_coefficients(sched.log_alpha_bar(t[1:]), sched.log_alpha_bar(t[1:] - 1))
    v = 1.0
    for i in range(sched.T - 1, 0, -1):
        v = float((c0[i - 1] * k[i] + ct[i - 1]) ** 2) * v + float(var[i - 1])
    return float(k[0] ** 2) * v


@pytest.mark.slow
@pytest.mark.parametrize("make", [linear_schedule, cosine_schedule])
def test_ddpm_reproduces_the_anisotropic_16d_mixture(make):
    # 5 well-separated modes, condition number 100, weights 1:2:3:4:5. Per mode: the
    # weight within 4 binomial SE; whitened by the exact covariance, each of the 16
    # mean coordinates within 5 SE (80 coordinates: Bonferroni) and the trace within
    # 5 SE of its exact value for this sampler (_ddpm_output_variance: 15.5 for the
    # cosine schedule, 15.1 for the linear one, whose sigma(0) = 0.01 is not
    # small against the narrowest mode direction, sd 0.05).
    mix = anisotropic_mixture()
    sched = make()
    n = 4000
    g = torch.Generator().manual_seed(12)
    x = ddpm_sample(ExactMixtureModel(mix, sched), sched, torch.randn(n, 16, generator=g),
                    generator=g).double()
    k = mix.assign(x)
    w = mix.weights
    counts = torch.bincount(k, minlength=5).double() / n
    assert torch.all((counts - w).abs() < 4 * torch.sqrt(w * (1 - w) / n)), counts
    ratios = torch.tensor([_ddpm_output_variance(sched, float(lam)) / float(lam)
                           for lam in mix.evals[0]])
    for j in range(5):
        r = x[k == j] - mix.means[j]
        m = r.shape[0]
        z = (r @ mix.evecs[j]) / mix.evals[j].sqrt()
        assert torch.all(z.mean(0).abs() < 5 * ratios.sqrt() / math.sqrt(m)), (j, z.mean(0))
        tr = (z ** 2).sum(1).mean().item()          # Var of one z^2 term: 2 ratio^2
        exact = ratios.sum().item()
        assert abs(tr - exact) < 5 * math.sqrt(2 * (ratios ** 2).sum().item() / m), (j, tr, exact)
