"""2-D toy densities: exact log-densities integrate to one and agree with the samplers."""

import math

import pytest
import torch

from diffusion_course.data import (
    TOY_DENSITIES,
    Checkerboard,
    EightGaussians,
    Pinwheel,
    toy_density,
)

WITH_DENSITY = [n for n, c in TOY_DENSITIES.items() if hasattr(c, "log_prob")]


def grid(box=6.0, res=151):
    g = torch.linspace(-box, box, res, dtype=torch.float64)
    x, y = torch.meshgrid(g, g, indexing="ij")
    return torch.stack([x, y], -1), (g[1] - g[0]).item() ** 2


@pytest.mark.parametrize("name", WITH_DENSITY)
def test_density_integrates_to_one(name):
    pts, cell = grid()
    mass = toy_density(name).log_prob(pts).exp().sum().item() * cell
    # Riemann sum on a 0.08 grid (0.4 std of the smooth sets' kernels): smooth
    # densities to ~1e-4 (plus the quadrature's ~1e-3 at curve ends); the
    # checkerboard's edges cut cells, an error of order spacing x edge / area ~ 1e-2.
    tol = 3e-2 if name == "checkerboard" else 2e-3
    assert abs(mass - 1.0) < tol


@pytest.mark.parametrize("name", WITH_DENSITY)
def test_samples_follow_the_density(name):
    """Chi-square test of sample counts in 8x8 cells of [-4, 4]^2 against the
    cell probabilities integrated from exp(log_prob) on a fine sub-grid."""
    n, cells, sub = 20000, 8, 20
    density = toy_density(name)
    x = density.sample(n, torch.Generator().manual_seed(0)).double()
    edges = torch.linspace(-4, 4, cells + 1, dtype=torch.float64)
    idx = torch.bucketize(x.clamp(-4 + 1e-9, 4 - 1e-9), edges[1:-1])
    inside = (x.abs() < 4).all(1)
    counts = torch.bincount(idx[inside, 0] * cells + idx[inside, 1], minlength=cells**2)
    fine = torch.linspace(-4, 4, cells * sub + 1, dtype=torch.float64)
    mid = 0.5 * (fine[1:] + fine[:-1])
    gx, gy = torch.meshgrid(mid, mid, indexing="ij")
    p = density.log_prob(torch.stack([gx, gy], -1)).exp() * (8 / (cells * sub)) ** 2
    probs = p.reshape(cells, sub, cells, sub).sum((1, 3)).reshape(-1)
    expected = n * probs
    keep = expected > 5  # the usual validity condition of the chi-square approximation
    chi2 = (((counts[keep] - expected[keep]) ** 2) / expected[keep]).sum().item()
    dof = int(keep.sum()) - 1
    # chi2 ~ dof +- sqrt(2 dof); allow 5 standard deviations (quadrature error of
    # the cell probabilities is far below the counting noise at n = 20000)
    assert chi2 < dof + 5 * math.sqrt(2 * dof), (chi2, dof)


@pytest.mark.parametrize("name", ["two_moons", "swiss_roll"])
def test_quadrature_matches_a_finer_rule(name):
    coarse, fine = toy_density(name), toy_density(name)
    fine.nodes = 8192
    pts, _ = grid(res=41)
    a, b = coarse.log_prob(pts), fine.log_prob(pts)
    near = b > -10
    assert (a - b)[near].abs().max() < 0.01  # the documented accuracy


def test_eight_gaussians_exact_moments():
    d = EightGaussians()
    x = d.sample(40000, torch.Generator().manual_seed(1)).double()
    # mean 0, covariance (r^2/2 + s^2) I by symmetry of the 8 centers
    var = d.radius**2 / 2 + d.std**2
    se_mean = math.sqrt(var / len(x))
    assert (x.mean(0).abs() < 5 * se_mean).all()  # 5 standard errors
    se_var = var * math.sqrt(2 / len(x)) * 1.5  # non-Gaussian (bimodal) fourth moment margin
    assert (torch.var(x, 0) - var).abs().max() < 5 * se_var
    torch.testing.assert_close(d.log_prob(d.centers()), d.log_prob(d.centers()[:1]).expand(8))


def test_checkerboard_support_and_uniformity():
    d = Checkerboard()
    x = d.sample(5000, torch.Generator().manual_seed(2))
    assert torch.isfinite(d.log_prob(x)).all()
    assert torch.allclose(d.log_prob(x), torch.full((5000,), -math.log(32.0)))
    # the white squares have density 0
    assert d.log_prob(torch.tensor([[-3.0, -1.0], [1.0, 3.0], [5.0, 0.0]])).isinf().all()


def test_pinwheel_has_no_density_and_is_symmetric():
    d = Pinwheel()
    assert not hasattr(d, "log_prob")
    x = d.sample(20000, torch.Generator().manual_seed(3)).double()
    # five arms at 72 degree steps: the mean is exactly zero
    se = x.std(0) / math.sqrt(len(x))
    assert (x.mean(0).abs() < 5 * se).all()
    # radial scale: |x| / 2 is the norm of (N(1, .3^2), N(0, .1^2)), mean^2 = 1 + .09 + .01
    assert abs(((x / 2) ** 2).sum(1).mean().item() - 1.1) < 0.02


def test_sampling_is_seeded_and_bad_input_is_named():
    for name in TOY_DENSITIES:
        d = toy_density(name)
        a = d.sample(10, torch.Generator().manual_seed(5))
        b = d.sample(10, torch.Generator().manual_seed(5))
        assert torch.equal(a, b) and a.shape == (10, 2)
    with pytest.raises(ValueError, match="name must be one of"):
        toy_density("spirals")
    with pytest.raises(ValueError, match=r"x must have shape \(\.\.\., 2\)"):
        EightGaussians().log_prob(torch.zeros(3, 3))
