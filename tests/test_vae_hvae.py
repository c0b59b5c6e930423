"""Hierarchical VAE specifics: warm-up, free bits, per-layer KL, T=1 equals the VAE."""

import math

import torch

from diffusion_course.models.hvae import HierarchicalVAE, HVAEConfig
from diffusion_course.models.vae import VAE, VAEConfig

SHAPE = (1, 8, 8)


def batch(n=16, seed=0):
    return (torch.rand(n, *SHAPE, generator=torch.Generator().manual_seed(seed)) > 0.5).float()


def test_one_layer_hvae_is_the_vae():
    torch.manual_seed(0)
    vae = VAE(VAEConfig(latent_dim=3, hidden=(16,)), SHAPE)
    hvae = HierarchicalVAE(HVAEConfig(latent_dims=(3,), hidden=(16,)), SHAPE)
    hvae.encoders[0].load_state_dict(vae.encoder.state_dict())
    hvae.decoder.load_state_dict(vae.decoder.state_dict())
    x = batch()
    torch.manual_seed(5)
    a = vae.elbo(x, 7)
    torch.manual_seed(5)
    b = hvae.elbo(x, 7)
    torch.testing.assert_close(a, b)  # same draws, same terms, same bound
    torch.manual_seed(5)
    la = vae.log_weights(x, 7)
    torch.manual_seed(5)
    torch.testing.assert_close(la, hvae.log_weights(x, 7))


def test_kl_warmup_schedule_and_counter():
    model = HierarchicalVAE(HVAEConfig(latent_dims=(4, 2), hidden=(16,), kl_warmup_steps=4),
                            SHAPE)
    betas = []
    for _ in range(6):
        model.loss(batch())
        betas.append(model.last_terms["beta"])
    assert betas == [0.0, 0.25, 0.5, 0.75, 1.0, 1.0]  # beta = min(1, updates / 4)
    model.eval()
    model.loss(batch())  # evaluation does not advance the schedule
    assert int(model.num_updates) == 6
    assert "num_updates" in model.state_dict()  # so resume continues the schedule


def test_free_bits_floor_each_layer():
    torch.manual_seed(0)
    cfg = HVAEConfig(latent_dims=(4, 2), hidden=(16,), free_bits=50.0)
    model = HierarchicalVAE(cfg, SHAPE)
    x = batch()
    torch.manual_seed(1)
    loss = model.loss(x)
    terms = model.last_terms
    # every layer's KL is far below 50 nats at initialization: the penalty is
    # exactly 2 x 50, so loss = -recon + 100 and no KL gradient reaches the encoder
    assert terms["kl_1"] < 50 and terms["kl_2"] < 50
    assert math.isclose(loss.item(), -terms["recon"] + 100.0, rel_tol=1e-6)
    # the top encoder only influences the KL terms, so its gradient is zero
    loss.backward()
    top = model.encoders[1]
    assert all(p.grad is None or p.grad.abs().max() == 0 for p in top.parameters())
    # without free bits the top encoder does get a gradient
    model.zero_grad()
    model.cfg.free_bits = 0.0
    model.loss(x).backward()
    assert any(p.grad.abs().max() > 0 for p in top.parameters())


def test_evaluate_reports_each_layer_and_elbo_is_sum_of_terms():
    torch.manual_seed(0)
    model = HierarchicalVAE(HVAEConfig(latent_dims=(4, 3, 2), hidden=(16,), iwae_k=20), SHAPE)
    ev = model.evaluate(batch(64))
    assert {"elbo", "iwae20", "kl_1", "kl_2", "kl_3", "active_1", "active_2", "active_3"} <= set(ev)
    # IWAE_20 >= ELBO on the same 20 paths (Jensen; the ELBO here uses the same draws)
    assert ev["iwae20"] >= ev["elbo"] - 1e-4
    # ELBO = recon - sum KL: recover recon from loss terms on a fixed draw
    x = batch(8)
    torch.manual_seed(3)
    model.train()
    model.loss(x)
    t = model.last_terms
    torch.manual_seed(3)
    elbo = model.elbo(x).mean().item()
    assert math.isclose(elbo, t["recon"] - t["kl_1"] - t["kl_2"] - t["kl_3"], rel_tol=1e-5)


def test_samples_shape_range_and_seed():
    model = HierarchicalVAE(HVAEConfig(latent_dims=(4, 2), hidden=(16,)), SHAPE)
    a = model.sample(5, torch.Generator().manual_seed(0))
    b = model.sample(5, torch.Generator().manual_seed(0))
    assert a.shape == (5, *SHAPE) and torch.equal(a, b)
    assert a.min() >= 0 and a.max() <= 1  # Bernoulli means
