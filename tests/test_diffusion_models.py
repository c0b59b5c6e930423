"""DDPM and VDM under the shared training contract: configs, loss, evaluate, sample, CLI."""

import math
from pathlib import Path

import pytest
import torch

from diffusion_course.models.diffusion import DDPM, VDM
from diffusion_course.models.registry import build_model
from diffusion_course.train.config import load_config

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
SMALL = {"width": 32, "depth": 1, "channels": (8, 16), "emb_dim": 16}


@pytest.mark.parametrize("shape", [(2,), (1, 8, 8)])
@pytest.mark.parametrize("cls,extra", [(DDPM, {"loss": "simple"}), (DDPM, {"loss": "elbo"}),
                                       (DDPM, {"prediction": "v", "schedule": "cosine"}),
                                       (VDM, {}), (VDM, {"learned_schedule": True})])
def test_contract(cls, extra, shape):
    torch.manual_seed(0)
    cfg = cls.Config(**SMALL, **extra, data_levels=17 if len(shape) == 3 else 0)
    model = build_model("ddpm" if cls is DDPM else "vdm", cfg, shape)
    x = torch.rand(16, *shape) * 2 - 1
    if len(shape) == 3:
        x = torch.round((x + 1) * 8) / 8 - 1          # on the 17 bin centres of [-1, 1]
    loss = model.loss(x)
    assert loss.dim() == 0 and torch.isfinite(loss)
    loss.backward()
    for name, p in model.named_parameters():
        assert p.grad is None or torch.all(torch.isfinite(p.grad)), name
    assert model.last_terms and all(math.isfinite(v) for v in model.last_terms.values())
    metrics = model.evaluate(x)
    for key in ("recon", "prior", "diffusion", "nelbo"):
        assert math.isfinite(metrics[key])
    assert metrics["nelbo"] == pytest.approx(metrics["recon"] + metrics["prior"] + metrics["diffusion"],
                                             rel=1e-5)
    if len(shape) == 3:
        assert metrics["bpd"] == pytest.approx(metrics["nelbo"] / (64 * math.log(2)), rel=1e-6)
        assert metrics["bpd_se"] == pytest.approx(metrics["nelbo_se"] / (64 * math.log(2)), rel=1e-6)
    # The one-sample ELBO's standard error: sd over the batch / sqrt(B), from its mean square.
    sd = math.sqrt((metrics["nelbo_sq"] - metrics["nelbo"] ** 2) * 16 / 15)
    assert metrics["nelbo_se"] == pytest.approx(sd / 4, rel=1e-4) and metrics["nelbo_se"] > 0
    a = model.sample(5, generator=torch.Generator().manual_seed(1), nfe=4, sampler="ddim")
    b = model.sample(5, generator=torch.Generator().manual_seed(1), nfe=4, sampler="ddim")
    assert a.shape == (5, *shape) and torch.all(torch.isfinite(a)) and torch.equal(a, b)


def test_clip_x0_option_is_explicit():
    cfg = DDPM.Config(**SMALL, clip_x0=True, data_range=(-0.5, 0.5))
    model = DDPM(cfg, (2,))
    with torch.no_grad():
        model.net.net.out[-1].bias.fill_(50.0)     # a wild eps prediction
    x = model.sample(20, generator=torch.Generator().manual_seed(0), nfe=3, sampler="ddim")
    assert x.abs().max() <= 0.5


def test_batch_of_wrong_shape_is_rejected():
    model = DDPM(DDPM.Config(**SMALL), (2,))
    with pytest.raises(ValueError, match="batch"):
        model.loss(torch.zeros(4, 3))


@pytest.mark.parametrize("key,value", [("model.T", "1"), ("model.nfe", "-1"),
                                       ("model.data_levels", "1"), ("model.schedule", "quadratic")])
def test_config_errors_name_the_key(key, value):
    with pytest.raises(ValueError, match=key.replace(".", r"\.")):
        load_config(CONFIGS / "ddpm_toy2d.yaml", [f"{key}={value}"])


def test_vdm_config_errors_name_the_key():
    with pytest.raises(ValueError, match=r"model\.gamma_min"):
        load_config(CONFIGS / "vdm_digits.yaml", ["model.gamma_min=-40"])


@pytest.mark.parametrize("name", ["ddpm_toy2d", "ddpm_digits", "vdm_digits"])
def test_shipped_configs_build(name):
    cfg = load_config(CONFIGS / f"{name}.yaml")
    shape = (2,) if "toy" in name else (1, 8, 8)
    model = build_model(cfg.model_name, cfg.model, shape)
    assert isinstance(model, DDPM if name.startswith("ddpm") else VDM)


def test_train_and_sample_through_the_shared_scripts(tmp_path):
    from diffusion_course.train.cli import main as train_main
    from diffusion_course.train.sample import main as sample_main

    out = tmp_path / "run"
    rc = train_main(["--config", str(CONFIGS / "ddpm_toy2d.yaml"), "--set", "train.steps=4",
                     "--set", "train.eval_every=2", "--set", f"out_dir={out}",
                     "--set", "model.width=16", "--set", "train.progress=false",
                     "--set", "data.num_train=64", "--set", "data.num_test=32"])
    assert rc in (0, None) and (out / "checkpoint.pt").is_file() and (out / "metrics.json").is_file()
    rc = sample_main(["--checkpoint", str(out / "checkpoint.pt"), "--num", "8",
                      "--out", str(tmp_path / "s.pt")])
    assert rc in (0, None)
    samples = torch.load(tmp_path / "s.pt")
    samples = samples["samples"] if isinstance(samples, dict) else samples
    assert samples.shape == (8, 2) and torch.all(torch.isfinite(samples))


def test_evaluate_model_pools_the_standard_error_over_chunks():
    # Fixed per-example values v: chunked means and mean squares must give the whole
    # set's mean and sd / sqrt(n), whatever the chunk sizes.
    from diffusion_course.train import evaluate_model

    v = torch.linspace(-50.0, 130.0, 37, dtype=torch.float64) ** 1.0
    v = v + 7 * torch.sin(torch.arange(37, dtype=torch.float64))

    class Stub(torch.nn.Module):
        def evaluate(self, chunk):
            x = v[chunk.long()]
            return {"nelbo": float(x.mean()), "nelbo_sq": float((x * x).mean()),
                    "nelbo_se": -1.0, "other": 1.0}

    out = evaluate_model(Stub(), torch.arange(37.0), batch_size=10)
    assert out["nelbo"] == pytest.approx(float(v.mean()), rel=1e-12)
    assert out["nelbo_se"] == pytest.approx(float(v.std() / math.sqrt(37)), rel=1e-9)
    assert "nelbo_sq" not in out and out["other"] == 1.0
