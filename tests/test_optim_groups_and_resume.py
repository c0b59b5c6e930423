"""Two contract details of the SGLD family: a rejected param group leaves no
trace, and the noise generator's state survives a load into an optimizer
built without one (so a resumed run continues the saved noise exactly)."""

import copy

import pytest
import torch

from diffusion_course.optim import SGHMC, SGLD, pSGLD

MAKERS = {
    "SGLD": lambda ps, **kw: SGLD(ps, lr=0.01, **kw),
    "pSGLD": lambda ps, **kw: pSGLD(ps, lr=0.01, **kw),
    "SGHMC": lambda ps, **kw: SGHMC(ps, lr=0.01, friction=0.3, **kw),
}


def _grads(params, step):
    for p in params:
        p.grad = torch.full_like(p, 0.1 * (step + 1))


@pytest.mark.parametrize("name", list(MAKERS))
def test_a_rejected_param_group_is_not_kept(name):
    a, b = torch.nn.Parameter(torch.zeros(3)), torch.nn.Parameter(torch.zeros(2))
    opt = MAKERS[name]([a], generator=torch.Generator().manual_seed(0))
    with pytest.raises(ValueError, match="lr"):
        opt.add_param_group({"params": [b], "lr": -1.0})
    assert len(opt.param_groups) == 1
    _grads([a, b], 0)
    opt.step()  # would raise on the bad group if it had been kept
    assert torch.equal(b.detach(), torch.zeros(2))
    opt.add_param_group({"params": [b], "lr": 0.02})  # and b can still be added properly
    assert len(opt.param_groups) == 2


@pytest.mark.parametrize("name", list(MAKERS))
def test_generator_state_is_restored_into_an_optimizer_built_without_one(name):
    def run(opt, params, start, steps):
        for t in range(start, start + steps):
            _grads(params, t)
            opt.step()

    p = torch.nn.Parameter(torch.zeros(4))
    opt = MAKERS[name]([p], generator=torch.Generator().manual_seed(3))
    run(opt, [p], 0, 3)
    saved, saved_p = copy.deepcopy(opt.state_dict()), p.detach().clone()
    run(opt, [p], 3, 4)
    expected = p.detach().clone()

    q = torch.nn.Parameter(saved_p.clone())
    resumed = MAKERS[name]([q])  # no generator given
    resumed.load_state_dict(saved)
    torch.manual_seed(12345)  # the global generator must play no part
    run(resumed, [q], 3, 4)
    assert torch.equal(q.detach(), expected)
