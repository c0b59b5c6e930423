"""Welling & Teh's mixture posterior: the exact grid, SGLD's two modes and their masses.

Mode A is ``theta_2 > 0`` (near (0, 1)), mode B ``theta_2 < 0`` (near (1, -1)).
Final states of independent chains are iid, so a mass has standard error
``sqrt(m (1 - m) / C)`` and a conditional mean ``sd / sqrt(C_mode)``.
"""

import math

import pytest
import torch

from diffusion_course.bayes import mixture
from diffusion_course.metrics import density_grid

BOX = (-1.5, 2.5, -3.0, 3.0)
MODE_B = (1.02, -1.29)


@pytest.fixture(scope="module")
def exact():
    """Data, exact mode-A mass and per-mode mean / sd from a 400 x 400 grid."""
    x = mixture.make_data()
    R = 400
    p = density_grid(lambda t: mixture.log_likelihood(t, x).sum(-1) + mixture.log_prior(t),
                     BOX, R, dtype=torch.float64)
    c1 = BOX[0] + (BOX[1] - BOX[0]) / R * (torch.arange(R, dtype=torch.float64) + 0.5)
    c2 = BOX[2] + (BOX[3] - BOX[2]) / R * (torch.arange(R, dtype=torch.float64) + 0.5)
    grid = torch.stack(torch.meshgrid(c1, c2, indexing="ij"), -1)
    modes = {}
    for name, mask in (("A", grid[..., 1] > 0), ("B", grid[..., 1] <= 0)):
        w = p * mask / (p * mask).sum()
        m = (w[..., None] * grid).sum((0, 1))
        modes[name] = (m, (w[..., None] * (grid - m) ** 2).sum((0, 1)).sqrt())
    return x, float(p[grid[..., 1] > 0].sum()), modes


def test_exact_grid_is_normalised_and_has_two_modes_of_similar_mass(exact):
    x, mass_a, modes = exact
    coarse = mixture.exact_cell_probs(x, BOX, 40)
    assert coarse.shape == (40, 40)
    torch.testing.assert_close(coarse.sum(), torch.tensor(1.0, dtype=torch.float64))
    assert abs(mixture.mode_a_mass(coarse) - mass_a) < 1e-3  # same integral, two grids
    wide = density_grid(lambda t: mixture.log_likelihood(t, x).sum(-1) + mixture.log_prior(t),
                        (-4.5, 5.5, -6.0, 6.0), 200, dtype=torch.float64)
    c1 = -4.5 + 0.05 * (torch.arange(200) + 0.5)
    c2 = -6.0 + 0.06 * (torch.arange(200) + 0.5)
    in_box = (((c1 > BOX[0]) & (c1 < BOX[1]))[:, None] & ((c2 > BOX[2]) & (c2 < BOX[3]))[None])
    assert wide[in_box].sum() > 1 - 1e-5  # the default box holds all but 1e-5 of the mass
    assert 0.35 < mass_a < 0.65
    torch.testing.assert_close(modes["A"][0], torch.tensor([-0.27, 1.30], dtype=torch.float64),
                               atol=0.05, rtol=0)
    torch.testing.assert_close(modes["B"][0], torch.tensor([1.02, -1.29], dtype=torch.float64),
                               atol=0.05, rtol=0)


def test_sgld_keeps_both_modes_with_their_masses_and_shapes(exact):
    """Started at exact draws, 400 SGLD steps (eta = 0.002, batch 10) keep the posterior:
    masses and per-mode means within 4 standard errors; per-mode sds within 4 standard
    errors (sqrt(1 / (2 C_mode)) each) plus 5% for the constant-step inflation (2-4% at
    this eta). In those 400 steps a missing N/n factor inflates the sds by ~sqrt(10) and a
    sqrt(2 eta) noise by ~sqrt(2)."""
    x, mass_a, modes = exact
    C = 1000
    cfg = mixture.MixtureConfig(chains=C, batch_size=10, num_steps=400, burn_in=399,
                                lr_start=0.002, lr_end=0.002, seed=1)
    init = mixture.sample_exact(x, C, torch.Generator().manual_seed(2), BOX)
    _, theta = mixture.run_chains(cfg, x, init=init)
    in_a = theta[:, 1] > 0
    assert abs(in_a.double().mean() - mass_a) < 4 * math.sqrt(mass_a * (1 - mass_a) / C)
    for name, mask in (("A", in_a), ("B", ~in_a)):
        mean, sd = modes[name]
        n = int(mask.sum())
        assert ((theta[mask].mean(0) - mean).abs() < 4 * sd / math.sqrt(n)).all()
        assert ((theta[mask].std(0) / sd - 1).abs() < 0.05 + 4 / math.sqrt(2 * n)).all()


def _from_mode_b(chains, steps, seed, temperature=1.0):
    x = mixture.make_data()
    cfg = mixture.MixtureConfig(chains=chains, batch_size=10, num_steps=steps, burn_in=steps - 1,
                                lr_start=0.02, lr_end=0.02, seed=seed, temperature=temperature)
    init = torch.tensor([MODE_B], dtype=torch.float64).repeat(chains, 1)
    return mixture.run_chains(cfg, x, init=init)[1]


def test_sgld_finds_the_other_mode_where_gradient_descent_stays():
    """All chains start at mode B's centre. SGLD (eta = 0.02) moves mass to mode A (the
    posterior has 51% there; after 600 steps about 30% have crossed — the test asks for
    15%, 5 standard errors below); the same run at temperature 0 (SGD) never leaves B."""
    theta = _from_mode_b(300, 600, seed=3)
    assert (theta[:, 1] > 0).double().mean() > 0.15
    sgd = _from_mode_b(300, 600, seed=3, temperature=0.0)
    assert (sgd[:, 1] < 0).all()


@pytest.mark.slow
def test_sgld_from_one_mode_reaches_the_exact_mode_masses():
    """3000 steps from mode B (mixing takes ~1000): mode A's mass within 4 standard errors."""
    x = mixture.make_data()
    mass_a = mixture.mode_a_mass(mixture.exact_cell_probs(x, BOX, 40))
    C = 300
    theta = _from_mode_b(C, 3000, seed=4)
    assert abs((theta[:, 1] > 0).double().mean() - mass_a) < 4 * math.sqrt(mass_a * (1 - mass_a) / C)
