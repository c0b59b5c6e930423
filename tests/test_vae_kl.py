"""The VAE's Gaussian helpers against torch.distributions and exact values."""

import math

import torch
from torch.distributions import Independent, Normal, kl_divergence

from diffusion_course.models.vae import (
    count_active_units,
    iwae_from_log_weights,
    kl_normal,
    log_normal,
    soft_clamp,
)


def _diag(mu, logvar):
    return Independent(Normal(mu, (0.5 * logvar).exp()), 1)


def test_kl_matches_torch_distributions():
    g = torch.Generator().manual_seed(0)
    mu_q, mu_p = torch.randn(2, 64, 5, generator=g, dtype=torch.float64)
    lv_q, lv_p = 2 * torch.randn(2, 64, 5, generator=g, dtype=torch.float64)
    ref = kl_divergence(_diag(mu_q, lv_q), _diag(mu_p, lv_p))
    torch.testing.assert_close(kl_normal(mu_q, lv_q, mu_p, lv_p), ref, rtol=1e-12, atol=1e-12)
    # default prior N(0, I)
    ref0 = kl_divergence(_diag(mu_q, lv_q), _diag(torch.zeros_like(mu_q), torch.zeros_like(lv_q)))
    torch.testing.assert_close(kl_normal(mu_q, lv_q), ref0, rtol=1e-12, atol=1e-12)
    # KL(q || q) = 0 exactly
    assert kl_normal(mu_q, lv_q, mu_q, lv_q).abs().max() < 1e-12


def test_log_normal_matches_torch():
    g = torch.Generator().manual_seed(1)
    x, mu = torch.randn(2, 7, 3, generator=g, dtype=torch.float64)
    lv = torch.randn(7, 3, generator=g, dtype=torch.float64)
    torch.testing.assert_close(log_normal(x, mu, lv), _diag(mu, lv).log_prob(x), rtol=1e-12,
                               atol=1e-12)


def test_soft_clamp_identity_inside_and_bounded_outside():
    x = torch.linspace(-4.0, 0.0, 41, dtype=torch.float64)
    # identity to within softplus(-5) ~ 7e-3 when 5 away from both ends
    assert (soft_clamp(x, -10.0, 5.0) - x).abs().max() < 7e-3
    big = torch.tensor([-1e4, -1e3, 1e3, 1e4], dtype=torch.float64, requires_grad=True)
    y = soft_clamp(big, -10.0, 5.0)
    assert torch.allclose(y.detach(), torch.tensor([-10.0, -10.0, 5.0, 5.0], dtype=torch.float64))
    y.sum().backward()
    assert torch.isfinite(big.grad).all() and (big.grad >= 0).all()
    # monotone, strictly inside the bounds for moderate inputs
    z = soft_clamp(torch.linspace(-30, 30, 601, dtype=torch.float64), -10.0, 5.0)
    eps = math.log1p(math.exp(-15.0))  # the documented undershoot at the lower end
    assert (z.diff() > 0).all() and z.min() > -10.0 - eps and z.max() < 5.0


def test_iwae_from_log_weights_exact():
    # weights w = (1, 3) for one point: IWAE_1 = mean(log w), IWAE_2 = log(mean w)
    log_w = torch.log(torch.tensor([[1.0], [3.0]], dtype=torch.float64))
    assert math.isclose(iwae_from_log_weights(log_w, 1).item(), 0.5 * math.log(3.0))
    assert math.isclose(iwae_from_log_weights(log_w, 2).item(), math.log(2.0))
    # four draws, k=2: groups {1, 3} and {2, 6}
    log_w = torch.log(torch.tensor([[1.0], [3.0], [2.0], [6.0]], dtype=torch.float64))
    expected = 0.5 * (math.log(2.0) + math.log(4.0))
    assert math.isclose(iwae_from_log_weights(log_w, 2).item(), expected)


def test_iwae_rejects_k_not_dividing_draws():
    import pytest

    with pytest.raises(ValueError, match="k must divide"):
        iwae_from_log_weights(torch.zeros(10, 3), 3)


def test_active_units_counts_varying_dimensions():
    g = torch.Generator().manual_seed(2)
    mean = torch.zeros(500, 4)
    mean[:, 0] = torch.randn(500, generator=g)  # variance ~1: active
    mean[:, 1] = 0.01 * torch.randn(500, generator=g)  # variance 1e-4: inactive
    mean[:, 3] = 0.5 * torch.randn(500, generator=g)  # variance 0.25: active
    assert count_active_units(mean) == 2
    assert count_active_units(mean[:1]) == 0
