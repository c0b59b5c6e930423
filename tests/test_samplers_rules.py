"""Update rules against independent float64 formulas, with injected noise."""

import math

import torch
from mcse import chain_mean_and_se

from diffusion_course.samplers import RandomWalkMH, sample
from diffusion_course.samplers.base import divergence_mask
from diffusion_course.samplers.rules import (
    langevin_log_density,
    langevin_update,
    metropolis_accept,
    metropolis_log_ratio,
    tempered_langevin_update,
)


def test_langevin_update_is_the_euler_maruyama_step():
    g = torch.Generator().manual_seed(0)
    x, s, xi = (torch.randn(5, 3, generator=g, dtype=torch.float64) for _ in range(3))
    h = 0.37
    expected = x.numpy() + h * s.numpy() + math.sqrt(2 * h) * xi.numpy()
    assert torch.allclose(langevin_update(x, s, h, xi), torch.from_numpy(expected), atol=1e-14)
    # one step size per chain broadcasts as (chains, 1)
    hs = torch.linspace(0.1, 0.5, 5, dtype=torch.float64)[:, None]
    out = langevin_update(x, s, hs, xi)
    assert torch.allclose(out, x + hs * s + torch.sqrt(2 * hs) * xi, atol=1e-14)


def test_tempered_update_is_the_course_formula():
    g = torch.Generator().manual_seed(1)
    x, s, xi = (torch.randn(4, 2, generator=g, dtype=torch.float64) for _ in range(3))
    tau, T = 0.3, 2.5
    out = tempered_langevin_update(x, s, tau, T, xi)
    assert torch.allclose(out, x + tau ** 2 / (2 * T) * s + tau * xi, atol=1e-14)


def test_langevin_log_density_matches_normal():
    g = torch.Generator().manual_seed(2)
    x, y, s = (torch.randn(6, 3, generator=g, dtype=torch.float64) for _ in range(3))
    h = 0.2
    exact = torch.distributions.Normal(x + h * s, math.sqrt(2 * h)).log_prob(y).sum(-1)
    const = -1.5 * math.log(4 * math.pi * h)  # the dropped constant, equal in both directions
    assert torch.allclose(langevin_log_density(y, x, s, h) + const, exact, atol=1e-12)


def test_divergence_mask():
    e = torch.tensor([0.0, -5.0, 999.0, 1001.0, math.inf, math.nan], dtype=torch.float64)
    assert divergence_mask(e, 1000.0).tolist() == [False, False, False, True, True, True]


def test_metropolis_ratio_and_accept():
    new = torch.tensor([0.0, -1.0, float("nan"), float("-inf"), 2.0], dtype=torch.float64)
    old = torch.zeros(5, dtype=torch.float64)
    r = metropolis_log_ratio(new, old)
    assert r[0] == 0 and r[1] == -1 and r[2] == -math.inf and r[3] == -math.inf and r[4] == 2
    # A proposal where the target is +inf (broken there) is rejected, not taken.
    assert metropolis_log_ratio(torch.tensor([math.inf]), torch.zeros(1)).item() == -math.inf
    qb, qf = torch.full((5,), 0.5, dtype=torch.float64), torch.full((5,), 0.2, dtype=torch.float64)
    assert torch.allclose(metropolis_log_ratio(new, old, qb, qf)[[0, 1, 4]],
                          torch.tensor([0.3, -0.7, 2.3], dtype=torch.float64))
    acc, prob = metropolis_accept(r, torch.log(torch.full((5,), 0.5, dtype=torch.float64)))
    assert acc.tolist() == [True, False, False, False, True]
    assert torch.allclose(prob, torch.tensor([1.0, math.exp(-1), 0, 0, 1], dtype=torch.float64))


class _Independence:
    """q(y | x) = N(y; 1, 1.5^2), independent of x: strongly asymmetric."""

    loc, scale = 1.0, 1.5

    def sample(self, x, generator):
        return self.loc + self.scale * torch.randn(x.shape, generator=generator, dtype=x.dtype)

    def log_prob(self, y, x):
        return torch.distributions.Normal(self.loc, self.scale).log_prob(y).sum(-1)


class _ForgetsHastings(_Independence):
    """The same proposal, but reported as if symmetric: the planted bug."""

    def log_prob(self, y, x):
        return torch.zeros(y.shape[:-1], dtype=y.dtype)


def _independence_run(proposal):
    target = torch.distributions.Normal(torch.zeros(1, dtype=torch.float64), 1.0)
    target_1d = type("T", (), {"log_prob": lambda self, x: target.log_prob(x).sum(-1)})()
    x0 = torch.zeros(200, 1, dtype=torch.float64)
    res = sample(RandomWalkMH(proposal=proposal), target_1d, x0, 400, warmup=50, adapt=None, seed=3)
    return chain_mean_and_se(res.samples[..., 0])


def test_independence_sampler_needs_the_hastings_term():
    m, se = _independence_run(_Independence())
    assert abs(m) < 4 * se  # exact: mean 0 within 4 standard errors
    m_bug, se_bug = _independence_run(_ForgetsHastings())
    # Without the Hastings term the chain targets p(x) q(x) ∝ N(0.31, 0.83^2) instead.
    assert m_bug > 0.2 and abs(m_bug - 1 / 3.25) < 5 * se_bug
