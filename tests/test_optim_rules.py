"""Exact update rules of SGLD, pSGLD and SGHMC, with the noise replayed from a twin generator.

The noise contract (one ``randn(p.shape)`` per parameter with a gradient, in
``param_groups`` order, from the optimizer's generator) lets every test write
the expected update by hand from the papers' equations and compare to
rounding error.
"""

import math

import torch

from diffusion_course.optim import SGHMC, SGLD, pSGLD

D = torch.float64


def _linear_grad_step(opt, params, slopes):
    """Loss sum(a * p) has gradient a (a fixed 'minibatch gradient')."""
    opt.zero_grad()
    sum((a * p).sum() for a, p in zip(slopes, params)).backward()
    opt.step()


def test_sgld_one_step_is_welling_teh_update():
    theta0 = torch.tensor([0.3, -1.2, 2.0], dtype=D)
    grad = torch.tensor([1.5, -0.5, 4.0], dtype=D)
    p = torch.nn.Parameter(theta0.clone())
    opt = SGLD([p], lr=0.04, generator=torch.Generator().manual_seed(7))
    _linear_grad_step(opt, [p], [grad])
    xi = torch.randn(3, generator=torch.Generator().manual_seed(7), dtype=D)
    # theta - (eta/2) grad + sqrt(eta) xi  (Welling & Teh 2011, Eq. 4)
    expected = theta0 - 0.02 * grad + math.sqrt(0.04) * xi
    torch.testing.assert_close(p.detach(), expected, rtol=1e-14, atol=1e-14)


def test_sgld_noise_order_and_temperature_over_two_params():
    a0, b0 = torch.zeros(2, 2, dtype=D), torch.ones(3, dtype=D)
    ga, gb = torch.full((2, 2), 2.0, dtype=D), torch.tensor([1.0, 2.0, 3.0], dtype=D)
    a, b = torch.nn.Parameter(a0.clone()), torch.nn.Parameter(b0.clone())
    opt = SGLD([{"params": [a]}, {"params": [b], "lr": 0.5}], lr=0.1, temperature=0.25,
               generator=torch.Generator().manual_seed(3))
    _linear_grad_step(opt, [a, b], [ga, gb])
    twin = torch.Generator().manual_seed(3)
    xa = torch.randn((2, 2), generator=twin, dtype=D)
    xb = torch.randn(3, generator=twin, dtype=D)
    torch.testing.assert_close(a.detach(), a0 - 0.05 * ga + math.sqrt(0.1 * 0.25) * xa)
    torch.testing.assert_close(b.detach(), b0 - 0.25 * gb + math.sqrt(0.5 * 0.25) * xb)


def test_psgld_two_steps_follow_li_et_al_algorithm_1():
    theta0 = torch.tensor([1.0, -2.0], dtype=D)
    p = torch.nn.Parameter(theta0.clone())
    eta, alpha, lam = 0.01, 0.9, 1e-3
    opt = pSGLD([p], lr=eta, alpha=alpha, eps=lam, generator=torch.Generator().manual_seed(1))
    twin = torch.Generator().manual_seed(1)
    theta, v = theta0.clone(), torch.zeros(2, dtype=D)
    for g in (torch.tensor([3.0, -0.1], dtype=D), torch.tensor([-1.0, 0.2], dtype=D)):
        _linear_grad_step(opt, [p], [g])
        v = alpha * v + (1 - alpha) * g * g
        G = 1.0 / (lam + v.sqrt())
        xi = torch.randn(2, generator=twin, dtype=D)
        theta = theta - 0.5 * eta * G * g + (eta * G).sqrt() * xi
        torch.testing.assert_close(p.detach(), theta)
        torch.testing.assert_close(opt.state[p]["square_avg"], v)


def test_sghmc_two_steps_follow_chen_et_al_eq_15():
    theta0 = torch.tensor([0.5, 0.0, -0.5], dtype=D)
    p = torch.nn.Parameter(theta0.clone())
    eta, alpha, T = 0.02, 0.3, 0.5
    opt = SGHMC([p], lr=eta, friction=alpha, temperature=T,
                generator=torch.Generator().manual_seed(5))
    twin = torch.Generator().manual_seed(5)
    theta, v = theta0.clone(), torch.zeros(3, dtype=D)
    for g in (torch.tensor([1.0, 2.0, -3.0], dtype=D), torch.tensor([0.5, -1.0, 0.0], dtype=D)):
        _linear_grad_step(opt, [p], [g])
        xi = torch.randn(3, generator=twin, dtype=D)
        v = v - eta * g - alpha * v + math.sqrt(2 * alpha * eta * T) * xi
        theta = theta + v
        torch.testing.assert_close(p.detach(), theta)
        torch.testing.assert_close(opt.state[p]["momentum_buffer"], v)


def _quadratic_run(opt, p, steps=25):
    A = torch.tensor([[2.0, 0.3], [0.3, 0.5]], dtype=D)
    out = []
    for _ in range(steps):
        opt.zero_grad()
        (0.5 * p @ A @ p + p.sum()).backward()
        opt.step()
        out.append(p.detach().clone())
    return torch.stack(out)


def test_sgld_at_zero_temperature_is_gradient_descent_with_half_the_step():
    x0 = torch.tensor([1.0, -1.0], dtype=D)
    p, q = torch.nn.Parameter(x0.clone()), torch.nn.Parameter(x0.clone())
    ours = _quadratic_run(SGLD([p], lr=0.2, temperature=0.0), p)
    sgd = _quadratic_run(torch.optim.SGD([q], lr=0.1), q)
    torch.testing.assert_close(ours, sgd, rtol=1e-13, atol=1e-13)


def test_sghmc_at_zero_temperature_is_sgd_with_momentum():
    x0 = torch.tensor([1.0, -1.0], dtype=D)
    p, q = torch.nn.Parameter(x0.clone()), torch.nn.Parameter(x0.clone())
    ours = _quadratic_run(SGHMC([p], lr=0.1, friction=0.2, temperature=0.0), p)
    sgd = _quadratic_run(torch.optim.SGD([q], lr=0.1, momentum=0.8), q)
    torch.testing.assert_close(ours, sgd, rtol=1e-12, atol=1e-12)


def test_sghmc_with_full_friction_is_sgld_with_twice_the_step():
    x0 = torch.tensor([1.0, -1.0], dtype=D)
    p, q = torch.nn.Parameter(x0.clone()), torch.nn.Parameter(x0.clone())
    ours = _quadratic_run(SGHMC([p], lr=0.05, friction=1.0,
                                generator=torch.Generator().manual_seed(2)), p)
    sgld = _quadratic_run(SGLD([q], lr=0.1, generator=torch.Generator().manual_seed(2)), q)
    torch.testing.assert_close(ours, sgld, rtol=1e-12, atol=1e-12)
