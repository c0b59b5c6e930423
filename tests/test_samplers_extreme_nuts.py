"""Stiff and extreme cases for NUTS, ChEES-HMC and replica exchange: a correct
result, or a counted and reported failure — never a silent NaN.

Tolerances as in test_samplers_kernels.py (|z| < 4.5 per statistic, chain
averages as i.i.d. replicates)."""

import math

import pytest
import torch
from mcse import chain_mean_and_se, z_scores
from sampler_runs import sample_warned, start_points

from diffusion_course.samplers import sample
from diffusion_course.samplers.chees import ChEESHMC
from diffusion_course.samplers.nuts import NUTS
from diffusion_course.samplers.targets import Gaussian, IllConditionedGaussian, NealsFunnel
from diffusion_course.samplers.tempering import ReplicaExchange

Z = 4.5


class Diagonal:
    """N(0, diag(sd^2)) with an analytic score; cheap in any dimension."""

    def __init__(self, sd):
        self.sd = sd.double()

    def log_prob_and_grad(self, x, need_log_prob=True):
        z = x / self.sd.to(x)
        return -0.5 * (z * z).sum(-1), -z / self.sd.to(x)

    def log_prob(self, x):
        return self.log_prob_and_grad(x)[0]


class HalfNormal:
    def __init__(self, outside):
        self.outside = outside

    def log_prob(self, x):
        lp = -0.5 * (x * x).sum(-1)
        return torch.where((x > 0).all(-1), lp, torch.full_like(lp, self.outside))


@pytest.mark.slow
@pytest.mark.parametrize("cond", [1e8, 1e10])
def test_nuts_on_condition_numbers_1e8_and_1e10(cond):
    """Dense adaptation whitens 1e8 well enough for correct moments in every
    eigen-direction; at 1e10 the metric's ridge (relative 1e-3 / (n + 5))
    swamps the narrowest variances, trees saturate, and the run says so."""
    target = IllConditionedGaussian(4, cond, seed=0)
    depth = 8 if cond == 1e8 else 6  # at 1e10 the trees saturate: a lower cap keeps it short
    res, caught = sample_warned(NUTS(max_tree_depth=depth), target, start_points(16, 4, seed=1, scale=1e-3), 150,
                       warmup=400, adapt={"mass": "dense"}, seed=2)
    assert torch.isfinite(res.samples).all()
    z = (res.samples @ target.rotation) / target.variances.sqrt()
    zm, zv = z_scores(z, torch.zeros(4), torch.ones(4))
    correct = zm.abs().max() < Z and zv.abs().max() < Z
    assert correct or caught, (zm, zv)
    if cond == 1e8:
        assert correct, (zm, zv)


def test_nuts_in_dimension_one():
    one = sample(NUTS(), Gaussian([2.0], [[1.0]]), start_points(32, 1, seed=3), 200, warmup=150, seed=4)
    m, se = chain_mean_and_se(one.samples[..., 0])
    assert abs(m - 2.0) < Z * se


@pytest.mark.slow
def test_nuts_in_dimension_ten_thousand():
    d = 10_000
    big = Diagonal(torch.linspace(0.5, 2.0, d))
    res = sample(NUTS(), big, start_points(4, d, seed=5), 30, warmup=100, seed=6, store=False)
    assert res.samples is None and torch.isfinite(res.mean).all()
    zbar = res.mean.mean(0) / big.sd  # ~N(0, 1/ESS) per coordinate (see test_samplers_extreme)
    assert zbar.pow(2).mean() < 0.05
    assert abs((res.var.mean(0) / big.sd ** 2).mean() - 1) < 0.1


@pytest.mark.parametrize("make", [pytest.param(NUTS, marks=pytest.mark.slow), ChEESHMC],
                         ids=["nuts", "chees"])
def test_4096_chains(make):
    target = Gaussian([1.0, -1.0], [[1.0, 0.5], [0.5, 2.0]])
    res = sample(make(), target, start_points(4096, 2, seed=7), 10, warmup=40, seed=8)
    zm, zv = z_scores(res.samples, target.mean, target.cov.diagonal())
    assert zm.abs().max() < Z and zv.abs().max() < Z


@pytest.mark.parametrize("make", [lambda: NUTS(1000.0), lambda: ChEESHMC(1000.0, 1000.0)],
                         ids=["nuts", "chees"])
def test_a_step_a_thousand_times_too_large_diverges_visibly(make):
    target = Gaussian([0.0, 0.0], torch.eye(2))
    x0 = start_points(16, 2, seed=9)
    res, caught = sample_warned(make(), target, x0, 30, adapt=None, seed=10)
    assert torch.isfinite(res.samples).all()
    assert res.divergences > 0.9 * 30 * 16 and any("diverged" in c for c in caught)


@pytest.mark.slow
@pytest.mark.parametrize("outside", [-math.inf, math.nan], ids=["-inf", "nan"])
def test_nuts_on_a_target_with_a_hole_in_its_support(outside):
    res = sample(NUTS(), HalfNormal(outside), start_points(64, 1, seed=11).abs() + 0.1, 300, warmup=200,
                 seed=12, diagnose_run=False)
    assert torch.isfinite(res.samples).all() and (res.samples > 0).all()
    m, se = chain_mean_and_se(res.samples[..., 0])
    assert abs(m - math.sqrt(2 / math.pi)) < Z * se
    if math.isnan(outside):
        assert res.divergences > 0  # NaN is counted, not hidden
    else:
        assert res.extra["outside_support"].any()  # the boundary, counted apart


def test_nuts_in_float32():
    target = Gaussian([0.5, -0.5], [[1.0, 0.3], [0.3, 0.5]])
    res = sample(NUTS(), target, start_points(16, 2, seed=13, dtype=torch.float32), 200, warmup=150, seed=14)
    assert res.samples.dtype == torch.float32
    zm, zv = z_scores(res.samples.double(), target.mean, target.cov.diagonal())
    assert zm.abs().max() < Z and zv.abs().max() < Z


@pytest.mark.slow
@pytest.mark.parametrize("sd", [1e-6, 1e6])
@pytest.mark.parametrize("make", [NUTS, ChEESHMC], ids=["nuts", "chees"])
def test_very_peaked_and_very_wide_targets(make, sd):
    target = Gaussian([3.0 * sd, -sd], [[sd * sd, 0.0], [0.0, 4 * sd * sd]])
    res = sample(make(), target, target.mean + sd * start_points(32, 2, seed=15), 200, warmup=300, seed=16)
    zm, zv = z_scores(res.samples, target.mean, target.cov.diagonal())
    assert zm.abs().max() < Z and zv.abs().max() < Z, (zm, zv)


@pytest.mark.slow
@pytest.mark.parametrize("make", [NUTS, ChEESHMC], ids=["nuts", "chees"])
def test_starts_ten_thousand_sd_away(make):
    target = Gaussian([0.0, 0.0], torch.eye(2))
    x0 = 1e4 * torch.sign(start_points(32, 2, seed=17))
    res = sample(make(), target, x0, 200, warmup=300, seed=18)
    zm, zv = z_scores(res.samples, target.mean, target.cov.diagonal())
    assert zm.abs().max() < Z and zv.abs().max() < Z, (zm, zv)


@pytest.mark.slow
def test_nuts_on_the_centred_funnel_reports_its_trouble():
    """The centred funnel's neck needs steps far below its mouth's: NUTS gets
    finite draws and reports the divergences (Stan's behaviour), never NaN."""
    res, caught = sample_warned(NUTS(), NealsFunnel(10), start_points(16, 10, seed=19), 150, warmup=150, seed=20)
    assert torch.isfinite(res.samples).all()
    assert res.divergences + res.warmup_divergences > 0
    assert caught and res.problems


def test_replica_exchange_keeps_the_checks():
    """Divergences at any temperature are counted for the chain; draws stay finite."""
    res, caught = sample_warned(ReplicaExchange(NUTS(50.0), 4, 10.0), Gaussian([0.0], [[1.0]]),
                       start_points(8, 1, seed=21), 10, adapt=None, seed=22)
    assert torch.isfinite(res.samples).all() and res.divergences > 0 and caught
