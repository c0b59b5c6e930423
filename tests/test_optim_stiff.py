"""Stiff and extreme cases, dtypes and devices, and the exact stationary laws on a Gaussian.

The stationary checks use the closed forms of the discretised chains on
U(theta) = lambda theta^2 / 2 (full-batch gradient): SGLD's variance is
1 / (lambda (1 - eta lambda / 4)) — ULA's 1 / (1 - h/2) with h = eta/2 — and
SGHMC's is the solution of a 2x2 discrete Lyapunov equation. Both are biased
away from 1/lambda, and the tests ask for the biased value, not 1/lambda.
"""

import math

import pytest
import torch

from diffusion_course.optim import SGHMC, SGLD, DivergenceError, pSGLD

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else []) + (
    ["mps"] if torch.backends.mps.is_available() else [])


def test_huge_gradients_are_clipped_elementwise():
    p = torch.nn.Parameter(torch.zeros(3, dtype=torch.float64))
    opt = SGLD([p], lr=0.01, grad_clip=5.0, generator=torch.Generator().manual_seed(0))
    p.grad = torch.tensor([1e8, -1e8, 1.0], dtype=torch.float64)
    opt.step()
    xi = torch.randn(3, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    expected = -0.005 * torch.tensor([5.0, -5.0, 1.0], dtype=torch.float64) + 0.1 * xi
    torch.testing.assert_close(p.detach(), expected)


@pytest.mark.parametrize("make", [lambda p: SGLD(p, lr=3.0), lambda p: pSGLD(p, lr=1e39),
                                  lambda p: SGHMC(p, lr=3.0, friction=0.05)])
def test_too_large_a_step_diverges_with_a_clear_error_and_finite_parameters(make):
    """On U = 2 theta^2, lr = 3 makes gradient descent expand by |1 - 2 lr| = 5 a step.

    pSGLD's drift is normalised by RMSprop (at most eta / (2 sqrt(1 - alpha)) per
    step), so it cannot blow up on a quadratic; its step overflows float32 instead.
    """
    torch.manual_seed(0)
    p = torch.nn.Parameter(torch.ones(4, dtype=torch.float32))
    opt = make([p])
    last = p.detach().clone()
    with pytest.raises(DivergenceError, match=r"diverged at step \d+.*lr=.*last finite"):
        for _ in range(2_000):
            opt.zero_grad()
            (2.0 * p * p).sum().backward()
            last = p.detach().clone()
            opt.step()
    assert torch.isfinite(p).all() and torch.equal(p.detach(), last)
    for v in opt.state[p].values():
        assert not torch.is_tensor(v) or torch.isfinite(v).all()


def test_a_nan_gradient_changes_nothing_in_any_parameter_or_buffer():
    a, b = torch.nn.Parameter(torch.ones(2)), torch.nn.Parameter(torch.ones(2))
    opt = pSGLD([a, b], lr=0.01)
    a.grad, b.grad = torch.ones(2), torch.ones(2)
    opt.step()
    snapshot = [a.detach().clone(), b.detach().clone(), opt.state[a]["square_avg"].clone()]
    a.grad, b.grad = torch.ones(2), torch.tensor([1.0, math.nan])
    with pytest.raises(DivergenceError, match="gradient is not finite.*parameter 1"):
        opt.step()
    assert torch.equal(a, snapshot[0]) and torch.equal(b, snapshot[1])
    assert torch.equal(opt.state[a]["square_avg"], snapshot[2]) and opt.state[a]["step"] == 1


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("cls", [SGLD, pSGLD, SGHMC])
def test_dtype_and_device_are_kept_and_noise_replays_from_a_cpu_generator(cls, dtype, device):
    p = torch.nn.Parameter(torch.zeros(5, dtype=dtype, device=device))
    opt = cls([p], lr=0.01, generator=torch.Generator().manual_seed(4))
    p.grad = torch.zeros_like(p)
    opt.step()
    assert p.dtype == dtype and p.device.type == device
    xi = torch.randn(5, generator=torch.Generator().manual_seed(4), dtype=dtype).to(device)
    # Zero gradient: only the noise moves theta. SGLD: sqrt(eta) xi; SGHMC: sqrt(2 alpha eta) xi;
    # pSGLD: sqrt(eta / eps) xi (V = 0, so G = 1 / eps).
    scale = {SGLD: 0.1, SGHMC: math.sqrt(2 * 0.1 * 0.01), pSGLD: math.sqrt(0.01 / 1e-5)}[cls]
    tol = 1e-5 if dtype == torch.float32 else 1e-12
    torch.testing.assert_close(p.detach(), scale * xi, rtol=tol, atol=tol)


def _stationary_variance(opt, p, lam, steps):
    for _ in range(steps):
        opt.zero_grad()
        (0.5 * lam * p * p).sum().backward()
        opt.step()
    return p.detach().var().item()


CHAINS = 20_000  # iid final states: the variance's relative standard error is sqrt(2/C) = 1%


def test_sgld_constant_step_variance_is_the_predicted_inflated_one():
    lam, eta = 2.0, 0.4  # eta lambda / 4 = 0.2: inflation 1.25, i.e. 25 standard errors
    p = torch.nn.Parameter(torch.zeros(CHAINS, dtype=torch.float64))
    opt = SGLD([p], lr=eta, generator=torch.Generator().manual_seed(0))
    var = _stationary_variance(opt, p, lam, steps=200)  # contraction 0.6 per step: mixed
    predicted = 1.0 / (lam * (1.0 - eta * lam / 4.0))
    assert abs(var / predicted - 1.0) < 4 * math.sqrt(2.0 / CHAINS)  # 4 standard errors


def test_sghmc_variance_matches_its_discrete_lyapunov_solution():
    lam, eta, alpha = 1.0, 0.09, 0.2
    p = torch.nn.Parameter(torch.zeros(CHAINS, dtype=torch.float64))
    opt = SGHMC([p], lr=eta, friction=alpha, generator=torch.Generator().manual_seed(0))
    var = _stationary_variance(opt, p, lam, steps=600)
    # (theta, v) -> M (theta, v) + (c, c) xi with c = sqrt(2 alpha eta): v first, then theta.
    M = torch.tensor([[1 - eta * lam, 1 - alpha], [-eta * lam, 1 - alpha]], dtype=torch.float64)
    c = math.sqrt(2 * alpha * eta)
    Q = torch.full((2, 2), c * c, dtype=torch.float64)
    S = torch.zeros(2, 2, dtype=torch.float64)
    for _ in range(5000):  # fixed point of S = M S M^T + Q (spectral radius of M < 1)
        S = M @ S @ M.T + Q
    assert abs(var / S[0, 0].item() - 1.0) < 4 * math.sqrt(2.0 / CHAINS)  # 4 standard errors
    assert abs(S[0, 0].item() - 1.0 / lam) > 0.02  # the discretisation bias is visible
