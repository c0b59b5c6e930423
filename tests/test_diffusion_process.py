"""Forward process, posterior and parameterisations against independent float64 math."""

import pytest
import torch

from diffusion_course.models.diffusion import (
    LinearGamma,
    convert,
    cosine_schedule,
    from_x0_eps,
    linear_schedule,
    q_posterior,
    q_sample,
    to_x0_eps,
)


def _posterior_by_conditioning(betas, x0, x_t, t, s):
    """Condition the joint Gaussian of (x_s, x_t) | x_0, built step by step from the betas."""
    alphas = 1 - betas
    ab = torch.cumprod(alphas, 0)
    ab_s = ab[s] if s >= 0 else torch.tensor(1.0, dtype=torch.float64)
    ab_ts = torch.prod(alphas[s + 1 : t + 1])        # x_t = sqrt(ab_ts) x_s + noise
    var_s, var_t = 1 - ab_s, 1 - ab[t]
    cov = ab_ts.sqrt() * var_s
    mean = ab_s.sqrt() * x0 + cov / var_t * (x_t - ab[t].sqrt() * x0)
    var = var_s - cov ** 2 / var_t
    return mean, var


@pytest.mark.parametrize("make", [linear_schedule, cosine_schedule])
@pytest.mark.parametrize("t,s", [(1, 0), (0, -1), (500, 499), (999, 998), (999, 100), (50, -1)])
def test_posterior_matches_conditioning(make, t, s):
    sched = make()
    g = torch.Generator().manual_seed(t)
    x0 = torch.randn(4, 3, generator=g, dtype=torch.float64)
    x_t = torch.randn(4, 3, generator=g, dtype=torch.float64)
    tt, ss = torch.full((4,), t), torch.full((4,), s)
    mean, var = q_posterior(sched, x0, x_t, tt, ss)
    ref_mean, ref_var = _posterior_by_conditioning(sched.betas, x0, x_t, t, s)
    torch.testing.assert_close(mean, ref_mean, rtol=1e-9, atol=1e-12)
    torch.testing.assert_close(var, ref_var.expand(4), rtol=1e-7, atol=1e-15)
    if s == t - 1:   # the default earlier time is t - 1
        torch.testing.assert_close(q_posterior(sched, x0, x_t, tt)[0], mean)


def test_posterior_of_continuous_schedule_needs_s():
    with pytest.raises(ValueError, match="s"):
        q_posterior(LinearGamma(), torch.zeros(2, 1), torch.zeros(2, 1), torch.ones(2) * 0.5)


def test_q_sample_moments():
    # x_t = alpha x0 + sigma eps: mean alpha x0 and variance sigma^2, to 5 standard errors.
    sched = linear_schedule()
    n = 200_000
    g = torch.Generator().manual_seed(0)
    x0 = torch.full((n, 1), 2.0, dtype=torch.float64)
    t = torch.full((n,), 300)
    x_t = q_sample(sched, x0, t, torch.randn(n, 1, generator=g, dtype=torch.float64))
    a, s = sched.alpha(torch.tensor(300)).item(), sched.sigma(torch.tensor(300)).item()
    assert abs(x_t.mean().item() - 2 * a) < 5 * s / n ** 0.5
    assert abs(x_t.var().item() - s ** 2) < 5 * s ** 2 * (2 / n) ** 0.5


@pytest.mark.parametrize("pred", ["eps", "x0", "v", "score"])
def test_parameterisations_round_trip(pred):
    g = torch.Generator().manual_seed(1)
    x0 = torch.randn(5, 2, generator=g, dtype=torch.float64)
    eps = torch.randn(5, 2, generator=g, dtype=torch.float64)
    alpha_bar = torch.rand(5, generator=g, dtype=torch.float64) * 0.98 + 0.01
    a, s = alpha_bar.sqrt(), (1 - alpha_bar).sqrt()
    x_t = a[:, None] * x0 + s[:, None] * eps
    out = from_x0_eps(x0, eps, a, s, pred)
    x0_back, eps_back = to_x0_eps(out, x_t, a, s, pred)
    torch.testing.assert_close(x0_back, x0)
    torch.testing.assert_close(eps_back, eps)
    for other in ("eps", "x0", "v", "score"):
        torch.testing.assert_close(convert(out, x_t, a, s, pred, other),
                                   from_x0_eps(x0, eps, a, s, other))
    with pytest.raises(ValueError, match="prediction"):
        to_x0_eps(out, x_t, a, s, "noise")


def test_v_definition():
    # v = alpha eps - sigma x0 (Salimans & Ho 2022), written out once here.
    x0, eps = torch.tensor([[1.0]]), torch.tensor([[2.0]])
    a, s = torch.tensor([0.6]), torch.tensor([0.8])
    assert from_x0_eps(x0, eps, a, s, "v").item() == pytest.approx(0.6 * 2 - 0.8 * 1)
