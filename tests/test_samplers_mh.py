"""The generic Metropolis–Hastings kernel: proposal objects, the Hastings term, validation."""

import math

import pytest
import torch
from mcse import chain_mean_and_se

from diffusion_course.samplers import GaussianRandomWalk, MetropolisHastings, RandomWalkMH, sample


class _Gamma:
    """Gamma(shape=3, rate=1) on x > 0: mean 3, variance 3; -inf outside."""

    shape = 3.0

    def log_prob(self, x):
        x1 = x[..., 0]
        lp = (self.shape - 1) * torch.log(x1.clamp_min(1e-300)) - x1
        return torch.where(x1 > 0, lp, torch.full_like(lp, -math.inf))


class _LogNormalWalk:
    """y = x exp(s xi): q(y | x) = LogNormal(y; log x, s^2), asymmetric (the -log y Jacobian)."""

    s = 0.8

    def sample(self, x, generator):
        return x * torch.exp(self.s * torch.randn(x.shape, generator=generator, dtype=x.dtype))

    def log_density(self, to, frm):
        z = torch.log(to) - torch.log(frm)
        return (-torch.log(to) - z * z / (2 * self.s ** 2)).sum(-1)


class _LogNormalWalkForgotten(_LogNormalWalk):
    """The planted bug: the same moves, reported as symmetric (no log_density)."""

    log_density = None


def _gamma_run(proposal, seed=5):
    x0 = torch.full((400, 1), 3.0, dtype=torch.float64)
    res = sample(MetropolisHastings(proposal), _Gamma(), x0, 300, warmup=50, adapt=None, seed=seed)
    return res.samples[..., 0]


def test_hastings_term_gives_the_exact_moments():
    draws = _gamma_run(_LogNormalWalk())
    m, se_m = chain_mean_and_se(draws)
    v, se_v = chain_mean_and_se((draws - 3.0) ** 2)
    # Gamma(3, 1): mean 3 and variance 3, each within 4 standard errors of 400 chain means.
    assert abs(m - 3.0) < 4 * se_m
    assert abs(v - 3.0) < 4 * se_v


def test_forgetting_the_hastings_term_is_detected():
    # Symmetric treatment of a log-space walk targets p(x) / x = Gamma(2, 1): mean 2.
    m, se = chain_mean_and_se(_gamma_run(_LogNormalWalkForgotten()))
    assert abs(m - 2.0) < 5 * se and m < 2.5


def test_random_walk_is_one_proposal_among_others():
    """RandomWalkMH(scale) and MetropolisHastings(GaussianRandomWalk(scale)): the same chain."""
    target = torch.distributions.Normal(torch.zeros(2, dtype=torch.float64), 1.0)
    t = type("T", (), {"log_prob": lambda self, x: target.log_prob(x).sum(-1)})()
    x0 = torch.zeros(16, 2, dtype=torch.float64)
    a = sample(RandomWalkMH(0.7), t, x0, 30, warmup=0, adapt=None, seed=1)
    b = sample(MetropolisHastings(GaussianRandomWalk(0.7)), t, x0, 30, warmup=0, adapt=None, seed=1)
    assert torch.equal(a.samples, b.samples)


def test_info_carries_per_chain_acceptance():
    target = _Gamma()
    k = MetropolisHastings(_LogNormalWalk())
    state = k.init(torch.full((7, 1), 3.0, dtype=torch.float64), target)
    new, info = k.step(state, target, torch.Generator().manual_seed(0))
    assert info.accept_prob.shape == (7,) and info.accepted.shape == (7,)
    assert ((info.accept_prob >= 0) & (info.accept_prob <= 1)).all()
    assert info.grad_evals == 0


def test_proposal_validation_names_the_input():
    with pytest.raises(ValueError, match="proposal"):
        MetropolisHastings(object())
    with pytest.raises(ValueError, match="proposal.log_density"):
        MetropolisHastings(type("P", (), {"sample": lambda s, x, g: x, "log_density": 3})())
    with pytest.raises(ValueError, match="log_density"):
        RandomWalkMH(proposal=GaussianRandomWalk(1.0))  # symmetric: use MetropolisHastings
    with pytest.raises(ValueError, match="scale"):
        GaussianRandomWalk(-1.0)
    bad_shape = type("P", (), {"sample": lambda s, x, g: x[:, :1]})()
    k = MetropolisHastings(bad_shape)
    t = type("T", (), {"log_prob": lambda self, x: -(x * x).sum(-1)})()
    with pytest.raises(ValueError, match="proposal.sample"):
        k.step(k.init(torch.zeros(3, 2), t), t)


def test_non_finite_proposals_are_rejected_and_counted():
    nan = type("P", (), {"sample": lambda s, x, g: torch.full_like(x, math.nan)})()
    k = MetropolisHastings(nan)
    t = type("T", (), {"log_prob": lambda self, x: -(x * x).sum(-1)})()
    state = k.init(torch.zeros(4, 2), t)
    new, info = k.step(state, t)
    assert not info.accepted.any() and info.divergent.all()
    assert torch.equal(new.x, state.x)
