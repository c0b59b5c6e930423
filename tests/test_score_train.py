"""The score model behind the training contract: configs, the NCSNv2 output, the train loop."""

import pytest
import torch

from diffusion_course.data.toy import toy_density
from diffusion_course.metrics import grid_kl, histogram_grid
from diffusion_course.models.registry import build_model
from diffusion_course.models.score import ScoreConfig, ScoreModel
from diffusion_course.train.config import load_config
from diffusion_course.train.loop import train


@pytest.mark.parametrize("name", ["score_toy2d", "score_toy2d_ssm", "score_digits_ve",
                                  "score_digits_vp"])
def test_shipped_configs_build(name):
    cfg = load_config(f"configs/{name}.yaml")
    shape = (1, 8, 8) if "digits" in name else (2,)
    model = build_model(cfg.model_name, cfg.model, shape)
    assert isinstance(model, ScoreModel)


@pytest.mark.parametrize("key,value,match", [
    ("model.sigma_min", 20.0, "sigma_min"), ("model.sde", "cosine", "model.sde"),
    ("model.snr", -0.5, "model.snr"), ("model.nfe", 0, "model.nfe"),
    ("model.levels", 1, "model.levels"), ("model.loss", "ism", "model.loss"),
])
def test_config_errors_name_the_key(key, value, match):
    with pytest.raises(ValueError, match=match):
        load_config("configs/score_toy2d.yaml", [f"{key}={value}"])


def test_ncsnv2_output_is_the_network_over_sigma():
    torch.manual_seed(0)
    a = ScoreModel(ScoreConfig(output="ncsnv2", width=16, depth=1, emb_dim=8), (2,))
    b = ScoreModel(ScoreConfig(output="score", width=16, depth=1, emb_dim=8), (2,))
    b.load_state_dict(a.state_dict())
    x, t = torch.randn(5, 2), torch.rand(5)
    sigma = a.sde.sigma(t.double()).float()[:, None]
    torch.testing.assert_close(a(x, t), b(x, t) / sigma)


@pytest.mark.parametrize("loss", ["dsm", "ssm"])
def test_a_few_steps_through_the_train_loop_lower_the_loss(tmp_path, loss):
    cfg = load_config("configs/score_toy2d.yaml", [
        "train.steps=60", "train.eval_every=30", "train.checkpoint_every=60",
        "train.progress=false", "train.ema_decay=0.0", f"model.loss={loss}", "model.width=32",
        "model.depth=1", "model.emb_dim=16", f"out_dir={tmp_path}"])
    result = train(cfg)
    first, last = result.records[0][loss], result.records[-1][loss]
    assert last < first, (first, last)
    x = result.model.sample(16, torch.Generator().manual_seed(0), nfe=6)
    assert x.shape == (16, 2) and torch.all(torch.isfinite(x))
    assert (tmp_path / "checkpoint.pt").is_file()


@pytest.mark.slow
@pytest.mark.parametrize("config,sampler,nfe,bound", [("score_toy2d", "ode_heun", 51, 0.25),
                                                       ("score_toy2d_ssm", "annealed_langevin", 501,
                                                        0.45)])
def test_trained_2d_model_reaches_a_small_grid_kl(tmp_path, config, sampler, nfe, bound):
    # Stated bounds: KL(data || model) on a 40 x 40 grid of [-4, 4]^2 (pseudocount 0.5)
    # with 5000 samples after 3000 steps: below 0.25 nats for DSM (ODE sampler), below
    # 0.45 for SSM-VR with annealed Langevin (measured 0.33; the same model gives 0.24 with
    # the PF-ODE, 0.38 with PC; plain one-projection SSM reached only 0.53-0.61).
    # For scale: 5000 exact draws score 0.12 (the histogram's own noise), the untrained
    # network 2.7.
    cfg = load_config(f"configs/{config}.yaml", ["train.steps=3000", "train.ema_decay=0.99",
                                                  "train.progress=false", f"out_dir={tmp_path}"])
    model = train(cfg).model.eval()
    x = model.sample(5000, torch.Generator().manual_seed(1), nfe=nfe, sampler=sampler)
    density = toy_density("eight_gaussians")
    kl = grid_kl(density.log_prob, histogram_grid(x, resolution=40, pseudocount=0.5),
                 resolution=40)
    assert kl < bound, kl
