"""Contrastive divergence against closed forms: one gradient by hand, a Gaussian fit by CD."""

import math

import pytest
import torch
from torch import nn

from diffusion_course.models.ebm import EnergyConfig, EnergyModel, cd_loss


class OneParameterGaussian(nn.Module):
    """f_theta(x) = -theta x^2 / 2: N(0, 1/theta), log Z = log(2 pi / theta) / 2."""

    def __init__(self, theta: float):
        super().__init__()
        self.theta = nn.Parameter(torch.tensor(theta, dtype=torch.float64))

    def forward(self, x):
        return -0.5 * self.theta * (x * x).sum(-1)


def _model(theta=2.0, **kw):
    return EnergyModel(EnergyConfig(**kw), (1,), energy=OneParameterGaussian(theta)).double()


def test_cd_gradient_with_fixed_negatives_has_its_hand_derived_value():
    # L = mean f(y) - mean f(x) => dL/dtheta = (mean x^2 - mean y^2) / 2.
    x = torch.tensor([[1.0], [-1.0], [2.0]], dtype=torch.float64)  # mean x^2 = 2
    y = torch.tensor([[3.0], [0.0]], dtype=torch.float64)  # mean y^2 = 4.5
    model = _model()
    model.loss(x, negatives=y).backward()
    # Negatives wider than the data: the gradient is negative, so descent sharpens the model.
    assert model.energy.theta.grad.item() == pytest.approx((2.0 - 4.5) / 2, abs=1e-12)
    assert model.energy.theta.grad.item() < 0


def test_energy_regularizer_adds_its_hand_derived_gradient():
    # alpha (mean f(x)^2 + mean f(y)^2), f = -theta x^2/2 => d/dtheta = alpha theta (mean x^4 + mean y^4) / 2.
    x = torch.tensor([[1.0], [2.0]], dtype=torch.float64)  # mean x^4 = 8.5
    y = torch.tensor([[3.0]], dtype=torch.float64)  # mean y^4 = 81
    alpha, theta = 0.1, 2.0
    model = _model(theta, energy_reg=alpha)
    model.loss(x, negatives=y).backward()
    expected = (2.5 - 9.0) / 2 + alpha * theta * (8.5 + 81.0) / 2
    assert model.energy.theta.grad.item() == pytest.approx(expected, abs=1e-12)


def test_cd_with_exact_negatives_estimates_the_likelihood_gradient():
    # d/dtheta [-log p(x)] = x^2/2 - 1/(2 theta) exactly; CD replaces 1/(2 theta) = E[y^2/2]
    # by a mean over y ~ N(0, 1/theta). SE of mean(y^2)/2 = sqrt(2)/theta/(2 sqrt(M)).
    theta, M = 2.0, 200_000
    g = torch.Generator().manual_seed(0)
    x = torch.randn(1000, 1, generator=g, dtype=torch.float64) * 0.7
    y = torch.randn(M, 1, generator=g, dtype=torch.float64) / math.sqrt(theta)
    model = _model(theta)
    model.loss(x, negatives=y).backward()
    exact = (x * x).mean().item() / 2 - 1 / (2 * theta)
    se = math.sqrt(2.0) / theta / (2 * math.sqrt(M))
    assert abs(model.energy.theta.grad.item() - exact) < 4 * se  # 4 standard errors


def test_cd_loss_is_the_difference_of_means():
    f_data, f_neg = torch.tensor([1.0, 3.0]), torch.tensor([0.5, -0.5, 3.0])
    assert cd_loss(f_data, f_neg).item() == pytest.approx(1.0 - 2.0)
    assert cd_loss(f_data, f_neg, 0.5).item() == pytest.approx(-1.0 + 0.5 * (5.0 + 9.5 / 3))


def test_negatives_carry_no_history_and_leave_parameters_alone():
    model = EnergyModel(EnergyConfig(sampler="mala", mcmc_steps=3, init="noise", hidden=(8,)), (2,))
    seen = []
    model.energy.register_forward_hook(
        lambda mod, inp, out: seen.append(all(p.requires_grad for p in mod.parameters())))
    x = torch.randn(16, 2)
    neg = model.negatives(x)
    assert neg.shape == (16, 2) and neg.grad_fn is None and not neg.requires_grad
    assert seen and all(seen)  # parameters kept requires_grad=True during sampling
    assert all(p.grad is None for p in model.parameters())  # the score touched x only
    model.loss(x).backward()
    assert all(p.grad is not None for p in model.parameters())


M, STEPS = 2048, 200  # negatives per step, CD steps


def _fit_gaussian(sampler: str, step_size: float, seed: int, steps: int = STEPS):
    """CD on the quadratic family; return (model mean, model cov, data mean, data cov)."""
    g = torch.Generator().manual_seed(seed)
    mean = torch.tensor([1.0, -2.0], dtype=torch.float64)
    cov = torch.tensor([[2.0, 0.6], [0.6, 0.5]], dtype=torch.float64)
    data = mean + torch.randn(4000, 2, generator=g, dtype=torch.float64) @ torch.linalg.cholesky(cov).T
    cfg = EnergyConfig(net="quadratic", sampler=sampler, step_size=step_size, mcmc_steps=5,
                       init="buffer", buffer_size=M, num_negatives=M, reinit_prob=0.0,
                       init_range=(-5.0, 5.0))
    torch.manual_seed(seed)  # the replay buffer starts from the global generator
    model = EnergyModel(cfg, (2,)).double()
    opt = torch.optim.Adam(model.parameters(), lr=0.05)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda i: 1.0 - i / steps)
    for _ in range(steps):
        opt.zero_grad()
        model.loss(data, generator=g).backward()
        opt.step()
        sched.step()
    with torch.no_grad():
        return (model.energy.mean.clone(), model.energy.covariance(), data.mean(0),
                torch.cov(data.T, correction=0))


def test_quadratic_energy_trained_by_cd_with_mala_recovers_mean_and_covariance():
    # The CD fixed point of the Gaussian family matches the data's first two moments.
    # The fit fluctuates like a mean over the M negatives: SE of a mean is sqrt(C_ii/M),
    # of a covariance entry sqrt((C_ii C_jj + C_ij^2)/M); we allow 4 standard errors.
    m_model, c_model, m_data, c_data = _fit_gaussian("mala", 0.2, seed=0)
    d = torch.diagonal(c_data)
    assert ((m_model - m_data).abs() < 4 * torch.sqrt(d / M)).all(), (m_model, m_data)
    se_cov = torch.sqrt((d[:, None] * d[None, :] + c_data ** 2) / M)
    assert ((c_model - c_data).abs() < 4 * se_cov).all(), (c_model, c_data)


def test_ula_negatives_bias_the_gaussian_fit_that_mala_gets_right():
    # The planted bug for the test above: with ULA at h = 0.15 the chains' stationary law is
    # wider than the model (1/(1 - h lambda/2) along each precision eigenvalue lambda), so CD
    # learns a covariance too narrow; the same 4-standard-error check must reject it.
    _, c_model, _, c_data = _fit_gaussian("ula", 0.15, seed=0)
    d = torch.diagonal(c_data)
    se_cov = torch.sqrt((d[:, None] * d[None, :] + c_data ** 2) / M)
    assert ((c_model - c_data).abs() > 4 * se_cov).any()
    assert torch.linalg.eigvalsh(c_model).min() < torch.linalg.eigvalsh(c_data).min()
