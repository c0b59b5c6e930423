"""Integrators against closed forms: harmonic oscillator, OU process, Brownian motion."""

import math

import torch

from diffusion_course.samplers import (
    ULA,
    brownian_motion,
    euler_maruyama,
    hmc_proposal,
    leapfrog,
    sample,
)
from diffusion_course.samplers.base import standard_normal
from diffusion_course.samplers.targets import Gaussian, log_prob_and_score

OSC = Gaussian(torch.zeros(2), torch.diag(torch.tensor([1.0, 4.0])))  # frequencies 1 and 1/2


def _grad_fn(x):
    return log_prob_and_score(OSC, x)


def _exact_oscillator(x0, p0, t):
    """x'' = -x / var: the exact flow, per coordinate with omega = 1/sd (unit mass)."""
    w = 1.0 / OSC.cov.diagonal().sqrt()
    x = x0 * torch.cos(w * t) + p0 / w * torch.sin(w * t)
    p = -x0 * w * torch.sin(w * t) + p0 * torch.cos(w * t)
    return x, p


def _start():
    return (torch.tensor([[1.0, -0.5], [0.3, 2.0]], dtype=torch.float64),
            torch.tensor([[0.2, 0.7], [-1.0, 0.1]], dtype=torch.float64))


def test_leapfrog_is_second_order_on_the_harmonic_oscillator():
    x0, p0 = _start()
    T = 1.0
    errors = []
    for n in (10, 20, 40):
        x, p, _, _ = leapfrog(x0, p0, _grad_fn, T / n, n)
        ex, ep = _exact_oscillator(x0, p0, T)
        errors.append(torch.cat([x - ex, p - ep], -1).norm().item())
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    # Global error C h^2 + O(h^4): the ratio for halving h is 4 up to a few percent.
    assert all(abs(r - 4.0) < 0.15 for r in ratios), ratios


def test_leapfrog_is_reversible():
    x0, p0 = _start()
    x1, p1, _, _ = leapfrog(x0, p0, _grad_fn, 0.3, 17)
    x2, p2, _, _ = leapfrog(x1, -p1, _grad_fn, 0.3, 17)
    assert torch.allclose(x2, x0, atol=1e-12) and torch.allclose(-p2, p0, atol=1e-12)


def test_hmc_proposal_is_an_involution_and_volume_preserving():
    x0, p0 = _start()
    xb, pb = hmc_proposal(*hmc_proposal(x0, p0, _grad_fn, 0.25, 9), _grad_fn, 0.25, 9)
    assert torch.allclose(xb, x0, atol=1e-12) and torch.allclose(pb, p0, atol=1e-12)

    def flat_map(z):
        x, p = hmc_proposal(z[:2].unsqueeze(0), z[2:].unsqueeze(0), _grad_fn, 0.25, 9)
        return torch.cat([x[0], p[0]])

    jac = torch.autograd.functional.jacobian(flat_map, torch.cat([x0[0], p0[0]]))
    assert abs(abs(torch.linalg.det(jac).item()) - 1.0) < 1e-10  # symplectic: |det J| = 1


def test_leapfrog_energy_error_is_bounded():
    x0, p0 = _start()
    h0 = -OSC.log_prob(x0) + 0.5 * (p0 ** 2).sum(-1)
    x, p, lp, _ = leapfrog(x0, p0, _grad_fn, 0.1, 1000)  # 100 time units
    h1 = -lp + 0.5 * (p ** 2).sum(-1)
    assert (h1 - h0).abs().max() < 0.01  # symplectic: O(h^2) oscillation, no drift


def test_euler_maruyama_matches_the_ornstein_uhlenbeck_law():
    theta, sigma, x0v, T, n = 1.5, 0.8, 2.0, 1.0, 50
    chains = 20000
    x0 = torch.full((chains, 1), x0v, dtype=torch.float64)
    times = torch.linspace(0, T, n + 1, dtype=torch.float64)
    g = torch.Generator().manual_seed(4)
    xT = euler_maruyama(x0, lambda x, t: -theta * x, sigma, times, generator=g, keep_path=False)
    dt = T / n
    # The discrete recursion is exact for EM: m_k = (1 - theta dt)^k x0,
    # v_{k+1} = (1 - theta dt)^2 v_k + sigma^2 dt.
    a = 1 - theta * dt
    m_em = a ** n * x0v
    v_em = sigma ** 2 * dt * (1 - a ** (2 * n)) / (1 - a ** 2)
    m_exact = x0v * math.exp(-theta * T)
    v_exact = sigma ** 2 / (2 * theta) * (1 - math.exp(-2 * theta * T))
    mean, var = xT.mean().item(), xT.var().item()
    se_m, se_v = math.sqrt(v_em / chains), v_em * math.sqrt(2 / (chains - 1))
    assert abs(mean - m_em) < 4 * se_m and abs(var - v_em) < 4 * se_v  # 4 standard errors
    # ...and EM's O(dt) bias against the SDE's exact law is small at this dt.
    assert abs(m_em - m_exact) < 0.03 and abs(v_em - v_exact) < 0.02


def test_brownian_motion_increments():
    g = torch.Generator().manual_seed(5)
    times = torch.tensor([0.0, 0.5, 2.0], dtype=torch.float64)
    path = brownian_motion(torch.zeros(40000, 2, dtype=torch.float64), times, generator=g, scale=2.0)
    assert path.shape == (3, 40000, 2)
    inc1, inc2 = path[1] - path[0], path[2] - path[1]
    # Var = scale^2 dt, independent increments; tolerances 4 standard errors.
    for inc, dt in ((inc1, 0.5), (inc2, 1.5)):
        v = 4.0 * dt
        assert abs(inc.var().item() - v) < 4 * v * math.sqrt(2 / 80000)
    corr = torch.corrcoef(torch.stack([inc1.flatten(), inc2.flatten()]))[0, 1]
    assert abs(corr) < 4 / math.sqrt(80000)


def test_ula_is_euler_maruyama_on_the_langevin_sde():
    """The ULA chain and EM on dx = score dt + sqrt(2) dW coincide for the same noise."""
    target = Gaussian(torch.zeros(2), torch.eye(2))
    h, steps = 0.05, 30
    x0 = torch.randn(8, 2, generator=torch.Generator().manual_seed(6), dtype=torch.float64)
    g = torch.Generator().manual_seed(7)
    noise = torch.stack([standard_normal(x0, g) for _ in range(steps)])  # the kernels' stream
    times = torch.arange(steps + 1, dtype=torch.float64) * h
    em = euler_maruyama(x0, lambda x, t: target.grad_log_prob(x), math.sqrt(2), times, noise=noise)
    res = sample(ULA(h), target, x0, steps, adapt=None, generator=torch.Generator().manual_seed(7))
    assert torch.allclose(em[1:], res.samples, atol=1e-12)


def test_metric_momentum_has_covariance_m_and_its_kinetic_energy():
    from diffusion_course.samplers import Metric
    inv_mass = torch.tensor([[2.0, 0.5], [0.5, 1.0]], dtype=torch.float64)
    n = 200000
    for metric, mass in ((Metric(inv_mass), torch.linalg.inv(inv_mass)),
                         (Metric(torch.tensor([2.0, 0.5], dtype=torch.float64)),
                          torch.diag(torch.tensor([0.5, 2.0], dtype=torch.float64))),
                         (Metric(None), torch.eye(2, dtype=torch.float64))):
        p, k = metric.sample_momentum(torch.zeros(n, 2, dtype=torch.float64),
                                      torch.Generator().manual_seed(8))
        assert torch.allclose(k, metric.kinetic(p), atol=1e-12)  # K(p) from z is exact
        # Entries of a sample covariance have sd <= sqrt(2/n) * max variance; 5 of those.
        tol = 5 * (2 / n) ** 0.5 * mass.diagonal().max()
        assert (torch.cov(p.T) - mass).abs().max() < tol


def test_metric_drift_is_the_same_leapfrog():
    """The fused drift of each metric gives the same trajectory as velocity()."""
    from diffusion_course.samplers import Metric
    x0, p0 = _start()
    inv = torch.tensor([[2.0, 0.5], [0.5, 1.0]], dtype=torch.float64)
    for metric in (Metric(None), Metric(inv.diagonal()), Metric(inv)):
        for h in (0.1, torch.tensor([[0.1], [0.05]], dtype=torch.float64)):
            plain = leapfrog(x0, p0, _grad_fn, h, 7, metric.velocity)
            fused = leapfrog(x0, p0, _grad_fn, h, 7, metric.velocity, drift=metric.drift(h, x0))
            for a, b in zip(plain, fused):
                assert torch.allclose(a, b, rtol=1e-12, atol=1e-13)
