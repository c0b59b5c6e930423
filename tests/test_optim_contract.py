"""The torch.optim contract, checked the way torch checks its own optimizers:
hyper-parameter validation, param groups, frozen parameters, closure,
``state_dict`` round trip (including the noise generator) and schedules."""

import copy
import math

import pytest
import torch

from diffusion_course.optim import (
    SGHMC,
    SGLD,
    ConstantStep,
    PolynomialDecay,
    ScheduleLR,
    minibatch_loss,
    pSGLD,
)

OPTIMIZERS = {
    "SGLD": lambda ps, g: SGLD(ps, lr=0.01, generator=g),
    "pSGLD": lambda ps, g: pSGLD(ps, lr=0.01, alpha=0.9, generator=g),
    "SGHMC": lambda ps, g: SGHMC(ps, lr=0.01, friction=0.3, generator=g),
}


def _model(seed=0):
    torch.manual_seed(seed)
    return torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.Tanh(), torch.nn.Linear(4, 1))


def _loss(model, step):
    x = torch.linspace(-1, 1, 12).reshape(4, 3) * (1 + step % 3)
    return (model(x) ** 2).sum()


def _run(model, opt, steps, start=0):
    for t in range(start, start + steps):
        opt.zero_grad()
        _loss(model, t).backward()
        opt.step()


@pytest.mark.parametrize("bad", [
    lambda p: SGLD(p, lr=0.0), lambda p: SGLD(p, lr=-1.0), lambda p: SGLD(p, lr=math.nan),
    lambda p: SGLD(p, lr="0.1"), lambda p: SGLD(p, lr=0.1, temperature=-0.5),
    lambda p: SGLD(p, lr=0.1, grad_clip=0.0), lambda p: SGLD(p, lr=0.1, generator=3),
    lambda p: pSGLD(p, lr=0.1, alpha=1.0), lambda p: pSGLD(p, lr=0.1, eps=0.0),
    lambda p: SGHMC(p, lr=0.1, friction=0.0), lambda p: SGHMC(p, lr=0.1, friction=1.5),
    lambda p: SGLD([{"params": p, "lr": -2.0}], lr=0.1),
])
def test_bad_hyper_parameters_raise_value_error_naming_them(bad):
    params = [torch.nn.Parameter(torch.zeros(2))]
    with pytest.raises(ValueError, match="lr|temperature|grad_clip|generator|alpha|eps|friction"):
        bad(params)


def test_bad_lr_set_after_construction_is_caught_at_step():
    p = torch.nn.Parameter(torch.zeros(2))
    opt = SGLD([p], lr=0.1)
    opt.param_groups[0]["lr"] = -1.0
    p.grad = torch.ones(2)
    with pytest.raises(ValueError, match="lr"):
        opt.step()


def test_param_groups_use_their_own_hyper_parameters():
    a, b = torch.nn.Parameter(torch.zeros(2)), torch.nn.Parameter(torch.zeros(2))
    opt = SGLD([{"params": [a]}, {"params": [b], "lr": 1.0}], lr=0.1, temperature=0.0)
    assert [g["lr"] for g in opt.param_groups] == [0.1, 1.0]
    a.grad, b.grad = torch.ones(2), torch.ones(2)
    opt.step()
    torch.testing.assert_close(a.detach(), torch.full((2,), -0.05))
    torch.testing.assert_close(b.detach(), torch.full((2,), -0.5))


@pytest.mark.parametrize("name", OPTIMIZERS)
def test_parameters_without_grad_are_untouched_and_get_no_state(name):
    model = _model()
    frozen = model[0].weight
    frozen.requires_grad_(False)
    before = frozen.detach().clone()
    opt = OPTIMIZERS[name](model.parameters(), torch.Generator().manual_seed(0))
    _run(model, opt, 5)
    assert torch.equal(frozen, before)
    assert frozen not in opt.state
    assert opt.state[model[2].weight]["step"] == 5


@pytest.mark.parametrize("name", OPTIMIZERS)
def test_closure_is_evaluated_once_and_its_loss_returned(name):
    model = _model()
    opt = OPTIMIZERS[name](model.parameters(), torch.Generator().manual_seed(0))
    calls = []

    def closure():
        calls.append(1)
        opt.zero_grad()
        loss = _loss(model, 0)
        loss.backward()
        return loss

    before = [p.detach().clone() for p in model.parameters()]
    loss = opt.step(closure)
    assert len(calls) == 1 and torch.equal(loss, _loss(_model(), 0))
    assert all(not torch.equal(p, q) for p, q in zip(model.parameters(), before))


@pytest.mark.parametrize("name", OPTIMIZERS)
def test_state_dict_round_trip_resumes_exactly(name):
    model = _model()
    opt = OPTIMIZERS[name](model.parameters(), torch.Generator().manual_seed(11))
    _run(model, opt, 4)
    saved_model = copy.deepcopy(model.state_dict())
    saved_opt = copy.deepcopy(opt.state_dict())
    _run(model, opt, 6, start=4)

    resumed = _model(seed=123)
    resumed.load_state_dict(saved_model)
    opt2 = OPTIMIZERS[name](resumed.parameters(), torch.Generator().manual_seed(999))
    opt2.load_state_dict(saved_opt)
    _run(resumed, opt2, 6, start=4)
    for p, q in zip(model.parameters(), resumed.parameters()):
        assert torch.equal(p, q)
    assert opt2.state_dict()["param_groups"] == opt.state_dict()["param_groups"]


def test_schedules_set_the_learning_rate_of_every_group():
    decay = PolynomialDecay.from_range(0.01, 0.0001, num_steps=1000, gamma=0.55)
    assert decay(0) == pytest.approx(0.01, rel=1e-12)
    assert decay(1000) == pytest.approx(0.0001, rel=1e-12)
    p = torch.nn.Parameter(torch.zeros(1))
    opt = SGLD([{"params": [p]}, {"params": [torch.nn.Parameter(torch.zeros(1))]}], lr=1.0)
    sched = ScheduleLR(opt, decay)
    for t in range(5):
        assert [g["lr"] for g in opt.param_groups] == [pytest.approx(decay(t))] * 2
        p.grad = torch.zeros(1)
        opt.step()
        sched.step()
    assert ConstantStep(0.3)(17) == 0.3
    for bad in (lambda: PolynomialDecay(1.0, 1.0, 0.5), lambda: PolynomialDecay(1.0, 0.0, 0.6),
                lambda: ConstantStep(-1.0), lambda: PolynomialDecay.from_range(1e-4, 1e-2, 10)):
        with pytest.raises(ValueError):
            bad()


def test_minibatch_loss_is_unbiased_for_the_full_data_loss():
    """The average of L~ over all batches of size n (without replacement) is the full loss."""
    torch.manual_seed(0)
    N, n = 6, 2
    log_lik, log_prior = torch.randn(N, dtype=torch.float64), torch.tensor(-0.7, dtype=torch.float64)
    full = -log_prior - log_lik.sum()
    batches = torch.combinations(torch.arange(N), n)
    estimates = minibatch_loss(log_lik[batches], log_prior, num_data=N)
    assert estimates.shape == (len(batches),)
    torch.testing.assert_close(estimates.mean(), full)
    torch.testing.assert_close(minibatch_loss(log_lik[None], log_prior, N)[0], full)
    with pytest.raises(ValueError, match="num_data"):
        minibatch_loss(log_lik, log_prior, num_data=0)
    with pytest.raises(ValueError, match="log_likelihood"):
        minibatch_loss(torch.zeros(3, 0), log_prior, num_data=5)
