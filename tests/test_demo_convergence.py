"""The EBM and SGLD report chapters say when a short run has not converged.

The checks are pure functions of a run's output, so they are tested against
inputs whose answer is known: the exact 8-Gaussians density holds its 8 modes,
a ring through the same centres holds none; i.i.d. draws pass the R-hat check,
chains stuck at different places fail it; exact mode masses pass, a missed
mode fails. One test drives the EBM chapter with a planted problem and checks
that the page gets the warning and the numbers the modes held and the R-hats.
"""

from __future__ import annotations

import math

import pytest
import torch

from diffusion_course.data import toy_density
from diffusion_course.demo import ebm as ebm_chapter
from diffusion_course.demo.ebm import missed_modes, short_run_problems
from diffusion_course.demo.optimization import mixture_problems
from diffusion_course.metrics import density_grid, grid_mode_mass

BOX = (-4.0, 4.0, -4.0, 4.0)
TRUTH = toy_density("eight_gaussians")


def _true_grid(res: int = 100) -> torch.Tensor:
    return density_grid(lambda x: TRUTH.log_prob(x).double(), BOX, res)


def _ring_grid(res: int = 100) -> torch.Tensor:
    """A ring through the 8 centres with the modes' width: the EBM's usual failure."""
    return density_grid(lambda x: -((x.norm(dim=-1) - TRUTH.radius) ** 2) / (2 * TRUTH.std ** 2),
                        BOX, res)


def test_grid_mode_mass_matches_the_closed_form():
    # mass of an isotropic Gaussian within 2 sd of its centre: 1 - e^-2, a 1/8 share each
    mass = grid_mode_mass(_true_grid(180), TRUTH.centers(dtype=torch.float64), 2 * TRUTH.std, BOX)
    assert mass.shape == (8,)
    assert torch.allclose(mass, torch.full((8,), (1 - math.exp(-2.0)) / 8, dtype=torch.float64),
                          atol=2e-3)  # midpoint rule on 180^2 cells


def test_grid_mode_mass_names_bad_input():
    with pytest.raises(ValueError, match="centres"):
        grid_mode_mass(_true_grid(), torch.zeros(3), 0.5, BOX)
    with pytest.raises(ValueError, match="radius"):
        grid_mode_mass(_true_grid(), torch.zeros(1, 2), 0.0, BOX)
    with pytest.raises(ValueError, match="p must"):
        grid_mode_mass(torch.ones(4, 5), torch.zeros(1, 2), 0.5, BOX)


def test_true_density_holds_every_mode_and_a_ring_none():
    assert missed_modes(_true_grid(), BOX)[0] == 0
    missed, disk = missed_modes(_ring_grid(), BOX)
    assert missed == 8 and disk < 0.6  # 0.54, against 1 - e^-2 = 0.86 for the truth
    # one mode removed from the truth: exactly that one is missed
    c = TRUTH.centers(dtype=torch.float64)

    def seven(x):
        comp = -0.5 * ((x.unsqueeze(-2) - c[1:]) ** 2).sum(-1) / TRUTH.std ** 2
        return torch.logsumexp(comp, -1)

    assert missed_modes(density_grid(seven, BOX, 100), BOX)[0] == 1


def test_ebm_problems_name_missed_modes_and_unmixed_chains():
    assert short_run_problems(_true_grid(), BOX, {"ULA": 1.001, "MALA": 1.004}) == []
    problems = short_run_problems(_ring_grid(), BOX, {"ULA": 1.3, "MALA": float("nan")})
    assert len(problems) == 3
    assert "holds 0 of 8 modes" in problems[0]
    assert "ULA" in problems[1] and "1.30" in problems[1]
    assert "MALA" in problems[2]  # NaN R-hat is not a pass


def _iid_draws(n=1000, chains=8, seed=0):
    """Exact draws of a two-mode posterior stand-in: mode A (theta_2 > 0) with mass 1/2."""
    g = torch.Generator().manual_seed(seed)
    return torch.randn(n, chains, 2, generator=g, dtype=torch.float64)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sgld_well_mixed_exact_draws_pass(seed):
    assert mixture_problems(_iid_draws(seed=seed), 0.5) == []


def test_sgld_stuck_chains_and_a_missed_mode_are_flagged():
    d = _iid_draws()
    stuck = d * 0.1 + torch.arange(8, dtype=torch.float64)[None, :, None]  # each chain at its own place
    problems = mixture_problems(stuck, 0.5)
    assert any("unmixed" in p for p in problems)
    one_mode = d.clone()
    one_mode[..., 1] = one_mode[..., 1].abs() + 0.1  # every draw in mode A
    assert any("a mode missed" in p for p in mixture_problems(one_mode, 0.5))
    # mode-A mass 0.5 where the truth says 0.8: 0.3 away, 3 standard errors of 8 chains is 0.42,
    # so with 8 chains this is noise; with 400 chains (3 se = 0.06) it is flagged
    wide = _iid_draws(n=200, chains=400)
    assert any("mode-A mass" in p for p in mixture_problems(wide, 0.8))
    assert not any("mode-A mass" in p for p in mixture_problems(d, 0.8))


def test_the_ebm_chapter_warns_on_the_page(tmp_path, monkeypatch):
    from diffusion_course.demo.chapters import CHAPTERS
    from diffusion_course.demo.report import run_chapter

    planted = "the learned density holds 3 of 8 modes (planted)"
    monkeypatch.setattr(ebm_chapter, "short_run_problems", lambda *a: [planted])
    chapter = next(c for c in CHAPTERS if c.name == "ebm")
    res = run_chapter(chapter, tmp_path, budget="tiny")
    assert any(planted in w and w.startswith("Not converged") for w in res.warnings)
    assert any(m.name.startswith("modes of the 8") for m in res.numbers)
    assert any("R-hat" in m.name for m in res.numbers)
