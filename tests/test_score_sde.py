"""Score SDEs as data: their closed forms agree with each other and with the core's integrator."""

import math

import pytest
import torch

from diffusion_course.models.diffusion import linear_schedule
from diffusion_course.models.score import SubVPSDE, VESDE, VPSDE, make_sde
from diffusion_course.samplers.integrators import euler_maruyama

SDES = [VPSDE(), SubVPSDE(), VESDE(0.01, 50.0)]


@pytest.mark.parametrize("sde", SDES, ids=lambda s: s.name)
def test_variance_and_mean_obey_the_moment_equations(sde):
    # For dx = c(t) x dt + g dW: d log alpha / dt = c and d sigma^2/dt = 2 c sigma^2 + g^2
    # (the VE kernel keeps its sigma_min^2 at t = 0, which the second equation allows).
    t = torch.linspace(0.05, 0.95, 7, dtype=torch.float64, requires_grad=True)
    log_alpha = sde.log_alpha(t)
    # VE: alpha = 1, a constant with no graph.
    dla = (torch.autograd.grad(log_alpha.sum(), t)[0] if log_alpha.requires_grad
           else torch.zeros_like(log_alpha))
    (ds2,) = torch.autograd.grad(sde.sigma2(t).sum(), t)
    with torch.no_grad():
        torch.testing.assert_close(dla, sde.drift_coef(t), rtol=1e-10, atol=1e-12)
        torch.testing.assert_close(ds2, 2 * sde.drift_coef(t) * sde.sigma2(t) + sde.g2(t),
                                   rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("sde", SDES, ids=lambda s: s.name)
def test_forward_sde_through_the_core_matches_the_marginal(sde):
    # Euler–Maruyama of the forward SDE (the core's integrator) from a fixed x0 must give
    # the kernel's mean alpha x0 and variance sigma^2 - alpha^2 sigma(0)^2 (= sigma^2 but
    # for VE's sigma_min). 4000 chains: tolerances 4 standard errors of a mean
    # (sd / sqrt n) and of a variance (var sqrt(2 / n)), plus the O(dt) bias at 400 steps.
    n, t_end = 4000, 0.6
    x0 = torch.full((n, 2), 1.5, dtype=torch.float64)
    times = torch.linspace(0.0, t_end, 401, dtype=torch.float64)
    g = torch.Generator().manual_seed(0)
    x = euler_maruyama(x0, lambda x, t: sde.drift(x, torch.tensor(t)),
                       lambda x, t: float(sde.diffusion(torch.tensor(t))), times, generator=g,
                       keep_path=False)
    te = torch.tensor(t_end, dtype=torch.float64)
    mean = float(sde.alpha(te)) * 1.5
    var = float(sde.sigma2(te) - sde.alpha(te) ** 2 * sde.sigma2(torch.tensor(0.0)))
    sd = math.sqrt(var)
    assert abs(float(x.mean()) - mean) < 4 * sd / math.sqrt(2 * n) + 0.01 * sd
    assert abs(float(x.var()) / var - 1) < 4 * math.sqrt(2 / (2 * n)) + 0.02


def test_vp_discretisation_is_ddpm_linear_schedule():
    torch.testing.assert_close(VPSDE().ddpm_schedule().betas, linear_schedule().betas,
                               rtol=1e-12, atol=0)
    # N steps of the table approximate the continuous marginal (Song et al. App. B).
    sde = VPSDE()
    t = torch.tensor([0.25, 0.5, 1.0], dtype=torch.float64)
    table = sde.ddpm_schedule().log_alpha_bar((t * sde.N).long() - 1)
    torch.testing.assert_close(table, sde.log_alpha_bar(t), rtol=2e-2, atol=1e-3)


@pytest.mark.parametrize("sde", SDES, ids=lambda s: s.name)
def test_prior_log_prob_is_the_gaussian(sde):
    x = sde.prior_sample((50, 3), torch.Generator().manual_seed(1), dtype=torch.float64)
    ref = torch.distributions.Normal(0.0, sde.prior_std()).log_prob(x).sum(1)
    torch.testing.assert_close(sde.prior_log_prob(x), ref)
    # The prior is p_1 to within the data's scale: sigma(1) is the prior's std (VE),
    # or alpha(1) is tiny (VP family).
    one = torch.tensor(1.0, dtype=torch.float64)
    assert abs(float(sde.sigma(one)) / sde.prior_std() - 1) < 1e-3
    assert float(sde.alpha(one)) < 1e-2 or sde.name == "ve"


@pytest.mark.parametrize("make,match", [
    (lambda: VESDE(sigma_min=1.0, sigma_max=0.5), "sigma_min"),
    (lambda: VESDE(sigma_min=0.5, sigma_max=0.5), "sigma_min"),
    (lambda: VESDE(sigma_min=0.0, sigma_max=5.0), "sigma_min"),
    (lambda: VPSDE(beta_min=1.0, beta_max=0.5), "beta_max"),
    (lambda: VPSDE(beta_min=-0.1), "beta_min"),
    (lambda: VPSDE(t_min=0.0), "t_min"),
    (lambda: make_sde("cosine"), "sde"),
])
def test_bad_arguments_name_themselves(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_times_outside_the_unit_interval_are_refused():
    with pytest.raises(ValueError, match="t"):
        VPSDE().sigma(torch.tensor([1.5]))
