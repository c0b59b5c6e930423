"""Stiff and extreme cases: a correct result or a counted, reported failure — never NaN."""

import math

import pytest
import torch
from mcse import chain_mean_and_se, z_scores
from sampler_runs import start_points

from diffusion_course.samplers import HMC, MALA, ULA, RandomWalkMH, sample
from diffusion_course.samplers.targets import Gaussian, IllConditionedGaussian, NealsFunnel

Z = 4.5  # see test_samplers_kernels.py


def test_stiff_gaussian_with_dense_mass():
    """dim 100, condition number 1e6: dense adaptation whitens it; moments along
    the eigen-directions (variances 1e-6 ... 1) come out right."""
    target = IllConditionedGaussian(100, 1e6, seed=0)
    res = sample(HMC(0.01, 6, jitter=0.3), target, start_points(64, 100, seed=1), 200, warmup=800,
                 adapt={"mass": "dense"}, seed=2)
    assert res.divergences == 0 and torch.isfinite(res.samples).all()
    # Rotate into the eigenbasis and standardize: there it should be N(0, I).
    z = (res.samples @ target.rotation) / target.variances.sqrt()
    zm, zv = z_scores(z, torch.zeros(100), torch.ones(100))
    # 200 statistics: 5.0 standard errors keeps the family-wise false alarm < 1e-4.
    assert zm.abs().max() < 5.0 and zv.abs().max() < 5.0, (zm.abs().max(), zv.abs().max())


def test_stiff_gaussian_without_dense_mass_fails_visibly():
    """A diagonal metric cannot fix a rotated condition number of 1e6: the step
    size is set by the narrowest direction, so chains hardly move along the
    widest one — within-chain spread far below its true sd of 1 (what ESS and
    R-hat then report)."""
    target = IllConditionedGaussian(100, 1e6, seed=0)
    res = sample(HMC(0.01, 6), target, start_points(16, 100, seed=1), 100, warmup=300, seed=2)
    z = (res.samples @ target.rotation) / target.variances.sqrt()
    within_sd = z[..., -1].std(0).mean()  # an exact sampler would give ~1
    assert within_sd < 0.3 and torch.isfinite(res.samples).all()


def test_funnel_divergences_are_detected_and_reported():
    res = sample(HMC(0.3, 10), NealsFunnel(10), start_points(64, 10, seed=3), 300, warmup=300, seed=4)
    assert res.divergences > 0 and torch.isfinite(res.samples).all()
    assert res.divergent.shape == (300, 64)


@pytest.mark.parametrize("kernel", [HMC(1.0, 10), MALA(1.0), RandomWalkMH(1.0)],
                         ids=["hmc", "mala", "mh"])
def test_step_sizes_a_thousand_times_too_large_are_all_rejected(kernel):
    target = Gaussian([0.0, 0.0], [[1.0, 0.0], [0.0, 1.0]])
    big = kernel.with_step_size(1000.0 * kernel.step_size)
    x0 = start_points(32, 2, seed=5)
    res = sample(big, target, x0, 50, adapt=None, seed=6)
    assert torch.isfinite(res.samples).all()
    assert res.accept_rate < 0.02  # at most the rare lucky proposal
    if not isinstance(kernel, RandomWalkMH):
        assert res.divergences > 0.9 * 50 * 32


def test_ula_far_too_large_step_reports_divergence_not_nan():
    target = Gaussian([0.0], [[1.0]])
    res = sample(ULA(50.0), target, start_points(16, 1, seed=7), 400, adapt=None, seed=8)
    assert torch.isfinite(res.samples).all() and res.divergences > 0


class _HalfNormal:
    """N(0, 1) restricted to x > 0; outside, log p is -inf (or NaN)."""

    def __init__(self, outside):
        self.outside = outside

    def log_prob(self, x):
        lp = -0.5 * (x * x).sum(-1)
        return torch.where((x > 0).all(-1), lp, torch.full_like(lp, self.outside))


@pytest.mark.parametrize("outside", [-math.inf, math.nan], ids=["-inf", "nan"])
@pytest.mark.parametrize("make", [lambda: HMC(0.3, 5), lambda: MALA(0.3), lambda: RandomWalkMH(0.8)],
                         ids=["hmc", "mala", "mh"])
def test_targets_with_a_hole_in_their_support(make, outside):
    res = sample(make(), _HalfNormal(outside), start_points(128, 1, seed=9).abs() + 0.1, 600, warmup=200,
                 seed=10)
    assert torch.isfinite(res.samples).all() and (res.samples > 0).all()
    m, se = chain_mean_and_se(res.samples[..., 0])
    assert abs(m - math.sqrt(2 / math.pi)) < Z * se  # half-normal mean
    if math.isnan(outside):
        assert res.divergences > 0  # NaN proposals are counted, not hidden


@pytest.mark.parametrize("sd", [1e-6, 1e6])
@pytest.mark.parametrize("make", [lambda: HMC(1.0, 8), lambda: MALA(1.0)], ids=["hmc", "mala"])
def test_adaptation_handles_very_peaked_and_very_wide_targets(make, sd):
    target = Gaussian([3.0 * sd, -sd], [[sd * sd, 0.0], [0.0, 4 * sd * sd]])
    x0 = target.mean + sd * start_points(64, 2, seed=11)
    res = sample(make(), target, x0, 300, warmup=500, seed=12)
    zm, zv = z_scores(res.samples, target.mean, target.cov.diagonal())
    assert zm.abs().max() < Z and zv.abs().max() < Z, (zm, zv)
    # The scale was found, not stumbled on: HMC's metric carries sd^2 (its step is
    # then O(1)); MALA's step h is in units of variance.
    scale = res.inverse_mass.mean() if res.inverse_mass is not None else res.step_size
    assert 1e-3 * sd * sd < scale < 10 * sd * sd


def test_dimension_one_and_ten_thousand():
    one = sample(HMC(0.5, 5), Gaussian([2.0], [[1.0]]), start_points(64, 1, seed=13), 300, warmup=200, seed=14)
    m, se = chain_mean_and_se(one.samples[..., 0])
    assert abs(m - 2.0) < Z * se
    d = 10_000
    big = Diagonal(torch.linspace(0.5, 2.0, d))
    res = sample(HMC(0.5, 8), big, start_points(8, d, seed=15), 60, warmup=150, seed=16, store=False)
    assert res.samples is None and torch.isfinite(res.mean).all()
    # running moments only; pooled over 8 chains x 60 draws, each coordinate's
    # standardized mean is ~N(0, 1/ESS): its mean square over 10k dims is ~1/ESS.
    zbar = res.mean.mean(0) / big.sd
    assert zbar.pow(2).mean() < 0.05
    assert abs((res.var.mean(0) / big.sd ** 2).mean() - 1) < 0.1


class Diagonal:
    """N(0, diag(sd^2)) with an analytic score; cheap in any dimension."""

    def __init__(self, sd):
        self.sd = sd.double()

    def log_prob_and_grad(self, x):
        z = x / self.sd.to(x)
        return -0.5 * (z * z).sum(-1), -z / self.sd.to(x)

    def log_prob(self, x):
        return self.log_prob_and_grad(x)[0]


@pytest.mark.parametrize("chains", [1, 4096])
def test_one_chain_and_many_chains(chains):
    target = Gaussian([1.0, -1.0], [[1.0, 0.5], [0.5, 2.0]])
    n = 3000 if chains == 1 else 40
    res = sample(MALA(0.5), target, start_points(chains, 2, seed=17), n, warmup=300, seed=18)
    draws = res.samples.reshape(-1, 2)
    assert torch.isfinite(draws).all()
    # 1 chain: compare against 10 batch means; many chains: chain averages.
    values = res.samples if chains > 1 else res.samples.reshape(10, -1, 2).transpose(0, 1)
    zm, _ = z_scores(values, target.mean, target.cov.diagonal())
    assert zm.abs().max() < Z


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_float32_and_float64(dtype):
    target = Gaussian([0.5, -0.5], [[1.0, 0.3], [0.3, 0.5]])
    res = sample(HMC(0.3, 6), target, start_points(128, 2, seed=19, dtype=dtype), 200, warmup=200, seed=20)
    assert res.samples.dtype == dtype and res.accept_prob.dtype == dtype
    zm, zv = z_scores(res.samples.double(), target.mean, target.cov.diagonal())
    assert zm.abs().max() < Z and zv.abs().max() < Z


def test_bad_input_names_the_input():
    target = Gaussian([0.0], [[1.0]])
    with pytest.raises(ValueError, match="x0"):
        sample(MALA(0.1), target, torch.zeros(5), 10)
    with pytest.raises(ValueError, match="x0"):
        sample(MALA(0.1), target, torch.tensor([[0.0], [math.nan]]), 10)
    with pytest.raises(ValueError, match="step_size"):
        MALA(-0.1)
    with pytest.raises(ValueError, match="scale"):
        RandomWalkMH(0.0)
    with pytest.raises(ValueError, match="num_leapfrog"):
        HMC(0.1, 0)
    with pytest.raises(ValueError, match="num_samples"):
        sample(MALA(0.1), target, torch.zeros(2, 1), 0)
    with pytest.raises(ValueError, match="adapt"):
        sample(MALA(0.1), target, torch.zeros(2, 1), 5, adapt={"mas": "diag"})
    with pytest.raises(ValueError, match="inverse_mass"):
        sample(HMC(0.1, 2, inverse_mass=torch.ones(3)), target, torch.zeros(2, 1), 5)
    with pytest.raises(ValueError, match="log_prob"):
        sample(MALA(0.1), type("ScoreOnly", (), {"grad_log_prob": lambda s, x: -x})(),
               torch.zeros(2, 1), 5)
    with pytest.raises(ValueError, match="x0"):  # starting outside the support
        sample(HMC(0.1, 2), _HalfNormal(-math.inf), torch.tensor([[-1.0]]), 5)
