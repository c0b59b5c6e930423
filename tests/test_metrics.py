"""Metrics against closed forms: moments, W2 of Gaussians, Gaussian-kernel MMD, grid KL/TV."""

import math

import numpy as np
import pytest
import torch

from diffusion_course import metrics as M


def gen(seed):
    return torch.Generator().manual_seed(seed)


def normal_cdf(x):
    return 0.5 * (1.0 + math.erf(x / math.sqrt(2.0)))


# ---------------------------------------------------------------------------
# Moment errors (exact arithmetic on hand-made samples)


def test_mean_error_max_and_rms():
    samples = torch.tensor([[1.0, 2.0], [3.0, 6.0]])  # mean (2, 4)
    # |xbar - mu| / sigma = (2/1, 4/4) = (2, 1)
    assert M.mean_error(samples, [0.0, 0.0], [1.0, 4.0]) == pytest.approx(2.0)
    assert M.mean_error(samples, [0.0, 0.0], [1.0, 4.0], "rms") == pytest.approx(math.sqrt(2.5))
    assert M.mean_error(samples, [0.0, 0.0], torch.diag(torch.tensor([1.0, 16.0]))) == pytest.approx(2.0)
    assert M.mean_error(samples, [0.0, 0.0], 2.0) == pytest.approx(2.0)
    # (num_samples, chains, dim) draws are pooled over their leading axes.
    assert M.mean_error(samples.reshape(1, 2, 2), [2.0, 4.0], 1.0) == pytest.approx(0.0)


def test_cov_error_relative_frobenius():
    x = torch.tensor([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    # Unbiased sample covariance is (2/3) I; against I the relative error is 1/3.
    assert M.cov_error(x, torch.eye(2)) == pytest.approx(1.0 / 3.0)
    assert M.cov_error(x, torch.eye(2) * 2.0 / 3.0) == pytest.approx(0.0, abs=1e-7)


def test_moment_errors_reject_bad_input():
    with pytest.raises(ValueError, match="mean"):
        M.mean_error(torch.zeros(5, 3), torch.zeros(2), 1.0)
    with pytest.raises(ValueError, match="cov_or_std"):
        M.mean_error(torch.zeros(5, 3), torch.zeros(3), torch.ones(2))
    with pytest.raises(ValueError, match="samples"):
        M.cov_error(torch.zeros(5), torch.eye(1))
    with pytest.raises(ValueError, match="reduction"):
        M.mean_error(torch.zeros(5, 1), torch.zeros(1), 1.0, "mean")


# ---------------------------------------------------------------------------
# Wasserstein


def test_w2_of_gaussian_quantile_sets_is_exact():
    # Common quantile grid z_i = Phi^{-1}((i - 1/2)/n): W2^2 between mu1 + s1 z and
    # mu2 + s2 z is (mu1 - mu2)^2 + (s1 - s2)^2 mean(z^2) exactly (mean z = 0).
    n = 1000
    u = (torch.arange(n, dtype=torch.float64) + 0.5) / n
    z = torch.special.ndtri(u)
    a, b = 1.0 + 2.0 * z, -0.5 + 0.5 * z[torch.randperm(n, generator=gen(0))]
    exact = 1.5**2 + 1.5**2 * z.square().mean()
    assert M.wasserstein2_1d(a[None], b[None]).item() == pytest.approx(exact.item(), rel=1e-12)
    # In one dimension every projection is +-1, so sliced W2 is W2 itself;
    # and it tends to the Gaussian closed form (mu1-mu2)^2 + (s1-s2)^2 as n grows.
    sw = M.sliced_wasserstein2(a[:, None], b[:, None], num_projections=4, generator=gen(1))
    assert sw**2 == pytest.approx(exact.item(), rel=1e-12)
    assert sw**2 == pytest.approx(1.5**2 + 1.5**2, rel=5e-3)


def test_w2_unequal_sizes_matches_replicated_atoms():
    # n = 3 and m = 5 atoms: replicate each a-atom 5 times and each b-atom 3 times
    # (15 equal atoms each); W2^2 is then the mean squared difference of sorted copies.
    a = torch.randn(4, 3, generator=gen(2), dtype=torch.float64)
    b = torch.randn(4, 5, generator=gen(3), dtype=torch.float64)
    ra = torch.sort(a, -1).values.repeat_interleave(5, -1)
    rb = torch.sort(b, -1).values.repeat_interleave(3, -1)
    np.testing.assert_allclose(M.wasserstein2_1d(a, b), (ra - rb).square().mean(-1), rtol=1e-12)


def test_sliced_w2_of_isotropic_gaussians():
    # Exact SW2^2 = |mu1 - mu2|^2 / d + (s1 - s2)^2 = 1 + 0.25. Ten replicates give
    # the standard error; the allowance adds the estimator's finite-n floor (SW2^2
    # of two samples of one distribution, measured in the same run): 4 SE + floor.
    d, n, reps = 3, 1000, 10
    mu = torch.tensor([1.0, -1.0, 1.0], dtype=torch.float64)
    exact = 1.25
    g = gen(4)
    vals, floors = [], []
    for _ in range(reps):
        a = torch.randn(n, d, generator=g, dtype=torch.float64)
        b = 1.5 * torch.randn(n, d, generator=g, dtype=torch.float64) + mu
        c = torch.randn(n, d, generator=g, dtype=torch.float64)
        vals.append(M.sliced_wasserstein2(a, b, 256, g) ** 2)
        floors.append(M.sliced_wasserstein2(a, c, 256, g) ** 2)
    vals = np.array(vals)
    se = vals.std(ddof=1) / math.sqrt(reps)
    assert abs(vals.mean() - exact) < 4.0 * se + np.mean(floors)
    assert np.mean(floors) < 0.02 * exact


# ---------------------------------------------------------------------------
# MMD


def gaussian_kernel_mean(d, h, s1, s2, delta2):
    """E exp(-|X - Y|^2 / (2 h^2)) for X ~ N(mu1, s1^2 I), Y ~ N(mu2, s2^2 I) in d dims."""
    v = h * h + s1 * s1 + s2 * s2
    return (h * h / v) ** (d / 2.0) * math.exp(-delta2 / (2.0 * v))


def test_mmd_is_unbiased_for_gaussians():
    # MMD^2 = E k(X,X') + E k(Y,Y') - 2 E k(X,Y), closed form with a fixed bandwidth.
    # The U-statistic is unbiased: the mean of 20 replicates lies within 4 SE.
    d, h, n, reps = 2, 1.0, 300, 20
    mu = torch.tensor([0.5, 0.0], dtype=torch.float64)
    exact = (gaussian_kernel_mean(d, h, 1.0, 1.0, 0.0) + gaussian_kernel_mean(d, h, 1.2, 1.2, 0.0)
             - 2.0 * gaussian_kernel_mean(d, h, 1.0, 1.2, 0.25))
    g = gen(5)
    same, diff = [], []
    for _ in range(reps):
        a = torch.randn(n, d, generator=g, dtype=torch.float64)
        b = 1.2 * torch.randn(n, d, generator=g, dtype=torch.float64) + mu
        c = torch.randn(n, d, generator=g, dtype=torch.float64)
        diff.append(M.mmd(a, b, bandwidth=h, block=128))
        same.append(M.mmd(a, c, bandwidth=h))
    for vals, target in ((np.array(diff), exact), (np.array(same), 0.0)):
        se = vals.std(ddof=1) / math.sqrt(reps)
        assert abs(vals.mean() - target) < 4.0 * se, (vals.mean(), target, se)
    # The difference is many standard errors away from zero: MMD sees it.
    assert np.mean(diff) > 10.0 * np.std(same, ddof=1) / math.sqrt(reps)


def test_mmd_median_heuristic_is_scale_invariant():
    a = torch.randn(200, 3, generator=gen(6), dtype=torch.float64)
    b = torch.randn(150, 3, generator=gen(7), dtype=torch.float64) + 0.3
    assert M.mmd(7.0 * a, 7.0 * b) == pytest.approx(M.mmd(a, b), rel=1e-10)
    assert M.median_bandwidth(7.0 * a, 7.0 * b) == pytest.approx(7.0 * M.median_bandwidth(a, b))
    with pytest.raises(ValueError, match="bandwidth"):
        M.mmd(a, b, bandwidth=-1.0)
    with pytest.raises(ValueError, match="same dim"):
        M.mmd(a, b[:, :2])


# ---------------------------------------------------------------------------
# Grids


def gaussian_log_prob(shift):
    return lambda x: -0.5 * ((x[:, 0] - shift) ** 2 + x[:, 1] ** 2)


def test_density_grid_normalizes_and_orders_axes():
    box = (-6.0, 6.0, -3.0, 3.0)
    p = M.density_grid(lambda x: -0.5 * (x[:, 0] - 1.0) ** 2 - 0.5 * x[:, 1] ** 2, box, 120,
                       dtype=torch.float64)
    assert p.shape == (120, 120) and p.sum().item() == pytest.approx(1.0)
    xs = torch.linspace(-6.0, 6.0, 121, dtype=torch.float64)
    centres = 0.5 * (xs[1:] + xs[:-1])
    # First axis is x: the x-marginal's mean is the shift, 1 (the box cuts off
    # mass P(z > 5) = 3e-7 on one side only, moving the mean by about 1.5e-6).
    assert (p.sum(1) * centres).sum().item() == pytest.approx(1.0, abs=1e-5)
    with pytest.raises(ValueError, match="NaN"):
        M.density_grid(lambda x: torch.full((x.shape[0],), float("nan")), box, 10)
    with pytest.raises(ValueError, match="box"):
        M.density_grid(gaussian_log_prob(0.0), (1.0, -1.0, 0.0, 1.0), 10)


@pytest.mark.parametrize("shift", [0.5, 1.5])
def test_grid_tv_and_kl_of_shifted_gaussians(shift):
    # N(0, I) vs N(shift e_1, I): TV = 2 Phi(shift/2) - 1 and KL = shift^2 / 2 exactly.
    # The box [-8, 8]^2 leaves < 1e-9 mass outside; the midpoint rule's error is
    # O(h^2): at resolution r it must shrink about 4x when r doubles.
    box = (-8.0, 8.0, -8.0, 8.0)
    tv_exact, kl_exact = 2.0 * normal_cdf(shift / 2.0) - 1.0, shift**2 / 2.0
    errors = []
    for res in (40, 80):
        p = M.density_grid(gaussian_log_prob(0.0), box, res, dtype=torch.float64)
        q = M.density_grid(gaussian_log_prob(shift), box, res, dtype=torch.float64)
        errors.append((abs(M.grid_total_variation(p, q) - tv_exact), abs(M.grid_kl(p, q) - kl_exact)))
    tv_err, kl_err = errors[-1]
    assert tv_err < 2e-3 and kl_err < 1e-6
    # KL of two equal-variance Gaussians is exact to rounding on any grid (the
    # log-ratio is linear), so only the TV shows the O(h^2) rate.
    assert errors[0][0] / errors[1][0] > 3.0
    # Callables are turned into grids with the given box and resolution.
    assert M.grid_kl(gaussian_log_prob(0.0), gaussian_log_prob(shift), box, 80) == pytest.approx(
        M.grid_kl(p, q), rel=1e-5)


def test_histogram_grid_counts_and_outside_mass():
    box, res = (0.0, 4.0, 0.0, 4.0), 4
    samples = torch.tensor([[0.5, 2.5], [0.9, 2.1], [0.1, 2.9], [9.0, 9.0]])
    q = M.histogram_grid(samples, box, res)
    assert q[0, 2].item() == pytest.approx(0.75) and q.sum().item() == pytest.approx(0.75)
    p = torch.zeros(res, res)
    p[0, 2] = 1.0
    # 0.5 * (|1 - 0.75| on the cell + |0 - 0.25| outside the box) = 0.25.
    assert M.grid_total_variation(p, q) == pytest.approx(0.25)
    assert M.grid_kl(p, q) == pytest.approx(math.log(1.0 / 0.75))
    empty = M.histogram_grid(samples[:1] + 1.0, box, res)  # all mass in another cell
    assert M.grid_kl(p, empty) == math.inf
    smoothed = M.histogram_grid(samples[:1] + 1.0, box, res, pseudocount=0.5)
    assert smoothed.sum().item() == pytest.approx(1.0) and math.isfinite(M.grid_kl(p, smoothed))


def test_histogram_tv_is_at_its_multinomial_noise_floor():
    # With n samples from p, E|q_c - p_c| ~ sqrt(2 p_c (1 - p_c) / (pi n)) per cell
    # (normal approximation of a binomial count), so E TV ~ 0.5 sum_c of that.
    # The observed TV lies within 25% of this floor (its own spread is well under
    # 5% with 1600 cells); samples shifted by 0.3 sd (exact TV 0.12) are far above it.
    box, res, n = (-4.0, 4.0, -4.0, 4.0), 40, 100_000
    p = M.density_grid(gaussian_log_prob(0.0), box, res, dtype=torch.float64)
    floor = 0.5 * torch.sqrt(2.0 * p * (1 - p) / (math.pi * n)).sum().item()
    x = torch.randn(n, 2, generator=gen(8), dtype=torch.float64)
    tv = M.grid_total_variation(p, M.histogram_grid(x, box, res))
    assert abs(tv - floor) < 0.25 * floor, (tv, floor)
    tv_off = M.grid_total_variation(p, M.histogram_grid(x + torch.tensor([0.3, 0.0]), box, res))
    assert tv_off > 3.0 * floor


# ---------------------------------------------------------------------------
# Error against time


def test_error_curve_prefixes_and_times():
    draws = torch.randn(1000, 4, 2, generator=gen(9))
    timestamps = 0.01 * torch.arange(1, 1001)
    curve = M.error_curve(draws, timestamps, lambda d: d.shape[0], num_points=15, min_samples=10)
    assert curve.num_samples[0] == 10 and curve.num_samples[-1] == 1000
    assert (np.diff(curve.num_samples) > 0).all()
    np.testing.assert_allclose(curve.error, curve.num_samples)
    np.testing.assert_allclose(curve.time, 0.01 * curve.num_samples, rtol=1e-6)
    # Standardized mean error of iid draws: ~ 1/sqrt(4k) per dim, max over 2 dims;
    # the last prefix (N = 4000) is below 4 / sqrt(4000) = 0.063 (4 SE).
    errs = M.error_curve(draws, timestamps, lambda d: M.mean_error(d, torch.zeros(2), 1.0))
    assert errs.error[-1] < 4.0 / math.sqrt(4000)
    with pytest.raises(ValueError, match="timestamps"):
        M.error_curve(draws, timestamps[:10], lambda d: 0.0)


def test_grid_kl_ignores_rounding_outside_the_box():
    """Two grids normalized over the box: float rounding must not create an
    'outside' cell that p charges and q does not (which would give inf)."""
    from diffusion_course.metrics import grid_kl
    g = torch.Generator().manual_seed(0)
    p = torch.rand(50, 50, generator=g, dtype=torch.float64)
    p = p / p.sum()
    p = p * (1 - 1e-15)  # leaves ~1e-15 of 'outside' mass, as rounding does
    q = torch.rand(50, 50, generator=g, dtype=torch.float64)
    q = q / q.sum()
    q[0, 0] += 1.0 - q.sum()  # exactly 1: no outside mass at all
    kl = grid_kl(p, q)
    exact = float((p * (p / q).log()).sum())
    assert abs(kl - exact) < 1e-9
