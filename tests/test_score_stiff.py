"""Stiff and extreme cases of the score samplers: a correct finite answer or a named error.

The oracle is a single Gaussian N(m, s^2 I), whose probability-flow ODE has a
closed-form solution: in DDIM coordinates ``x~ = x / alpha``, ``r = sigma / alpha``
its solution is ``x~(r) - m = (x~(R) - m) sqrt(s^2 + r^2) / sqrt(s^2 + R^2)``, and the
final denoised point is ``m + (x~(r_min) - m) s^2 / (s^2 + r_min^2)``.
So every deterministic solve from any start (|x| = 1e4 included) has an exact answer.
"""

import math
import re

import pytest
import torch

from diffusion_course.models.diffusion import (ExactMixtureModel, GaussianMixture, cosine_schedule,
                                               heun_sample)
from diffusion_course.models.parameterisation import NonFiniteModelError, NonFiniteStateError
from diffusion_course.models.score import (VESDE, VPSDE, ancestral_sample, bits_per_dim,
                                           ode_log_likelihood, pc_sample, pf_ode_sample,
                                           reverse_diffusion_sample, reverse_sde_sample)

S2 = 0.3
M = torch.tensor([[1.0, -2.0]], dtype=torch.float64)
GAUSS = GaussianMixture(torch.ones(1), M, torch.tensor([S2]))


def _exact_flow(sde, x_T, t_min):
    """Closed-form PF-ODE map from t = 1 to t_min, then Tweedie's denoising step."""
    one, tm = torch.tensor(1.0, dtype=torch.float64), torch.tensor(t_min, dtype=torch.float64)
    R, r = float(sde.sigma(one) / sde.alpha(one)), float(sde.sigma(tm) / sde.alpha(tm))
    y = M + (x_T.double() / float(sde.alpha(one)) - M) * math.sqrt(S2 + r * r) / math.sqrt(S2 + R * R)
    return M + (y - M) * S2 / (S2 + r * r)


STIFF = [VESDE(0.01, 50.0, t_min=1e-5), VESDE(0.01, 380.0, t_min=1e-5), VPSDE(t_min=1e-5)]


@pytest.mark.parametrize("sde", STIFF, ids=["ve50", "ve380", "vp"])
@pytest.mark.parametrize("scale", [1.0, 1e4])
def test_pf_ode_from_far_starts_lands_on_the_closed_form(sde, scale):
    # |x| = 1e4 prior points: far outside the prior for VP, 26 sd out for VE 380.
    g = torch.Generator().manual_seed(0)
    x_T = scale * torch.randn(64, 2, generator=g, dtype=torch.float64) / math.sqrt(2)
    x_T = x_T if scale > 1 else sde.prior_sample((64, 2), g, dtype=torch.float64)
    want = _exact_flow(sde, x_T, sde.t_min)
    model = ExactMixtureModel(GAUSS, sde)
    got = pf_ode_sample(model, sde, x_T, method="rk45", rtol=1e-7, atol=1e-7)
    # dopri5 at 1e-7 relative: the map's error stays far below 1e-3 of |x|.
    tol = 1e-3 * max(1.0, float(want.abs().max()))
    assert torch.all(torch.isfinite(got)) and float((got - want).abs().max()) < tol
    got = pf_ode_sample(model, sde, x_T, 301, method="heun", coordinates="ddim")
    assert float((got - want).abs().max()) < 1e-2 * max(1.0, float(want.abs().max()))


@pytest.mark.parametrize("sde", STIFF, ids=["ve50", "ve380", "vp"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("nfe", [1, 2, 50])
def test_every_sampler_is_finite_at_the_stiff_ends(sde, dtype, nfe):
    model = ExactMixtureModel(GAUSS, sde)
    x_T = sde.prior_sample((200, 2), torch.Generator().manual_seed(1), dtype=dtype)
    runs = {
        "em": lambda: reverse_sde_sample(model, sde, x_T, nfe, generator=torch.Generator().manual_seed(2)),
        "rd": lambda: reverse_diffusion_sample(model, sde, x_T, nfe, generator=torch.Generator().manual_seed(2)),
        "anc": lambda: ancestral_sample(model, sde, x_T, nfe, generator=torch.Generator().manual_seed(2)),
        "euler": lambda: pf_ode_sample(model, sde, x_T, nfe, method="euler"),
        "heun": lambda: pf_ode_sample(model, sde, x_T, nfe, method="heun"),
    }
    if nfe % 2 == 0:
        runs["pc"] = lambda: pc_sample(model, sde, x_T, nfe, generator=torch.Generator().manual_seed(2))
    for name, run in runs.items():
        x = run()
        assert x.dtype == dtype and torch.all(torch.isfinite(x)), name
        if nfe == 50 and name in ("rd", "anc", "heun", "pc"):
            # Correct within tolerance: the mean and variance of N(m, s^2 I) to 10 standard
            # errors plus the discretisation's bias at 50 evaluations (25% of the variance).
            assert float((x.double().mean(0) - M[0]).abs().max()) < 10 * math.sqrt(S2 / 200), name
            assert abs(float(x.double().var(0).mean()) / S2 - 1) < 0.25 + 10 * math.sqrt(2 / 400), name


def test_nfe_one_is_the_x0_prediction_even_at_sigma_max_380():
    sde = VESDE(0.01, 380.0)
    x_T = sde.prior_sample((100, 2), torch.Generator().manual_seed(3), dtype=torch.float32)
    x = reverse_sde_sample(ExactMixtureModel(GAUSS, sde), sde, x_T, 1)
    # Tweedie from the prior: m + (x - m) s^2 / (s^2 + 380^2).
    want = M + (x_T.double() - M) * S2 / (S2 + 380.0 ** 2)
    torch.testing.assert_close(x.double(), want, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("bad", [math.nan, math.inf, 1e38])
def test_a_broken_model_is_a_named_error_with_its_step_and_time(bad):
    sde = VESDE(0.01, 50.0)
    exact = ExactMixtureModel(GAUSS, sde)
    calls = []

    def broken(x, t):
        calls.append(1)
        out = exact(x, t)
        return out if len(calls) < 4 else out.fill_(bad)

    x_T = sde.prior_sample((8, 2), torch.Generator().manual_seed(4), dtype=torch.float64)
    for run in (lambda: reverse_sde_sample(broken, sde, x_T, 10),
                lambda: pf_ode_sample(broken, sde, x_T, 10, method="euler")):
        calls.clear()
        with pytest.raises(NonFiniteModelError, match=r"step 3, t = 0\.6"):
            run()


def test_likelihood_is_finite_at_far_points_and_with_one_probe():
    sde = VPSDE()
    score = lambda x, t: GAUSS.noised_score(x, sde.alpha(t.double()), sde.sigma(t.double()))
    far = torch.tensor([[1e4, -1e4], [3e3, 2e2]], dtype=torch.float64)
    res = ode_log_likelihood(score, sde, far, prediction="score")
    exact = GAUSS.log_prob(far)
    # log p ~ -3e8 nats: relative agreement to 1e-4.
    torch.testing.assert_close(res["log_prob"], exact, rtol=1e-4, atol=0)
    x = GAUSS.sample(50, torch.Generator().manual_seed(5))
    res = ode_log_likelihood(score, sde, x, prediction="score", divergence_method="gaussian",
                             probes=1, generator=torch.Generator().manual_seed(6))
    assert torch.all(torch.isfinite(res["log_prob"]))
    out = bits_per_dim(score, sde, (x / 0.125).round() * 0.125, 17, prediction="score",
                       divergence_method="rademacher", probes=1,
                       generator=torch.Generator().manual_seed(7))
    assert math.isfinite(out["bpd"]) and math.isfinite(out["bpd_se"])


# ---------------------------------------------------------------------------
# Schedules whose float32 / float16 arithmetic overflows: finite, or a named error


def _finite_or_named(run, dtype):
    """The run's samples (finite, in ``dtype``), or None when it stopped with a named overflow."""
    try:
        x = run()
    except NonFiniteStateError as err:
        assert re.search(r"^x: .* at step \d+, t = [\d.e+-]+ .*" + str(dtype).split(".")[1], str(err)), err
        return None
    assert x.dtype == dtype and torch.all(torch.isfinite(x))
    return x


@pytest.mark.parametrize("prediction", ["eps", "x0", "score"])
def test_float32_vp_sde_to_beta_0999_is_finite_or_a_named_overflow(prediction):
    # beta_max / N = 0.999: alpha(1) = 1e-109 does not exist in float32, so the samplers
    # that work in x / alpha (DDIM coordinates, the VP ancestral step) must stop with a
    # named error (NonFiniteStateError, naming step, t and dtype); the rest return finite
    # samples, and the PF-ODE in t lands on N(m, s^2 I).
    sde = VPSDE(0.1, 999.0)
    model = ExactMixtureModel(GAUSS, sde, prediction=prediction)
    x_T = sde.prior_sample((400, 2), torch.Generator().manual_seed(5), dtype=torch.float32)
    kw = {"prediction": prediction}
    g = lambda: torch.Generator().manual_seed(6)
    runs = {
        "em": lambda: reverse_sde_sample(model, sde, x_T, 50, generator=g(), **kw),
        "rd": lambda: reverse_diffusion_sample(model, sde, x_T, 50, generator=g(), **kw),
        "anc": lambda: ancestral_sample(model, sde, x_T, 50, generator=g(), **kw),
        "pc": lambda: pc_sample(model, sde, x_T, 50, generator=g(), **kw),
        "euler_t": lambda: pf_ode_sample(model, sde, x_T, 50, method="euler", **kw),
        "euler_ddim": lambda: pf_ode_sample(model, sde, x_T, 50, method="euler", coordinates="ddim", **kw),
        "heun_ddim": lambda: pf_ode_sample(model, sde, x_T, 51, method="heun", coordinates="ddim", **kw),
        "rk45": lambda: pf_ode_sample(model, sde, x_T, 4000, method="rk45", **kw),
    }
    out = {name: _finite_or_named(run, torch.float32) for name, run in runs.items()}
    assert {k for k, v in out.items() if v is None} == {"anc", "euler_ddim", "heun_ddim"}, out.keys()
    for name in ("euler_t", "rk45"):
        x = out[name].double()
        # Mean to 10 standard errors plus 0.1 of Euler's bias; variance within 25 %.
        assert float((x.mean(0) - M[0]).abs().max()) < 10 * math.sqrt(S2 / 400) + 0.1, name
        assert abs(float(x.var(0).mean()) / S2 - 1) < 0.25, name


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_low_precision_heun_on_the_cosine_schedule_is_finite(dtype):
    # Cosine schedule: sigma/alpha reaches ~2e4 at t = T - 1, so Heun's x / alpha passes
    # float16's 65504 (it used to stop at x_T); the state is now float32 and the result
    # finite at every NFE, on N(m, s^2 I) at an even NFE >= 10 (an odd NFE corrects the
    # first, huge interval and overshoots, as in float64).
    sched = cosine_schedule()
    model = ExactMixtureModel(GAUSS, sched)
    x_T = torch.randn(400, 2, generator=torch.Generator().manual_seed(7)).to(dtype)
    for nfe in (5, 10, 50):
        x = _finite_or_named(lambda n=nfe: heun_sample(model, sched, x_T, n), dtype)
        assert x is not None
        if nfe >= 10:
            assert float((x.double().mean(0) - M[0]).abs().max()) < 0.25, (nfe, x.double().mean(0))
    # A start far out (|x| = 1e4 in float16, 1e36 in bfloat16) overflows on the way: named.
    far = torch.full((4, 2), 1e4 if dtype == torch.float16 else 1e36, dtype=dtype)
    with pytest.raises(FloatingPointError, match=r"^x(_T)?: "):
        heun_sample(model, sched, far, 5)
