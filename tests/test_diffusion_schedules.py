"""Noise schedules and time grids: exact tables, both ends, learned gamma, bad input."""

import math

import pytest
import torch

from diffusion_course.models.diffusion import (
    SPACINGS,
    DiscreteSchedule,
    LearnedGamma,
    LinearGamma,
    cosine_schedule,
    linear_schedule,
    time_grid,
)


def test_linear_schedule_table_matches_cumprod():
    s = linear_schedule()
    assert s.T == 1000
    assert s.beta(torch.tensor(0)).item() == pytest.approx(1e-4, rel=1e-12)
    assert s.beta(torch.tensor(999)).item() == pytest.approx(0.02, rel=1e-12)
    t = torch.arange(1000)
    # Independent float64 product (not the log-cumsum used inside).
    ref = torch.cumprod(1 - torch.linspace(1e-4, 0.02, 1000, dtype=torch.float64), 0)
    torch.testing.assert_close(s.alpha_bar(t), ref, rtol=1e-12, atol=0)
    torch.testing.assert_close(s.sigma2(t) + s.alpha_bar(t), torch.ones(1000, dtype=torch.float64))
    assert s.alpha_bar(torch.tensor(-1)).item() == 1.0
    assert s.log_snr(torch.tensor(-1)).item() == math.inf


def test_cosine_schedule_ends_are_finite_and_documented():
    s = cosine_schedule()
    t = torch.arange(1000)
    ab = s.alpha_bar(t)
    assert torch.all(s.betas <= 0.999)
    assert 0 < ab[-1] < 1e-8                     # near 0 at t = T-1, not 0
    assert 1 - ab[0] < 1e-4 and 1 - ab[0] > 0    # near 1 at t = 0, not 1
    # sigma^2 at t = 0 keeps its digits: compare with float64 1 - ab computed directly.
    assert s.sigma2(torch.tensor(0)).item() == pytest.approx(float(s.betas[0]), rel=1e-12)
    lam = s.log_snr(t)
    assert torch.all(torch.isfinite(lam)) and torch.all(lam[1:] < lam[:-1])
    # Away from the cap, alpha_bar follows f(t+1)/f(0) of Nichol & Dhariwal Eq. 17.
    f = lambda u: math.cos((u / 1000 + 0.008) / 1.008 * math.pi / 2) ** 2
    assert ab[499].item() == pytest.approx(f(500) / f(0), rel=1e-10)


@pytest.mark.parametrize("bad", [torch.tensor([0.0, 0.1]), torch.tensor([0.5, 1.0]), torch.tensor([])])
def test_discrete_schedule_rejects_bad_betas(bad):
    with pytest.raises(ValueError, match="betas"):
        DiscreteSchedule(bad)


def test_discrete_schedule_rejects_out_of_range_times():
    s = linear_schedule(T=10)
    with pytest.raises(ValueError, match="t"):
        s.alpha_bar(torch.tensor(10))
    with pytest.raises(ValueError, match="t"):
        s.alpha_bar(torch.tensor(-2))
    with pytest.raises(ValueError, match="integer"):
        s.alpha_bar(torch.tensor(0.5))
    with pytest.raises(ValueError, match="T"):
        linear_schedule(T=0)


def test_linear_gamma_accessors():
    s = LinearGamma(-10.0, 6.0)
    t = torch.linspace(0, 1, 11, dtype=torch.float64)
    torch.testing.assert_close(s.gamma(t), -10 + 16 * t)
    torch.testing.assert_close(s.alpha_bar(t), torch.sigmoid(10 - 16 * t))
    torch.testing.assert_close(s.alpha_bar(t) + s.sigma2(t), torch.ones_like(t))
    with pytest.raises(ValueError, match="t"):
        s.alpha_bar(torch.tensor(1.5))
    with pytest.raises(ValueError, match="gamma_min"):
        LinearGamma(1.0, 0.0)


@pytest.mark.parametrize("schedule", [linear_schedule(), cosine_schedule(), LinearGamma()])
def test_t_from_log_snr_inverts_log_snr(schedule):
    t = torch.tensor([0, 1, 17, 500, 998, 999]) if schedule.discrete else torch.rand(20).double()
    t_back = schedule.t_from_log_snr(schedule.log_snr(t))
    torch.testing.assert_close(t_back, t.double(), atol=1e-6, rtol=0)


def test_learned_gamma_starts_at_its_ends_and_is_monotone():
    torch.manual_seed(0)
    s = LearnedGamma(-13.3, 5.0, hidden=64)
    t = torch.linspace(0, 1, 101)
    g = s.gamma(t).detach()
    assert g[0].item() == pytest.approx(-13.3, abs=1e-4)
    assert g[-1].item() == pytest.approx(5.0, abs=1e-4)
    assert torch.all(g[1:] > g[:-1])
    # gamma' by autograd matches a central finite difference (float64 copy of the net).
    s64 = s.double()
    tt = torch.tensor([0.2, 0.5, 0.8], dtype=torch.float64)
    h = 1e-6
    fd = (s64.gamma(tt + h) - s64.gamma(tt - h)) / (2 * h)
    torch.testing.assert_close(s64.gamma_prime(tt).detach(), fd.detach(), rtol=1e-5, atol=1e-6)


def test_learned_gamma_pushed_out_of_range_stays_finite_and_bounded():
    torch.manual_seed(1)
    s = LearnedGamma(hidden=32)
    with torch.no_grad():
        for p in s.parameters():
            p.fill_(1e4)
    t = torch.linspace(0, 1, 51)
    g = s.gamma(t)
    assert torch.all(torch.isfinite(g))
    assert torch.all(g >= s.gamma_lo) and torch.all(g <= s.gamma_hi)
    assert torch.all(g[1:] >= g[:-1])
    assert torch.all(torch.isfinite(s.alpha(t))) and torch.all(torch.isfinite(s.sigma(t)))
    with torch.no_grad():
        s.raw_gamma_0.fill_(-1e4)
        s.raw_gamma_1.fill_(-1e4)
    assert torch.all(torch.isfinite(s.gamma(t)))
    with pytest.raises(ValueError, match="gamma_min"):
        LearnedGamma(gamma_min=-40.0)


@pytest.mark.parametrize("spacing", SPACINGS)
@pytest.mark.parametrize("num", [1, 2, 5, 50, 1000])
def test_discrete_grids_are_strictly_decreasing_and_in_range(spacing, num):
    for s in (linear_schedule(), cosine_schedule()):
        g = time_grid(s, num, spacing)
        assert g.dtype == torch.long and g.numel() == num
        assert torch.all(g[1:] < g[:-1]) and g.min() >= 0 and g.max() <= 999
        if spacing != "trailing" and num > 1:
            assert g[0] == 999 and g[-1] == 0
        if spacing == "trailing":
            assert g[0] == 999
    assert torch.equal(time_grid(linear_schedule(), 10, "trailing"),
                       torch.tensor([999, 899, 799, 699, 599, 499, 399, 299, 199, 99]))


@pytest.mark.parametrize("spacing", SPACINGS)
def test_continuous_grids(spacing):
    g = time_grid(LinearGamma(), 8, spacing)
    assert g.dtype == torch.float64 and torch.all(g[1:] < g[:-1])
    assert g.max() <= 1 and g.min() >= 0 and g[0] == pytest.approx(1.0)


def test_grid_bad_input():
    with pytest.raises(ValueError, match="num"):
        time_grid(linear_schedule(T=10), 11)
    with pytest.raises(ValueError, match="num"):
        time_grid(linear_schedule(T=10), 0)
    with pytest.raises(ValueError, match="spacing"):
        time_grid(linear_schedule(T=10), 3, "leading")
