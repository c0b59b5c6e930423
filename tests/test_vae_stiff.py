"""Stiff and extreme inputs: huge encoder outputs, constant images, batch size 1, bad shapes."""

import pytest
import torch

from diffusion_course.models.hvae import HierarchicalVAE, HVAEConfig
from diffusion_course.models.vae import VAE, VAEConfig

SHAPE = (1, 8, 8)


def models():
    torch.manual_seed(0)
    return [VAE(VAEConfig(latent_dim=3, hidden=(16,)), SHAPE),
            VAE(VAEConfig(latent_dim=3, hidden=(16,), likelihood="gaussian"), SHAPE),
            HierarchicalVAE(HVAEConfig(latent_dims=(4, 2), hidden=(16,)), SHAPE)]


def all_finite_grads(model):
    return all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)


@pytest.mark.parametrize("value", [1e4, -1e4])
@pytest.mark.parametrize("index", [0, 1, 2])
def test_encoder_outputs_of_1e4_stay_finite(value, index):
    model = models()[index]
    first = model.encoder if isinstance(model, VAE) else model.encoders[0]
    last = first.net.net[-1]
    with torch.no_grad():  # every mean and raw log-variance output becomes +-1e4
        last.weight.zero_()
        last.bias.fill_(value)
    x = (torch.rand(8, *SHAPE, generator=torch.Generator().manual_seed(1)) > 0.5).float()
    loss = model.loss(x)
    loss.backward()
    assert torch.isfinite(loss) and all_finite_grads(model)
    mu, logvar = first(x.reshape(8, 64))
    lo, hi = first.logvar_range
    # log-variance pinned near its soft-clamp end, never overflowing exp()
    assert (logvar >= lo - 1e-3).all() and (logvar <= hi).all()
    # means of 1e4 cost at least 0.5 * 1e8 / exp(logvar_max) ~ 1e6 nats per latent
    # dimension (VAE: the exact KL, 0.5 * d * 1e8): huge, finite, not clipped away
    assert loss.item() > 1e6
    with torch.no_grad():
        ev = model.evaluate(x)
    assert all(v == v and abs(v) < float("inf") for v in ev.values())


@pytest.mark.parametrize("fill", [0.0, 1.0])
@pytest.mark.parametrize("index", [0, 1, 2])
def test_all_zero_and_all_one_images(fill, index):
    model = models()[index]
    x = torch.full((4, *SHAPE), fill)
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    for _ in range(30):
        loss = model.loss(x)
        opt.zero_grad()
        loss.backward()
        assert torch.isfinite(loss) and all_finite_grads(model)
        opt.step()
    if index != 1:
        # Bernoulli: the data are learnable exactly, so the loss heads to 0 nats
        assert model.loss(x).item() < 0.5 * 64 * torch.log(torch.tensor(2.0)).item()
    # Gaussian decoder: the variance hits its floor instead of collapsing to 0
    else:
        _, logvar = model.decoder.gauss(torch.zeros(1, 3))
        assert (logvar >= model.cfg.decoder_logvar_min - 1e-3).all()


@pytest.mark.parametrize("index", [0, 2])
def test_batch_size_one(index):
    model = models()[index]
    x = torch.rand(1, *SHAPE)
    loss = model.loss(x)
    loss.backward()
    assert torch.isfinite(loss) and all_finite_grads(model)
    ev = model.evaluate(x)
    assert ev["elbo"] <= ev[f"iwae{model.cfg.iwae_k}"] + 1.0  # finite, and sane
    key = "active_units" if index == 0 else "active_1"
    assert ev[key] == 0.0  # undefined on one point: reported as none active


def test_bad_inputs_are_named():
    vae, _, hvae = models()
    with pytest.raises(ValueError, match=r"x must have shape \(batch, 1, 8, 8\)"):
        vae.loss(torch.zeros(2, 64))
    with pytest.raises(ValueError, match=r"x must have shape"):
        hvae.elbo(torch.zeros(2, 1, 4, 4))
    with pytest.raises(ValueError, match=r"batch: the Bernoulli likelihood needs"):
        vae.loss(torch.full((2, *SHAPE), -1.0))
    with pytest.raises(ValueError, match=r"latent_dims must be a non-empty"):
        HVAEConfig(latent_dims=())
    with pytest.raises(ValueError, match=r"logvar_min must be < logvar_max"):
        VAEConfig(logvar_min=5.0, logvar_max=1.0)
