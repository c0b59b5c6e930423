"""The PF-ODE likelihood against exact mixture log-densities, and bits/dim against a closed form."""

import math

import pytest
import torch

from diffusion_course.models.diffusion import GaussianMixture, anisotropic_mixture, ring_mixture
from diffusion_course.models.score import VESDE, VPSDE, bits_per_dim, ode_log_likelihood


def _score(mix, sde):
    """The exact score of the noised mixture, differentiable in x (for the divergence)."""
    return lambda x, t: mix.noised_score(x, sde.alpha(t.double()), sde.sigma(t.double()))


def _exact(mix, sde, x, t_min=1e-5):
    t = torch.tensor(t_min, dtype=torch.float64)
    return mix.noised_log_prob(x, sde.alpha(t), sde.sigma(t))


@pytest.mark.parametrize("sde", [VPSDE(), VESDE(0.01, 50.0)], ids=["vp", "ve"])
def test_exact_divergence_recovers_the_2d_log_density(sde):
    mix = ring_mixture()
    x = mix.sample(200, torch.Generator().manual_seed(0))
    res = ode_log_likelihood(_score(mix, sde), sde, x, prediction="score")
    diff = res["log_prob"] - _exact(mix, sde, x)
    # The ODE solve (dopri5 at 1e-5) and the prior mismatch (p_1 is not exactly N(0, I)
    # or N(0, 50^2 I)) are both far below the 0.01 nats on average.
    assert float(diff.abs().mean()) < 0.01, diff.abs().mean()
    # And the data log-density itself (t_min = 1e-5 smooths it by sigma ~ 1e-2 at most).
    assert float((res["log_prob"] - mix.log_prob(x)).abs().mean()) < 0.01
    assert res["nfe"] > 0


def test_hutchinson_with_one_probe_is_unbiased_in_16d():
    mix = anisotropic_mixture()
    sde = VPSDE()
    x = mix.sample(300, torch.Generator().manual_seed(1))
    exact = _exact(mix, sde, x)
    for probe in ("rademacher", "gaussian"):
        res = ode_log_likelihood(_score(mix, sde), sde, x, prediction="score",
                                 divergence_method=probe, probes=1,
                                 generator=torch.Generator().manual_seed(2))
        diff = res["log_prob"] - exact
        se = float(diff.std()) / math.sqrt(len(diff))
        # Unbiased estimator: the mean difference within 3 standard errors of zero.
        assert abs(float(diff.mean())) < 3 * se, (probe, float(diff.mean()), se)
        assert torch.all(torch.isfinite(res["log_prob"]))


def test_more_probes_shrink_the_hutchinson_spread():
    mix = anisotropic_mixture()
    sde = VPSDE()
    x = mix.sample(60, torch.Generator().manual_seed(3))
    exact = _exact(mix, sde, x)
    sds = []
    for probes in (1, 8):
        res = ode_log_likelihood(_score(mix, sde), sde, x, prediction="score",
                                 divergence_method="rademacher", probes=probes,
                                 generator=torch.Generator().manual_seed(4))
        sds.append(float((res["log_prob"] - exact).std()))
    # The estimator's sd falls like 1/sqrt(probes): 2.8x at 8 probes; ask for 2x.
    assert sds[1] < sds[0] / 2, sds


def test_bits_per_dim_of_lattice_data_matches_the_dequantised_closed_form():
    # Gaussian data N(0, s^2 I) in D = 4, rounded to 17 levels on [-1, 1]. For u uniform
    # on a bin of width delta, E_u log N(x + u) = log N(x) - D delta^2 / (24 s^2), so the
    # expected bits/dim is known in closed form given the lattice points.
    D, s2, levels = 4, 0.09, 17
    delta = 2.0 / (levels - 1)
    mix = GaussianMixture(torch.ones(1), torch.zeros(1, D), torch.tensor([s2]))
    g = torch.Generator().manual_seed(5)
    x = (mix.sample(300, g).clamp(-1, 1) / delta).round() * delta
    sde = VPSDE()
    res = bits_per_dim(_score(mix, sde), sde, x, levels, prediction="score",
                       generator=torch.Generator().manual_seed(6))
    logp = mix.log_prob(x) - D * delta ** 2 / (24 * s2)
    expected = float((-(logp + D * math.log(delta)) / (D * math.log(2))).mean())
    assert abs(res["bpd"] - expected) < 3 * res["bpd_se"], (res["bpd"], expected, res["bpd_se"])
    assert res["bpd_se"] > 0 and res["seconds"] > 0


@pytest.mark.parametrize("kwargs,match", [({"divergence_method": "hutch"}, "divergence_method"),
                                          ({"divergence_method": "rademacher", "probes": 0}, "probes"),
                                          ({"t_min": 0.0}, "t_min"), ({"rtol": 0.0}, "rtol")])
def test_bad_likelihood_arguments_name_themselves(kwargs, match):
    mix, sde = ring_mixture(), VPSDE()
    with pytest.raises(ValueError, match=match):
        ode_log_likelihood(_score(mix, sde), sde, mix.sample(4), prediction="score", **kwargs)
