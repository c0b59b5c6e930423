"""Score-SDE samplers driven by the exact score of a Gaussian mixture: no training, exact answers.

With the exact score the only errors left are the sampler's. The noise floor of
the sliced Wasserstein distance is measured as in the diffusion tests: SW2
between independent exact sample sets on the same projections; a sampler at its
noise floor lies within mean + 4 sd of those draws.
"""

import math

import pytest
import torch

from diffusion_course.metrics import sliced_wasserstein2
from diffusion_course.models.diffusion import (ExactMixtureModel, anisotropic_mixture,
                                               ddim_sample, ddpm_sample, ring_mixture)
from diffusion_course.models.score import (SubVPSDE, VESDE, VPSDE, ancestral_sample,
                                           annealed_langevin_sample, pc_sample, pf_ode_sample,
                                           reverse_diffusion_sample, reverse_sde_sample,
                                           sigma_max_from_data, ve_prior_kl, ve_sigma_max)

RING = ring_mixture()
N = 1500


def _x0(sde, n, seed=0, dtype=torch.float64):
    return sde.prior_sample((n, 2), torch.Generator().manual_seed(seed), dtype=dtype)


def _floor(ref, n, seeds=10):
    proj = lambda a: sliced_wasserstein2(a, ref, 128, torch.Generator().manual_seed(99))
    draws = torch.tensor([proj(RING.sample(n, torch.Generator().manual_seed(1000 + k)))
                          for k in range(seeds)])
    return proj, float(draws.mean() + 4 * draws.std())


REF = RING.sample(N, torch.Generator().manual_seed(7))
PROJ, FLOOR = _floor(REF, N)


# ---------------------------------------------------------------------------
# Unification with DDPM and DDIM


@pytest.mark.parametrize("nfe", [1000, 37, 1])
def test_vp_ancestral_predictor_is_ddpm_with_beta_variance(nfe):
    sde = VPSDE()
    sched = sde.ddpm_schedule()
    ddpm_score = ExactMixtureModel(RING, sched, prediction="score")
    # The same model in SDE time: table step k sits at t = (k + 1) / N.
    model = lambda x, t: ddpm_score(x, torch.round(t.double() * sde.N).long() - 1)
    x_T = torch.randn(50, 2, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    a = ancestral_sample(model, sde, x_T, nfe, prediction="score",
                         generator=torch.Generator().manual_seed(3))
    b = ddpm_sample(ExactMixtureModel(RING, sched), sched, x_T, nfe, variance="beta",
                    generator=torch.Generator().manual_seed(3))
    # Same noise, same scores, two algebraic forms of one step: float64 round-off only.
    torch.testing.assert_close(a, b, rtol=1e-11, atol=1e-11)


@pytest.mark.parametrize("nfe", [1, 2, 10, 50])
def test_pf_ode_euler_in_ddim_coordinates_is_ddim(nfe):
    sde = VPSDE()
    model = ExactMixtureModel(RING, sde)
    x_T = torch.randn(300, 2, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    a = ddim_sample(model, sde, x_T, nfe, eta=0.0, spacing="trailing")
    # DDIM's trailing grid is 1, 1 - 1/n, ..., 1/n: linspace(1, t_min = 1/n, n).
    b = pf_ode_sample(model, sde, x_T, nfe, method="euler", coordinates="ddim",
                      t_min=1 / nfe if nfe > 1 else 0.5)
    torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)


# ---------------------------------------------------------------------------
# At the noise floor at high NFE


CASES = {"reverse_sde": (reverse_sde_sample, 300, {}), "pc": (pc_sample, 300, {"snr": 0.16}),
         "pf_heun": (pf_ode_sample, 101, {"method": "heun"}),
         "pf_rk45": (pf_ode_sample, None, {"method": "rk45"})}
SDE_CASES = {"vp": VPSDE(), "ve": VESDE(0.01, 8.1)}
# Four pairs run by default; the other four with -m slow.
FAST = {("vp", "pf_rk45"), ("ve", "pc"), ("vp", "reverse_sde"), ("ve", "pf_heun")}


@pytest.mark.parametrize("sde,sampler,nfe,kw", [
    pytest.param(SDE_CASES[s], *CASES[c], id=f"{s}-{c}",
                 marks=() if (s, c) in FAST else pytest.mark.slow)
    for s in SDE_CASES for c in CASES])
def test_samplers_reach_the_noise_floor(sde, sampler, nfe, kw):
    model = ExactMixtureModel(RING, sde)
    extra = {} if sampler is pf_ode_sample else {"generator": torch.Generator().manual_seed(5)}
    x = sampler(model, sde, _x0(sde, N, seed=2), nfe, **kw, **extra)
    assert PROJ(x) < FLOOR, (PROJ(x), FLOOR)
    # Mode weights within 4 binomial standard errors of 1/8.
    counts = torch.bincount(RING.assign(x), minlength=8).double() / N
    assert torch.all((counts - 1 / 8).abs() < 4 * math.sqrt(7 / 64 / N)), counts


def test_sliced_w2_falls_with_nfe():
    # Common random numbers (one x_T, one generator seed) at each NFE. The VE PF-ODE's
    # Euler error falls by many floor sds (~0.015 at N = 1500) from 3 to 10 to 30
    # evaluations; the SDE samplers' error falls from 3 to 10 by far more than the
    # floor and reaches the floor by 300 (between 10 and 300 the bias is below the
    # floor's resolution at this N, so no finer ordering is asserted there).
    sde = VESDE(0.01, 8.1)
    model = ExactMixtureModel(RING, sde)
    errs = [PROJ(pf_ode_sample(model, sde, _x0(sde, N, seed=3), nfe, method="euler"))
            for nfe in (3, 10, 30)]
    assert errs[0] > errs[1] + 0.1 > errs[2] + 0.2, errs
    for sde in (VPSDE(), VESDE(0.01, 8.1)):
        model = ExactMixtureModel(RING, sde)
        for sampler in (reverse_sde_sample, reverse_diffusion_sample):
            errs = [PROJ(sampler(model, sde, _x0(sde, N, seed=3), nfe,
                                 generator=torch.Generator().manual_seed(4))) for nfe in (3, 10, 300)]
            assert errs[0] > errs[1] + 0.3 and errs[2] < FLOOR, (sampler.__name__, errs)


# ---------------------------------------------------------------------------
# NFE is exact and reported; NFE = 1 is the x0 prediction


SAMPLERS = [reverse_sde_sample, reverse_diffusion_sample, ancestral_sample]


@pytest.mark.parametrize("sampler", SAMPLERS + [pc_sample, pf_ode_sample],
                         ids=lambda f: f.__name__)
@pytest.mark.parametrize("nfe", [1, 2, 6])
def test_nfe_is_exact_and_reported(sampler, nfe):
    sde = VESDE(0.01, 8.1)
    model = ExactMixtureModel(RING, sde)
    steps = []
    kw = {"corrector_steps": 1} if sampler is pc_sample else {}
    if sampler is pc_sample and nfe == 1:
        with pytest.raises(ValueError, match="nfe"):
            sampler(model, sde, _x0(sde, 20), nfe, **kw)
        return
    x = sampler(model, sde, _x0(sde, 20), nfe, callback=steps.append, **kw)
    assert model.calls == nfe and steps[-1]["nfe"] == nfe
    assert torch.all(torch.isfinite(x))
    if nfe == 1:
        x0 = ExactMixtureModel(RING, sde, prediction="x0")(_x0(sde, 20),
                                                           torch.ones(20, dtype=torch.float64))
        torch.testing.assert_close(x, x0)


def test_rk45_reports_its_evaluations_and_obeys_its_budget():
    sde = VPSDE()
    model = ExactMixtureModel(RING, sde)
    steps = []
    pf_ode_sample(model, sde, _x0(sde, 50), method="rk45", callback=steps.append)
    assert steps[-1]["nfe"] == model.calls > 8
    with pytest.raises(ValueError, match="max_nfe"):
        pf_ode_sample(model, sde, _x0(sde, 50), 20, method="rk45", rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("call,match", [
    (lambda m, s, x: pc_sample(m, s, x, 10, snr=-0.1), "snr"),
    (lambda m, s, x: pc_sample(m, s, x, 10, corrector_steps=2), "nfe"),
    (lambda m, s, x: pc_sample(m, s, x, 10, predictor="heun"), "predictor"),
    (lambda m, s, x: reverse_sde_sample(m, s, x, 0), "nfe"),
    (lambda m, s, x: pf_ode_sample(m, s, x, 0, method="euler"), "nfe"),
    (lambda m, s, x: pf_ode_sample(m, s, x, 5, method="rk4"), "method"),
    (lambda m, s, x: reverse_sde_sample(m, s, x, 5, prediction="noise"), "prediction"),
    (lambda m, s, x: ancestral_sample(m, SubVPSDE(), x, 5), "sde"),
])
def test_bad_sampler_arguments_name_themselves(call, match):
    sde = VESDE(0.01, 8.1)
    with pytest.raises(ValueError, match=match):
        call(ExactMixtureModel(RING, sde), sde, _x0(sde, 10))


@pytest.mark.parametrize("prediction", ["x0", "v", "score"])
def test_every_parameterisation_gives_the_same_sampler(prediction):
    sde = VPSDE()
    x_T = _x0(sde, 30, seed=6)
    a = pf_ode_sample(ExactMixtureModel(RING, sde), sde, x_T, 9, method="heun")
    b = pf_ode_sample(ExactMixtureModel(RING, sde, prediction), sde, x_T, 9, method="heun",
                      prediction=prediction)
    torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-9)


# ---------------------------------------------------------------------------
# NCSN: annealed Langevin with the core's kernel


def test_annealed_langevin_reaches_the_noise_floor():
    sigma_max = sigma_max_from_data(RING.sample(5000, torch.Generator().manual_seed(0)))
    sde = VESDE(0.01, sigma_max)
    model = ExactMixtureModel(RING, sde)
    steps = []
    x = annealed_langevin_sample(model, sde, _x0(sde, N, seed=8), 30 * 5 + 1, steps_per_level=5,
                                 eps=2e-4, generator=torch.Generator().manual_seed(9),
                                 callback=steps.append)
    assert steps[-1]["nfe"] == model.calls == 151 and steps[-1]["divergences"] == 0
    # The levels are geometric from sigma_max to sigma_min, 5 steps each.
    sig = torch.tensor([s["sigma"] for s in steps[:-1]], dtype=torch.float64).reshape(30, 5)
    assert torch.all(sig == sig[:, :1]) and math.isclose(sig[0, 0], sigma_max)
    assert math.isclose(sig[-1, 0], 0.01, rel_tol=1e-9)
    ratios = sig[1:, 0] / sig[:-1, 0]
    torch.testing.assert_close(ratios, ratios[:1].expand_as(ratios), rtol=1e-9, atol=0)
    assert PROJ(x) < FLOOR, (PROJ(x), FLOOR)
    counts = torch.bincount(RING.assign(x), minlength=8).double() / N
    assert torch.all((counts - 1 / 8).abs() < 4 * math.sqrt(7 / 64 / N)), counts


def test_annealed_langevin_without_annealing_misses_the_mode_weights():
    # The planted failure: Langevin at sigma_min alone (one level), started from the
    # broad prior, cannot cross between modes in 150 steps; the SW2 test above must
    # be able to fail.
    sde = VESDE(0.01, 8.1)
    model = ExactMixtureModel(RING, sde)
    x = annealed_langevin_sample(model, sde, torch.rand(N, 2, dtype=torch.float64,
                                                        generator=torch.Generator().manual_seed(1)),
                                 151, steps_per_level=150, eps=2e-4,
                                 generator=torch.Generator().manual_seed(9))
    assert PROJ(x) > FLOOR


def test_snr_step_keeps_the_drift_to_noise_ratio():
    # Song et al. Alg. 5: ||h s|| / ||sqrt(2h) z|| = snr sqrt(alpha), whatever the score's scale.
    from diffusion_course.samplers.rules import snr_step_size

    g = torch.Generator().manual_seed(0)
    z = torch.randn(1, 5, generator=g, dtype=torch.float64)
    for scale in (1e-3, 1.0, 1e4):
        s = scale * torch.randn(1, 5, generator=g, dtype=torch.float64)
        h = snr_step_size(s, z, 0.16, 0.9)
        ratio = (h * s).norm() / ((2 * h) ** 0.5 * z).norm()
        assert math.isclose(float(ratio), 0.16 * math.sqrt(0.9), rel_tol=1e-12)
    assert float(snr_step_size(torch.zeros(3, 2), torch.ones(3, 2), 0.16)) == 0.0
    with pytest.raises(ValueError, match="snr"):
        snr_step_size(s, z, -0.1)


# ---------------------------------------------------------------------------
# The VE prior on data far from the origin (the 16-D anisotropic mixture)


ANISO = anisotropic_mixture()
N16 = 2000
REF16 = ANISO.sample(N16, torch.Generator().manual_seed(7))
PROJ16 = lambda a: sliced_wasserstein2(a, REF16, 128, torch.Generator().manual_seed(99))
FLOOR16 = torch.tensor([PROJ16(ANISO.sample(N16, torch.Generator().manual_seed(1000 + k)))
                        for k in range(10)])


def _mean_chi2(x):
    # n (xbar - m)^T C^-1 (xbar - m) ~ chi^2_16 for exact draws: mean 16, sd 5.7.
    d = x.mean(0) - ANISO.mean
    return float(N16 * d @ torch.linalg.solve(ANISO.cov, d))


@pytest.mark.parametrize("sigma_rule,at_floor", [(ve_sigma_max, True), (sigma_max_from_data, False)],
                         ids=["prior-kl", "pairwise-only"])
def test_ve_pf_ode_reaches_the_floor_in_16d_when_the_prior_fits(sigma_rule, at_floor):
    # The mixture's mean lies |m| = 7 from the origin. With sigma_max = the largest
    # pairwise distance (24.6) the prior N(0, sigma_max^2 I) misses p_1 by 0.046 nats,
    # which the deterministic flow carries to the samples: their mean is off by ~1 and
    # SW2 sits far above the floor whatever the NFE. ve_sigma_max (KL <= 1e-4) fixes it.
    sde = VESDE(0.01, sigma_rule(ANISO.sample(5000, torch.Generator().manual_seed(1))))
    x_T = sde.prior_sample((N16, 16), torch.Generator().manual_seed(2), dtype=torch.float64)
    x = pf_ode_sample(ExactMixtureModel(ANISO, sde), sde, x_T, 60, method="euler",
                      coordinates="ddim")
    err, chi2 = PROJ16(x), _mean_chi2(x)
    limit = float(FLOOR16.mean() + 4 * FLOOR16.std())
    if at_floor:
        assert err < limit and chi2 < 16 + 5 * 5.7, (err, limit, chi2)
    else:
        assert err > limit and chi2 > 16 + 5 * 5.7, (err, limit, chi2)


def test_ve_prior_kl_is_the_gaussian_closed_form_and_sets_sigma_max():
    # Gaussian data N(m, diag(l)): p_1 = N(m, diag(l) + s^2 I), so the KL to N(0, s^2 I)
    # is exactly the formula; n = 200000 draws give it to ~1 %.
    g = torch.Generator().manual_seed(0)
    m, l = torch.tensor([3.0, -4.0, 0.0]), torch.tensor([4.0, 1.0, 0.25])
    x = (m + l.sqrt() * torch.randn(200000, 3, generator=g, dtype=torch.float64))
    s = 10.0
    exact = 0.5 * (25 / s ** 2 + float((l / s ** 2 - torch.log1p(l / s ** 2)).sum()))
    assert math.isclose(ve_prior_kl(x, s), exact, rel_tol=0.01)
    sigma = ve_sigma_max(x[:4000], kl=1e-3)
    assert math.isclose(ve_prior_kl(x[:4000], sigma), 1e-3, rel_tol=1e-4)
    # Centred data: the pairwise distance already fits, and is returned unchanged.
    c = x[:4000] - x[:4000].mean(0)
    assert ve_sigma_max(c, kl=1e-2) == sigma_max_from_data(c)
    with pytest.raises(ValueError, match="kl"):
        ve_sigma_max(x, kl=0)
