"""Every kernel against exact answers: moments, known biases, adaptation, bookkeeping.

Tolerances: with C independent chains the chain averages are i.i.d., so each
z-score below is (estimate - truth) / (std of chain averages / sqrt(C)). We
allow |z| < 4.5 per coordinate (two-sided p ~ 7e-6; a handful of coordinates
per test keeps the family-wise false-failure rate under 1e-4).
"""

import math

import pytest
import torch
from mcse import chain_mean_and_se, z_scores
from sampler_runs import start_points

from diffusion_course.samplers import (
    HMC,
    MALA,
    ULA,
    AnnealedLangevin,
    RandomWalkMH,
    geometric_temperatures,
    noise_levels,
    sample,
)
from diffusion_course.samplers.diagnostics import rhat
from diffusion_course.samplers.targets import Gaussian, GaussianMixture, Rosenbrock

Z = 4.5
CORR = Gaussian([1.0, -2.0], [[2.0, 0.9], [0.9, 1.0]])
MIX = GaussianMixture([[-1.0, 0.0], [1.0, 0.5]], [torch.eye(2) * 0.6, torch.eye(2) * 0.8],
                      [0.3, 0.7])


KERNELS = {
    "mh": (lambda: RandomWalkMH(1.0), 1500),
    "mala": (lambda: MALA(0.1), 800),
    "hmc": (lambda: HMC(0.2, 8, jitter=0.2), 300),
}


CASES = [(k, t) for k in KERNELS for t in ("gaussian", "mixture")] + [("mh", "banana"),
                                                                       ("hmc", "banana")]
TARGETS = {"gaussian": CORR, "mixture": MIX, "banana": Rosenbrock()}


@pytest.mark.parametrize("name,target_name", CASES)
def test_exact_kernels_reproduce_known_moments(name, target_name):
    make, n = KERNELS[name]
    target, adapt = TARGETS[target_name], "auto"
    if target_name == "banana":
        # The banana's curved tails need small steps: a longer run, and for HMC
        # Stan's remedy for divergences, a higher target acceptance.
        n, adapt = 3 * n, {"target_accept": 0.95} if name == "hmc" else "auto"
    res = sample(make(), target, start_points(128, 2, seed=1) + target.mean, n, warmup=300, seed=2,
                 adapt=adapt)
    zm, zv = z_scores(res.samples, target.mean, target.cov.diagonal())
    if target_name == "banana":
        # Var(x2) = Var(x1^2) + 0.01 rests on E[x1^8]-heavy chain averages whose
        # spread a 4.5-sigma rule cannot trust at this length; it is checked with
        # a long run in the slow tier. Both means and Var(x1) are checked here.
        zv = zv[:1]
    assert zm.abs().max() < Z and zv.abs().max() < Z, (zm, zv)
    assert torch.isfinite(res.samples).all()
    if target_name != "banana":
        assert res.divergences == 0


@pytest.mark.slow
@pytest.mark.parametrize("name", ["mh", "hmc"])
def test_banana_variance_with_a_long_run(name):
    make, n = KERNELS[name]
    target = TARGETS["banana"]
    adapt = {"target_accept": 0.99} if name == "hmc" else "auto"
    res = sample(make(), target, start_points(256, 2, seed=1) + target.mean, 20 * n, warmup=500, seed=2,
                 adapt=adapt)
    zm, zv = z_scores(res.samples, target.mean, target.cov.diagonal())
    assert zm.abs().max() < Z and zv.abs().max() < Z, (zm, zv)


def test_mala_on_the_banana_fails_visibly():
    """One pooled step size cannot serve the banana's bulk and its narrow ridge:
    tuned to the ridge, MALA's chains crawl and stay where they started. The
    failure must show in the diagnostics, not pass silently."""
    target = TARGETS["banana"]
    res = sample(MALA(0.1), target, start_points(128, 2, seed=1) + target.mean, 500, warmup=300, seed=2)
    assert torch.isfinite(res.samples).all()
    assert res.divergences > 0 or rhat(res.samples).max() > 1.1


@pytest.mark.parametrize("h", [0.5, 0.2])
def test_ula_stationary_variance_has_the_known_bias(h):
    target = Gaussian([0.0], [[1.0]])
    res = sample(ULA(h), target, start_points(512, 1, seed=3), 400, warmup=100, adapt=None, seed=4)
    v, se = chain_mean_and_se(res.samples[..., 0] ** 2)
    assert abs(v - 1 / (1 - h / 2)) < Z * se  # Var = 1 / (1 - h/2) exactly
    assert v - 1.0 > Z * se or h < 0.3  # and the bias is detectable at h = 0.5


def test_ula_bias_shrinks_as_h_goes_to_zero():
    target = Gaussian([0.0], [[1.0]])
    biases = []
    for h in (0.8, 0.4, 0.1):
        res = sample(ULA(h), target, start_points(512, 1, seed=5), 300, warmup=100, adapt=None, seed=6)
        biases.append(res.samples.pow(2).mean().item() - 1.0)
    assert biases[0] > biases[1] > biases[2]


def test_mala_removes_ula_bias():
    target = Gaussian([0.0], [[1.0]])
    res = sample(MALA(0.5), target, start_points(512, 1, seed=7), 400, warmup=100, adapt=None, seed=8)
    v, se = chain_mean_and_se(res.samples[..., 0] ** 2)
    assert abs(v - 1.0) < Z * se


def test_annealed_langevin_temperature_variant():
    """At a fixed temperature T the chain is ULA on p^(1/T): Var = T / (1 - h / (2T))."""
    target = Gaussian([0.0], [[1.0]])
    h, T = 0.3, 2.0
    const = geometric_temperatures(T, 1, final=T)
    res = sample(AnnealedLangevin(h, const), target, start_points(512, 1, seed=9), 400, warmup=100,
                 adapt=None, seed=10)
    v, se = chain_mean_and_se(res.samples[..., 0] ** 2)
    assert abs(v - T / (1 - h / (2 * T))) < Z * se
    # A decreasing schedule ends at T = 1, where it is ULA exactly.
    sched = geometric_temperatures(10.0, 50)
    assert sched.at(10 ** 6)[0] == pytest.approx(1.0)
    res = sample(AnnealedLangevin(h, sched), target, start_points(512, 1, seed=11), 400, warmup=100,
                 adapt=None, seed=12)
    v, se = chain_mean_and_se(res.samples[..., 0] ** 2)
    assert abs(v - 1 / (1 - h / 2)) < Z * se


class _SmoothedGaussian:
    """Score of N(0, 1) convolved with N(0, sigma^2): a noise-conditional score."""

    def grad_log_prob(self, x, sigma):
        return -x / (1.0 + sigma ** 2)


def test_annealed_langevin_noise_variant_ends_at_the_smallest_level():
    sigmas = torch.logspace(0, -2, 5)
    sched = noise_levels(sigmas, 20)
    h = 0.2
    res = sample(AnnealedLangevin(h, sched), _SmoothedGaussian(), start_points(1024, 1, seed=13, scale=3.0),
                 300, warmup=100, adapt=None, seed=14)
    s2 = 1.0 + 0.01 ** 2
    v, se = chain_mean_and_se(res.samples[..., 0] ** 2)
    assert abs(v - s2 / (1 - h / (2 * s2))) < Z * se


class _Recorder(MALA):
    """MALA that records the step size of every call (to check what sampling uses)."""

    used: list = []

    def step(self, state, target, generator=None):
        _Recorder.used.append(self.step_size)
        return super().step(state, target, generator)


def test_adapted_step_size_is_the_one_used_after_warmup():
    _Recorder.used = []
    res = sample(_Recorder(1.0), CORR, start_points(64, 2, seed=15), 200, warmup=300, seed=16)
    assert all(h == res.step_size for h in _Recorder.used[-200:])
    assert abs(res.accept_rate - MALA.target_accept) < 0.06  # dual averaging hit its target


def test_dense_mass_adaptation_learns_the_covariance():
    res = sample(HMC(0.1, 5), CORR, start_points(64, 2, seed=17), 100, warmup=600,
                 adapt={"mass": "dense"}, seed=18)
    m = res.inverse_mass
    assert m.shape == (2, 2)
    assert torch.allclose(m, CORR.cov, rtol=0.15, atol=0.1)  # ~ 20k pooled warm-up draws


class _Counting:
    """Wraps a target, counting gradient evaluations and forbidding them on demand."""

    def __init__(self, target, forbid_grad=False):
        self.target, self.forbid, self.grads, self.points = target, forbid_grad, 0, 0

    def log_prob(self, x):
        if self.forbid and torch.is_grad_enabled() and x.requires_grad:
            raise AssertionError("gradient requested from a gradient-free kernel")
        return self.target.log_prob(x)

    def grad_log_prob(self, x):
        if self.forbid:
            raise AssertionError("gradient requested from a gradient-free kernel")
        self.grads += 1
        return self.target.grad_log_prob(x)


def test_mh_never_takes_a_gradient():
    res = sample(RandomWalkMH(0.5), _Counting(CORR, forbid_grad=True), start_points(8, 2), 50, warmup=20)
    assert res.grad_evals == 0


def test_gradients_are_reused_not_recomputed():
    for kernel, per_step in ((HMC(0.1, 7), 7), (MALA(0.1), 1), (ULA(0.1), 1)):
        counted = _Counting(CORR)
        res = sample(kernel, counted, start_points(4, 2), 30, adapt=None)
        assert counted.grads == 1 + 30 * per_step  # init once, then per_step a step
        assert res.grad_evals == 4 * 30 * per_step


def test_result_records_time_and_gradients():
    res = sample(HMC(0.2, 4), CORR, start_points(16, 2), 50, warmup=20)
    assert res.samples.shape == (50, 16, 2) and res.accept_prob.shape == (50, 16)
    assert (res.timestamps[1:] >= res.timestamps[:-1]).all()
    assert res.grad_evals_at[-1] == res.grad_evals == 50 * 4 * 16
    assert res.warmup_grad_evals > 0


def test_seed_makes_runs_reproducible():
    a = sample(MALA(0.2), CORR, start_points(8, 2), 20, warmup=10, seed=5).samples
    b = sample(MALA(0.2), CORR, start_points(8, 2), 20, warmup=10, seed=5).samples
    c = sample(MALA(0.2), CORR, start_points(8, 2), 20, warmup=10, seed=6).samples
    assert torch.equal(a, b) and not torch.equal(a, c)


def test_importable_from_the_package():
    import diffusion_course.samplers as s
    for name in ("sample", "RandomWalkMH", "ULA", "MALA", "AnnealedLangevin", "HMC"):
        assert hasattr(s, name)
    assert math.isfinite(s.HMC().target_accept)
