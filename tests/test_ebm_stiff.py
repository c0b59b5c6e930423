"""EBM stiff and extreme cases, stabilizers and contracts: clear, counted failures, never silent NaN."""

import math
import warnings

import pytest
import torch
from torch import nn

from diffusion_course.models.ebm import EnergyConfig, EnergyModel
from diffusion_course.models.ebm_sampling import ClippedScore, EnergyTarget, build_kernel
from diffusion_course.samplers import HMC, ULA, AnnealedLangevin


def _gaussian_model(**kw):
    """The quadratic family at its start, N(0, I) in 2-D."""
    return EnergyModel(EnergyConfig(net="quadratic", **kw), (2,))


# ---------------------------------------------------------------------------
# Failures are detected and reported


class Linear(nn.Module):
    """f(x) = w . x: exp(f) is not normalizable, so CD drives w and the negatives off to infinity."""

    def __init__(self):
        super().__init__()
        self.w = nn.Parameter(torch.tensor([0.1, 0.0]))

    def forward(self, x):
        return x @ self.w


def test_exploding_energy_is_detected_with_a_clear_message():
    cfg = EnergyConfig(sampler="ula", step_size=0.5, mcmc_steps=10, init="buffer", buffer_size=64,
                       reinit_prob=0.0, max_energy=1e3)
    model = EnergyModel(cfg, (2,), energy=Linear())
    opt = torch.optim.SGD(model.parameters(), lr=10.0)
    data = torch.zeros(64, 2)
    with pytest.warns(RuntimeWarning, match=r"exploded.*model\.max_energy"):
        for _ in range(500):
            loss = model.loss(data)
            if not torch.isfinite(loss):  # what the training loop checks before stepping
                break
            opt.zero_grad()
            loss.backward()
            opt.step()
    assert loss.item() == math.inf and model.last_terms["exploded"] == 1.0
    assert torch.isfinite(model.energy.w).all()  # the step that exploded was never applied


def test_ula_with_a_step_far_too_large_reports_divergence():
    # On N(0, I) a ULA step of h = 50 multiplies x by (1 - h) = -49: float32 overflows within
    # 25 steps, the core rejects the non-finite step and counts a divergence for every chain.
    model = _gaussian_model(sampler="ula", step_size=50.0, mcmc_steps=40, init="noise")
    with pytest.warns(RuntimeWarning, match="exploded"):  # chains parked near 1e37 ...
        with pytest.warns(RuntimeWarning, match="diverged"):
            loss = model.loss(torch.zeros(32, 2))
    assert model.last_terms["divergent_frac"] == 1.0
    assert not torch.isfinite(loss)  # ... have energies that overflow: the loop would stop


def test_mh_with_very_low_acceptance_is_reported():
    # Random walk of scale 100 on N(0, I): a proposal lands within O(1) of the mode with
    # probability ~ (1/100)^2, so the acceptance is ~1e-4, far below min_accept = 0.01.
    model = _gaussian_model(sampler="mh", step_size=100.0, mcmc_steps=20, init="noise")
    with pytest.warns(RuntimeWarning, match="acceptance"):
        model.loss(torch.zeros(256, 2))
    assert model.last_terms["accept_rate"] < 0.01


def test_reasonable_settings_raise_no_warning():
    model = _gaussian_model(sampler="mala", step_size=0.5, mcmc_steps=10, init="noise")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model.loss(torch.randn(64, 2))
    assert model.last_terms["accept_rate"] > 0.3 and model.last_terms["divergent_frac"] == 0.0


@pytest.mark.parametrize("sampler", ["ula", "mala", "mh", "decoupled_noise"])
def test_images_at_the_edges_of_their_range(sampler):
    # Saturated pixels (exactly 0 and 1): loss, gradients, negatives and samples stay finite and
    # inside [0, 1] with clamp on.
    cfg = EnergyConfig(sampler=sampler, step_size=0.01, mcmc_steps=5, hidden=(32,), init_range=(0.0, 1.0),
                       clamp=True, buffer_size=50,
                       noise_scale=0.01 if sampler == "decoupled_noise" else 0.0)
    model = EnergyModel(cfg, (1, 8, 8))
    batch = torch.zeros(16, 1, 8, 8)
    batch[:8] = 1.0
    batch[:, :, :, :4] = 1.0 - batch[:, :, :, :4]
    loss = model.loss(batch)
    loss.backward()
    assert torch.isfinite(loss)
    assert all(torch.isfinite(p.grad).all() for p in model.parameters())
    assert model.replay.min() >= 0.0 and model.replay.max() <= 1.0
    out = model.sample(10, num_steps=5)
    assert out.shape == (10, 1, 8, 8) and out.min() >= 0.0 and out.max() <= 1.0
    assert all(math.isfinite(v) for v in model.evaluate(batch).values())


# ---------------------------------------------------------------------------
# Bad input names the input


def test_bad_batches_and_configs_raise_value_errors_naming_them():
    model = _gaussian_model()
    with pytest.raises(ValueError, match="batch"):
        model.loss(torch.zeros(4, 3))
    with pytest.raises(ValueError, match="batch must be finite"):
        model.loss(torch.full((4, 2), math.nan))
    with pytest.raises(ValueError, match="negatives"):
        model.loss(torch.zeros(4, 2), negatives=torch.zeros(4, 5))
    with pytest.raises(ValueError, match="noise_scale"):
        EnergyConfig(sampler="decoupled_noise")
    with pytest.raises(ValueError, match="reinit_prob"):
        EnergyConfig(reinit_prob=1.5)
    with pytest.raises(ValueError, match="init_range"):
        EnergyConfig(init_range=(1.0, -1.0))
    with pytest.raises(ValueError, match="step_size"):
        EnergyConfig(step_size=0.0)
    with pytest.raises(ValueError, match="grid_reference"):
        EnergyConfig(grid_reference="moons")


# ---------------------------------------------------------------------------
# Stabilizers and the named heuristic


def test_decoupled_noise_is_its_own_named_rule_not_ula():
    # x' = x + a grad f + sigma xi with a, sigma independent: on f = -|x|^2/2, grad f = -x.
    a, sigma = 0.3, 0.05
    kernel = build_kernel("decoupled_noise", a, sigma)
    assert isinstance(kernel, AnnealedLangevin) and not isinstance(kernel, ULA)
    target = EnergyTarget(lambda x: -0.5 * (x * x).sum(-1))
    x = torch.randn(5, 2, generator=torch.Generator().manual_seed(0))
    state = kernel.init(x, target)
    new, _ = kernel.step(state, target, torch.Generator().manual_seed(1))
    xi = torch.randn(5, 2, generator=torch.Generator().manual_seed(1))
    torch.testing.assert_close(new.x, x - a * x + sigma * xi)


def test_score_clip_bounds_the_score_norm_and_keeps_log_prob():
    target = EnergyTarget(lambda x: -50.0 * (x * x).sum(-1))
    clipped = ClippedScore(target, 2.0)
    x = torch.tensor([[1.0, 0.0], [0.001, 0.0]])
    s = clipped.grad_log_prob(x)
    torch.testing.assert_close(s, torch.tensor([[-2.0, 0.0], [-0.1, 0.0]]))  # only the first is clipped
    torch.testing.assert_close(clipped.log_prob(x), target.log_prob(x))


def test_spectral_norm_bounds_every_layer_by_one():
    torch.manual_seed(0)
    model = EnergyModel(EnergyConfig(spectral_norm=True, hidden=(32, 32)), (2,))
    x = torch.randn(8, 2)
    for _ in range(100):  # power iterations run in training-mode forwards
        model.log_prob_unnormalized(x)
    linears = [m for m in model.energy.modules() if isinstance(m, nn.Linear)]
    assert len(linears) == 3
    for layer in linears:
        assert torch.linalg.matrix_norm(layer.weight.detach(), ord=2).item() == pytest.approx(1.0, abs=1e-3)


# ---------------------------------------------------------------------------
# Contracts: importance, any kernel, buffer, exact resume


def test_relative_importance_is_the_exact_density_ratio():
    model = _gaussian_model()  # N(0, I): p(x)/p(x') = exp((|x'|^2 - |x|^2)/2)
    x, xp = torch.tensor([[1.0, 2.0]]), torch.tensor([[0.0, 1.0]])
    assert model.relative_importance(x, xp).item() == pytest.approx(math.exp((1.0 - 5.0) / 2), rel=1e-6)


def test_sample_with_hmc_draws_from_the_trained_energy():
    model = _gaussian_model()
    with torch.no_grad():
        model.energy.mean.copy_(torch.tensor([2.0, -1.0]))
        model.energy.raw.copy_(torch.diag(torch.tensor([math.log(0.5), 0.0])))  # sd 2 and 1
    result = model.sample_with(HMC(step_size=0.3, num_leapfrog=5), n=1000, warmup=100,
                               generator=torch.Generator().manual_seed(0))
    x = result.final_state.x  # 1000 independent chains after warm-up
    se = torch.tensor([2.0, 1.0]) / math.sqrt(1000)
    assert ((x.mean(0) - torch.tensor([2.0, -1.0])).abs() < 4 * se).all()  # 4 standard errors
    assert result.divergences == 0


def test_buffer_travels_in_the_state_dict_for_exact_resume():
    cfg = EnergyConfig(sampler="mala", mcmc_steps=3, hidden=(8,), buffer_size=32)
    a = EnergyModel(cfg, (2,))
    a.loss(torch.randn(8, 2))
    b = EnergyModel(cfg, (2,))
    b.load_state_dict(a.state_dict())
    torch.testing.assert_close(b.replay, a.replay)
    batch = torch.randn(8, 2)
    na = a.negatives(batch, torch.Generator().manual_seed(5))
    torch.testing.assert_close(na, b.negatives(batch, torch.Generator().manual_seed(5)))


def test_persistent_chains_write_back_and_reinit_restarts_from_noise():
    cfg = EnergyConfig(net="quadratic", sampler="mh", step_size=1e-6, mcmc_steps=1, buffer_size=4,
                       reinit_prob=0.0)
    model = EnergyModel(cfg, (2,))
    before = model.replay.clone()
    neg = model.negatives(torch.zeros(64, 2))
    # Every negative continues a buffer chain (moved by at most ~1e-5).
    dist = (neg[:, None] - before[None]).norm(dim=-1).min(1).values
    assert (dist < 1e-4).all()
    model_r = EnergyModel(EnergyConfig(**{**cfg.__dict__, "reinit_prob": 1.0}), (2,))
    neg_r = model_r.negatives(torch.zeros(64, 2))
    assert ((neg_r[:, None] - before[None]).norm(dim=-1).min(1).values > 1e-4).any()
