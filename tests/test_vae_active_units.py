"""The HVAE's active units: Burda et al. (2016)'s Cov_x(E_q[z|x]) > 0.01, with E_q[z_t|x]
marginalizing the layers below, in agreement with the per-layer KL."""

import math
import os

import torch
from torch import nn

from diffusion_course.models.hvae import ACTIVE_THRESHOLD, HierarchicalVAE, HVAEConfig

OFFSET = int(os.environ.get("DC_SEED_OFFSET", "0"))  # re-run under other seeds


class _Fixed(nn.Module):
    """A hand-set Gaussian layer: mean ``fn(h)``, constant log-variance."""

    def __init__(self, fn, logvar):
        super().__init__()
        self.fn, self.logvar = fn, logvar

    def forward(self, h):
        mu = self.fn(h)
        return mu, torch.full_like(mu, self.logvar)


def test_noise_driven_top_layer_is_not_active():
    # q(z_1|x) = N(m(x), 3^2) with m(x) spread over [-5, 5]; the top layer's mean is
    # sin(2 pi z_1): it varies with z_1's noise, but E_q[z_2|x] = sin(2 pi m) e^{-2 pi^2 9}
    # ~ 1e-77, the same for every x. Burda's activity is then 0: not active. Plugging
    # z_1 = m(x) into the top mean (the old "mean path" count) gives Var ~ 0.5: active.
    torch.manual_seed(0 + OFFSET)
    model = HierarchicalVAE(HVAEConfig(latent_dims=(1, 1), hidden=(8,)), (8,))
    model.encoders[0] = _Fixed(lambda h: 10.0 * h.mean(-1, keepdim=True) - 5.0, math.log(9.0))
    model.encoders[1] = _Fixed(lambda z: torch.sin(2 * math.pi * z), 0.0)
    x = torch.rand(400, 8).round()
    activity = model.unit_activity(x, num_draws=100)
    assert activity[0].item() > 1.0  # m(x) = 10 mean(x) - 5 varies: Var ~ 100/32
    # the corrected estimate of 0 has spread ~ sqrt(2/400) * 0.5/100 = 3.5e-4; 0.01 is 28 of them
    assert activity[1].item() < ACTIVE_THRESHOLD
    assert model.evaluate(x)["active_2"] == 0.0 and model.evaluate(x)["active_1"] == 1.0
    path_var = model.mean_path(x)[1].var(0).item()
    assert path_var > 0.3  # what the mean path would have counted as active


def test_active_units_agree_with_the_top_layer_kl():
    # Jensen: KL_T = E 1/2 sum(mu^2 + s^2 - 1 - log s^2) >= 1/2 sum_u Var_x(E_q[z_u|x]),
    # so the activities of the top layer are bounded by twice its KL. Checked on random
    # networks at several scales (no training needed for an inequality).
    for scale in (0.05, 0.5, 2.0):
        torch.manual_seed(1 + OFFSET)
        model = HierarchicalVAE(HVAEConfig(latent_dims=(4, 3), hidden=(16,), iwae_k=200), (10,))
        with torch.no_grad():
            for p in model.encoders[1].parameters():
                p.mul_(scale)
        x = torch.rand(300, 10).round()
        torch.manual_seed(2 + OFFSET)
        kl_top = model.evaluate(x)["kl_2"]
        activity = model.unit_activity(x, num_draws=200)[1]
        # 5% slack for the Monte Carlo error of the KL estimate over 300 x 200 paths
        assert 0.5 * activity.sum().item() <= 1.05 * kl_top + 1e-3, (scale, activity, kl_top)
        active = int((activity > ACTIVE_THRESHOLD).sum())
        assert active * 0.5 * ACTIVE_THRESHOLD <= 1.05 * kl_top + 1e-3
