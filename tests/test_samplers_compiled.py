"""``compile=True``: a compiled MALA / ULA / MH step gives the eager step's draws.

The compiled step draws its noise eagerly, by the same calls, and fuses only
the deterministic rest, so the chains must agree to floating-point rounding
(fused arithmetic may reorder sums: ~1e-15 per step on a float64 chain that
contracts toward the mode), not just in distribution. A planted bug in the
compiled path (another noise, a dropped Hastings term) moves them by O(h).
Skipped cleanly where torch.compile cannot run (unsupported Python, no C++
compiler for inductor).
"""

import pytest
import torch

from diffusion_course.samplers import MALA, ULA, RandomWalkMH, sample
from diffusion_course.samplers.compiled import compile_supported, step_tensor


class DiagonalGaussian:
    """N(mu, diag(sd^2)) in 2-d, written out so the compiled graph is small."""

    def __init__(self):
        self.mu = torch.tensor([1.0, -0.5], dtype=torch.float64)
        self.sd = torch.tensor([0.7, 1.5], dtype=torch.float64)

    def log_prob(self, x):
        return -0.5 * (((x - self.mu) / self.sd) ** 2).sum(-1)

    def grad_log_prob(self, x):
        return -(x - self.mu) / self.sd ** 2


@pytest.fixture(scope="module")
def needs_compile():
    """Skip unless torch.compile runs here (asked only when a compiled test is selected)."""
    if not compile_supported():
        pytest.skip("torch.compile is not supported by this Python / torch")
    try:  # inductor needs a working C++ toolchain: the smallest graph, once
        torch.compile(lambda a: a * 2.0 + 1.0)(torch.ones(2, dtype=torch.float64))
    except Exception as err:
        pytest.skip(f"torch.compile unavailable here: {type(err).__name__}")


def _agree(kernel_cls, kwargs, warmup):
    target = DiagonalGaussian()
    x0 = 2.0 * torch.randn(8, 2, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    runs = [sample(kernel_cls(**kwargs, compile=c), target, x0, 30, warmup=warmup, seed=4,
                   diagnose_run=False) for c in (False, True)]
    eager, fast = runs
    # 1e-10: rounding (~1e-15 per step) over 30 + warmup steps, far below the O(h) = 0.1
    # that a different noise or a wrong ratio would move a chain.
    assert torch.allclose(eager.samples, fast.samples, rtol=0, atol=1e-10)
    assert torch.equal(eager.divergent, fast.divergent)
    assert eager.grad_evals == fast.grad_evals
    return eager, fast


def test_compiled_mala_gives_the_eager_draws(needs_compile):
    eager, fast = _agree(MALA, {"step_size": 0.4}, warmup=0)
    assert 0.2 < eager.accept_rate < 1.0  # the test ran through accepts and rejects alike
    assert torch.allclose(eager.accept_prob, fast.accept_prob, rtol=0, atol=1e-10)


@pytest.mark.slow  # two more compilations and an adapted step (per-chain, then pooled)
@pytest.mark.parametrize("kernel_cls,kwargs", [(ULA, {"step_size": 0.1}),
                                               (RandomWalkMH, {"scale": 0.8}),
                                               (MALA, {"step_size": 0.4})])
def test_compiled_kernels_give_the_eager_draws_through_warmup(kernel_cls, kwargs, needs_compile):
    eager, fast = _agree(kernel_cls, kwargs, warmup=40)
    assert torch.allclose(torch.as_tensor(eager.step_size), torch.as_tensor(fast.step_size),
                          rtol=1e-12)


def test_compile_flag_is_checked():
    with pytest.raises(ValueError, match="compile must be True or False"):
        MALA(compile="yes")


def test_step_tensor_has_one_shape_for_scalar_and_per_chain_steps():
    x = torch.zeros(5, 3, dtype=torch.float64)
    assert step_tensor(0.2, x).shape == (5, 1) and step_tensor(0.2, x).is_contiguous()
    per_chain = torch.full((5, 1), 0.3, dtype=torch.float64)
    assert step_tensor(per_chain, x) is per_chain or torch.equal(step_tensor(per_chain, x), per_chain)
