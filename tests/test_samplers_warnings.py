"""Problems a run must report, the way Stan reports them: a SamplerWarning and a
line on the result, or a named error before the run starts."""

import math

import pytest
import torch
from sampler_runs import sample_warned, start_points

from diffusion_course.samplers import HMC, MALA, ULA, sample
from diffusion_course.samplers.base import NonFiniteStartError, UnsupportedDtypeError
from diffusion_course.samplers.hmc import (DENSE_METRIC_MAX_DIM, Metric, MetricPrecisionError,
                                           MetricSizeError)
from diffusion_course.samplers.nuts import NUTS
from diffusion_course.samplers.problems import ebfmi
from diffusion_course.samplers.targets import Gaussian, GaussianMixture, IllConditionedGaussian, NealsFunnel

STD = Gaussian([0.0], [[1.0]])


class HalfNormal:
    """N(0, 1) on x > 0, -inf outside (its gradient there is 0: a masked branch)."""

    def log_prob(self, x):
        lp = -0.5 * (x * x).sum(-1)
        return torch.where((x > 0).all(-1), lp, torch.full_like(lp, -math.inf))


def test_a_clean_run_warns_nothing_and_says_so_in_one_line():
    res, caught = sample_warned(HMC(), Gaussian([0.0, 1.0], torch.eye(2)), start_points(16, 2, seed=1), 400,
                       warmup=300, seed=2)
    assert caught == [] and res.problems == []
    line = res.summary_line
    assert line.startswith("HMC: 400 draws x 16 chains") and "0 divergences" in line and "R-hat" in line


def test_divergences_are_warned_about():
    res, caught = sample_warned(HMC(0.3, 10), NealsFunnel(10), start_points(32, 10, seed=3), 200, warmup=200, seed=4)
    assert res.divergences > 0
    assert any("diverged" in c for c in caught)


def test_support_boundary_rejections_are_not_divergences():
    """MALA on a half-normal proposes below 0 often; those rejections are the right
    answer at the boundary, counted apart (29% of steps were called divergent before)."""
    res, caught = sample_warned(MALA(0.5), HalfNormal(), start_points(64, 1, seed=5).abs() + 0.1, 300, warmup=100,
                       seed=6)
    assert res.divergences == 0 and not any("diverged" in c for c in caught)
    assert res.extra["outside_support"].sum() > 0.05 * 300 * 64
    assert "support rejections" in res.summary_line


def test_unmixed_chains_warn_about_rhat():
    mix = GaussianMixture([[-6.0], [6.0]], torch.ones(2, 1, 1), [0.5, 0.5])
    x0 = torch.cat([torch.full((8, 1), -6.0), torch.full((8, 1), 6.0)]).double()
    res, caught = sample_warned(MALA(0.5), mix, x0, 200, warmup=100, seed=7)
    assert any("R-hat" in c for c in caught)


def test_chains_that_never_move_say_rhat_is_undefined_not_a_huge_number():
    """A random walk with a step of 1e6 rejects every proposal: each chain repeats its start,
    R-hat is 0/0 or x/0. It was printed as 'max R-hat 1.8e+308' (inf through nan_to_num)."""
    from diffusion_course.samplers import RandomWalkMH

    res, caught = sample_warned(RandomWalkMH(1e6), Gaussian([0.0, 0.0], torch.eye(2)),
                                start_points(8, 2, seed=9), 40, adapt=None, seed=10)
    assert res.accept_rate == 0.0
    (msg,) = [c for c in caught if "R-hat" in c]
    assert msg.startswith("R-hat undefined") and "8 of 8 chains did not move" in msg, msg
    assert "e+308" not in msg and "e+308" not in res.summary_line
    assert "R-hat undefined" in res.summary_line


def test_a_short_run_warns_about_tail_ess():
    res, caught = sample_warned(MALA(0.05), STD, start_points(2, 1, seed=8), 50, adapt=None, seed=9)
    assert any("tail ESS" in c for c in caught)


def test_ebfmi_of_independent_and_of_random_walk_energies():
    g = torch.Generator().manual_seed(10)
    iid = torch.randn(4000, 4, generator=g, dtype=torch.float64)
    walk = torch.randn(4000, 4, generator=g, dtype=torch.float64).cumsum(0)
    assert torch.allclose(ebfmi(iid), torch.full((4,), 2.0, dtype=torch.float64), atol=0.15)
    assert (ebfmi(walk) < 0.05).all()


def test_ula_beyond_its_stability_limit_is_flagged_and_counted():
    """On N(0, 1/100) (L = 100) ULA is stable only for h < 2 / 100; at h = 0.021 the
    chain explodes slowly with no non-finite number to stop it."""
    narrow = Gaussian([0.0], [[0.01]])
    res, caught = sample_warned(ULA(0.021), narrow, start_points(16, 1, seed=11, scale=0.1), 100, warmup=20,
                       adapt=None, seed=12)
    assert any("stability limit" in c for c in caught)
    assert res.extra["unstable_steps"] > 0 and "unstable steps" in res.summary_line
    ok, caught = sample_warned(ULA(0.005), narrow, start_points(16, 1, seed=11, scale=0.1), 100, warmup=20,
                      adapt=None, seed=12)
    assert not any("stability" in c for c in caught) and ok.extra["unstable_steps"] == 0


def test_ula_refuses_a_start_outside_the_support_and_stays_inside():
    with pytest.raises(NonFiniteStartError, match="x0"):
        sample(ULA(0.1), HalfNormal(), torch.tensor([[-1.0]], dtype=torch.float64), 5)
    res, _ = sample_warned(ULA(0.2), HalfNormal(), start_points(32, 1, seed=13).abs() + 0.1, 200, seed=14)
    assert (res.samples > 0).all() and res.extra["outside_support"].sum() > 0


class NaNGradientAtZero:
    def log_prob(self, x):
        return -(x * x).sum(-1).sqrt() ** 3  # finite everywhere

    def grad_log_prob(self, x):
        g = -3.0 * x * (x * x).sum(-1, keepdim=True).sqrt()
        return torch.where((x == 0).all(-1, keepdim=True), torch.full_like(x, math.nan), g)


@pytest.mark.parametrize("make", [lambda: HMC(), lambda: NUTS(), lambda: MALA(0.1), lambda: ULA(0.1)],
                         ids=["hmc", "nuts", "mala", "ula"])
def test_a_start_with_a_nan_gradient_is_a_named_error(make):
    x0 = torch.tensor([[0.5, 0.5], [0.0, 0.0]], dtype=torch.float64)
    with pytest.raises(NonFiniteStartError, match="score"):
        sample(make(), NaNGradientAtZero(), x0, 5)


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_half_precision_is_refused(dtype):
    with pytest.raises(UnsupportedDtypeError, match="float32"):
        sample(HMC(), STD, torch.zeros(4, 1, dtype=dtype), 5)


def test_a_dense_metric_float32_cannot_hold_is_a_named_error():
    target = IllConditionedGaussian(5, 1e8, seed=0)
    with pytest.raises(MetricPrecisionError, match="condition number"):
        Metric(target.cov.float())
    Metric(target.cov)  # float64 holds it
    with pytest.raises(MetricPrecisionError, match="float64"):
        NUTS(inverse_mass=target.cov.float())
    # The factorization is done in float64, so a float32 metric that *is*
    # representable (condition 1e5 here) no longer fails as "not positive definite".
    Metric(IllConditionedGaussian(5, 1e5, seed=0).cov.float())


def test_a_dense_metric_above_the_size_limit_suggests_the_diagonal():
    d = DENSE_METRIC_MAX_DIM + 1
    with pytest.raises(MetricSizeError, match="diag"):
        sample(HMC(), Gaussian(torch.zeros(1), torch.eye(1)), torch.zeros(2, d), 5, warmup=10,
               adapt={"mass": "dense"})
