"""The third-order multistep diffusion solver and the samplers' guard against broken models."""

import math

import pytest
import torch

from diffusion_course.models.diffusion import (ExactMixtureModel, LinearGamma, SAMPLERS,
                                               linear_schedule, ring_mixture)
from diffusion_course.models.diffusion.sampling import dpmpp_3m_sample, unipc_sample
from diffusion_course.models.parameterisation import NonFiniteModelError

RING = ring_mixture()


@pytest.mark.parametrize("sampler,spacing", [(dpmpp_3m_sample, "trailing"),
                                             (dpmpp_3m_sample, "log_snr"),
                                             (unipc_sample, "trailing")])
def test_third_order_solvers_converge_at_third_order(sampler, spacing):
    # Continuous schedule (grids are not rounded): doubling the steps divides the error
    # by 2^3 = 8; accept 0.75 * 8 .. 1.6 * 8 as the second-order tests do.
    sched = LinearGamma()
    model = ExactMixtureModel(RING, sched)
    x_T = torch.randn(200, 2, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    ref = sampler(model, sched, x_T, 800, spacing=spacing)
    e1, e2 = ((sampler(model, sched, x_T, n, spacing=spacing) - ref).norm(dim=1).mean().item()
              for n in (40, 80))
    assert 0.75 * 8 < e1 / e2 < 1.6 * 8, (e1, e2)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -1e38])
@pytest.mark.parametrize("name", sorted(SAMPLERS))
def test_a_broken_model_stops_with_its_step_and_time(name, bad):
    sched = linear_schedule()
    exact = ExactMixtureModel(RING, sched)
    calls = []

    def broken(x, t):
        calls.append(1)
        out = exact(x, t)
        return out if len(calls) < 3 else torch.full_like(out, bad)

    x_T = torch.randn(8, 2, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    with pytest.raises(NonFiniteModelError, match=r"at step \d+, t = \d+"):
        SAMPLERS[name](broken, sched, x_T, 10)
