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


@pytest.mark.parametrize("prediction", ["eps", "v", "x0"])
@pytest.mark.parametrize("name", sorted(SAMPLERS))
def test_float32_on_a_linear_schedule_to_beta_0999_is_finite_or_named(name, prediction):
    # alpha(T-1) ~ 6e-217 underflows float32: converting eps to x0 (and Heun's x / alpha)
    # cannot be represented. Either the samples are finite or the error names the input.
    sched = linear_schedule(1000, 1e-4, 0.999)
    model = ExactMixtureModel(RING, sched, prediction=prediction)
    x_T = torch.randn(200, 2, generator=torch.Generator().manual_seed(3))
    kw = {"generator": torch.Generator().manual_seed(4)} if name in ("ddpm", "ddim") else {}
    for nfe in (5, 50):
        try:
            x = SAMPLERS[name](model, sched, x_T, nfe, prediction=prediction, **kw)
        except FloatingPointError as err:
            assert ("x0:" in str(err) and prediction == "eps") or "x_T:" in str(err), err
            continue
        assert x.dtype == torch.float32 and torch.all(torch.isfinite(x))
