"""Analytic targets: scores against autograd, the score-alone path, and what HMC asks for."""

import pytest
import torch

from diffusion_course.samplers import HMC
from diffusion_course.samplers import targets as T
from diffusion_course.samplers.targets import log_prob_and_score

TARGETS = {
    "gaussian": lambda: T.Gaussian([1.0, -2.0, 0.5], [[2.0, 0.3, 0.0], [0.3, 1.0, -0.2], [0.0, -0.2, 0.5]]),
    "stiff": lambda: T.IllConditionedGaussian(20, 1e4, seed=3),
    "funnel": lambda: T.NealsFunnel(6),
    "banana": lambda: T.Rosenbrock(),
    "ring": lambda: T.GaussianMixture.ring(),
    "logreg": lambda: T.BayesianLogisticRegression.synthetic(200, 5, seed=1),
}


def _points(target, n=7):
    g = torch.Generator().manual_seed(0)
    return torch.randn(n, target.dim, generator=g, dtype=torch.float64)


@pytest.mark.parametrize("name", sorted(TARGETS))
def test_score_matches_autograd_and_the_score_alone_matches_both(name):
    target = TARGETS[name]()
    x = _points(target)
    xr = x.clone().requires_grad_(True)
    (auto,) = torch.autograd.grad(target.log_prob(xr).sum(), xr)
    lp, grad = target.log_prob_and_grad(x)
    torch.testing.assert_close(grad, auto, rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(lp, target.log_prob(x), rtol=0, atol=0)
    none, alone = target.log_prob_and_grad(x, need_log_prob=False)
    assert none is None
    assert torch.equal(alone, grad) and torch.equal(target.grad_log_prob(x), grad)
    # The core's dispatcher takes the cheaper path when no log-density is wanted.
    lp2, s2 = log_prob_and_score(target, x, need_log_prob=False)
    assert lp2 is None and torch.equal(s2, grad)
    lp3, s3 = log_prob_and_score(target, x)
    assert torch.equal(lp3, lp) and torch.equal(s3, grad)


def test_gaussian_log_density_is_normalized():
    target = TARGETS["gaussian"]()
    x = _points(target)
    exact = torch.distributions.MultivariateNormal(target.mean, target.cov).log_prob(x)
    torch.testing.assert_close(target.log_prob(x), exact, rtol=1e-12, atol=1e-12)


class _Counting(T.AnalyticTarget):
    """A standard normal that counts which of its entry points each call used."""

    dim = 3

    def __init__(self):
        self.calls = {"joint": 0, "score": 0}

    def log_prob_and_grad(self, x, need_log_prob=True):
        self.calls["joint" if need_log_prob else "score"] += 1
        return (-0.5 * (x * x).sum(-1) if need_log_prob else None), -x


@pytest.mark.parametrize("num_leapfrog", [1, 2, 7])
def test_hmc_asks_for_log_p_only_at_the_trajectory_end(num_leapfrog):
    target = _Counting()
    kernel = HMC(step_size=0.3, num_leapfrog=num_leapfrog)
    state = kernel.init(torch.zeros(4, 3, dtype=torch.float64), target)
    target.calls.update(joint=0, score=0)
    g = torch.Generator().manual_seed(0)
    for _ in range(5):
        state, info = kernel.step(state, target, g)
        assert info.grad_evals == num_leapfrog
    assert target.calls == {"joint": 5, "score": 5 * (num_leapfrog - 1)}
