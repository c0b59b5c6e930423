"""Differential test against diffusers' schedulers (optional; skipped when absent).

Same schedule tables, and one DDPM and one DDIM step equal for the same model
output, to 1e-6 (diffusers keeps float32 tables; ours are float64).
"""

import pytest
import torch

from diffusion_course.models.diffusion import (
    cosine_schedule,
    ddim_step,
    ddpm_step,
    linear_schedule,
    to_x0_eps,
)

diffusers = pytest.importorskip("diffusers")


@pytest.mark.parametrize("ours,theirs", [(linear_schedule, "linear"),
                                         (cosine_schedule, "squaredcos_cap_v2")])
def test_schedule_tables(ours, theirs):
    ref = diffusers.DDPMScheduler(num_train_timesteps=1000, beta_schedule=theirs)
    s = ours()
    t = torch.arange(1000)
    torch.testing.assert_close(s.betas.float(), ref.betas.float(), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(s.alpha_bar(t).float(), ref.alphas_cumprod.float(), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("t,tol", [(999, 1e-6), (500, 1e-6), (100, 1e-5), (1, 2e-4)])
@pytest.mark.parametrize("variance", ["posterior", "beta"])
def test_one_ddpm_step(t, tol, variance):
    # Near t = 0 diffusers' float32 table holds 1 - alpha_bar(0) = 1e-4 with a relative
    # error ~ eps32 / 1e-4 ~ 6e-4, which reaches the posterior variance: measured 9e-5
    # at t = 1 and 1.6e-6 at t = 100 (1 - alpha_bar ~ 0.01), so those rows allow 2e-4
    # and 1e-5. Ours match float64 conditioning to 1e-9 (test_diffusion_process.py).
    sched = linear_schedule()
    ref = diffusers.DDPMScheduler(num_train_timesteps=1000, beta_schedule="linear",
                                  variance_type="fixed_small" if variance == "posterior" else "fixed_large",
                                  clip_sample=False)
    ref.set_timesteps(1000)
    g = torch.Generator().manual_seed(t)
    x_t, eps = torch.randn(8, 2, generator=g), torch.randn(8, 2, generator=g)
    out = ref.step(eps, t, x_t, generator=torch.Generator().manual_seed(0)).prev_sample
    noise = torch.randn(8, 2, generator=torch.Generator().manual_seed(0))
    tt = torch.tensor(t)
    x0, _ = to_x0_eps(eps, x_t, sched.alpha(tt).item(), sched.sigma(tt).item())
    ours = ddpm_step(x_t, x0, sched.log_alpha_bar(tt), sched.log_alpha_bar(tt - 1), noise, variance)
    torch.testing.assert_close(ours, out, rtol=tol, atol=tol)


@pytest.mark.parametrize("nfe", [10, 50])
def test_one_ddim_step(nfe):
    sched = linear_schedule()
    ref = diffusers.DDIMScheduler(num_train_timesteps=1000, beta_schedule="linear",
                                  clip_sample=False, set_alpha_to_one=True, timestep_spacing="trailing")
    ref.set_timesteps(nfe)
    g = torch.Generator().manual_seed(nfe)
    x_t, eps = torch.randn(8, 2, generator=g), torch.randn(8, 2, generator=g)
    for t in (int(ref.timesteps[0]), int(ref.timesteps[-1])):
        out = ref.step(eps, t, x_t, eta=0.0).prev_sample
        s = t - 1000 // nfe
        tt = torch.tensor(t)
        x0, e = to_x0_eps(eps, x_t, sched.alpha(tt).item(), sched.sigma(tt).item())
        ours = ddim_step(x0, e, sched.log_alpha_bar(tt), sched.log_alpha_bar(torch.tensor(max(s, -1))))
        torch.testing.assert_close(ours, out, rtol=1e-6, atol=1e-6)
