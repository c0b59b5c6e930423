"""The EBM through the shared training contract: configs, loop, resume, stop on explosion, sampling."""

import math
import warnings
from pathlib import Path

import pytest
import torch

from diffusion_course.train import NonFiniteLossError, load_checkpoint, load_config, train
from diffusion_course.train.sample import load_trained
from diffusion_course.train.sample import main as sample_main

CONFIGS = Path(__file__).resolve().parent.parent / "configs"


def _cfg(tmp_path, name="ebm_toy2d.yaml", *overrides):
    return load_config(CONFIGS / name, [f"out_dir={tmp_path / 'run'}", "train.progress=false",
                                        *overrides])


def test_few_hundred_cd_steps_reduce_the_grid_kl_markedly(tmp_path):
    # The fast-tier check of the 8-Gaussians run: KL(true || model) on the grid after 300 steps
    # of the committed config is below half its value at initialization (about 1.33 nats for
    # the nearly flat initial energy). Over train.seed = 1..10 the ratio was 0.30 to 0.36; with
    # a planted bug (chains sampling exp(-f) instead of exp(f)) the energies explode and the
    # run stops with NonFiniteLossError within 50 steps.
    cfg = _cfg(tmp_path, "ebm_toy2d.yaml", "train.steps=300", "train.eval_every=300",
               "train.checkpoint_every=300", "model.grid_resolution=100")
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # no divergence, no explosion
        result = train(cfg)
    first, last = result.records[0]["grid_kl"], result.records[-1]["grid_kl"]
    assert first > 1.0
    assert last < 0.5 * first, (first, last)
    assert (tmp_path / "run" / "metrics.csv").is_file() and (tmp_path / "run" / "curve.png").is_file()


def test_resume_continues_bit_identically(tmp_path):
    small = ["model.hidden=[16]", "model.mcmc_steps=3", "model.buffer_size=64", "train.batch_size=32",
             "train.eval_every=5", "train.checkpoint_every=5", "model.grid_resolution=20"]
    straight = train(_cfg(tmp_path / "a", "ebm_toy2d.yaml", "train.steps=10", *small))
    train(_cfg(tmp_path / "b", "ebm_toy2d.yaml", "train.steps=5", *small))
    resumed = train(_cfg(tmp_path / "b", "ebm_toy2d.yaml", "train.steps=10", *small), resume=True)
    for (k, a), b in zip(straight.model.state_dict().items(), resumed.model.state_dict().values()):
        assert torch.equal(a, b), k  # weights, EMA and the replay buffer of persistent chains


def test_exploding_energies_stop_the_run_and_keep_the_last_good_checkpoint(tmp_path):
    # A tight max_energy makes the energies "explode" within a few dozen steps: the loss becomes
    # +inf, the loop stops before applying the step and the checkpoint on disk stays good.
    cfg = _cfg(tmp_path, "ebm_toy2d.yaml", "train.steps=300", "train.checkpoint_every=5",
               "train.eval_every=5", "model.max_energy=3.0", "model.hidden=[32]",
               "model.grid_resolution=20", "train.ema_decay=0.0")
    with pytest.warns(RuntimeWarning, match=r"model\.max_energy"):
        with pytest.raises(NonFiniteLossError, match="last good checkpoint"):
            train(cfg)
    ckpt = load_checkpoint(tmp_path / "run" / "checkpoint.pt")
    assert 0 < ckpt["step"] < 300
    assert all(torch.isfinite(v).all() for v in ckpt["model"].values() if v.is_floating_point())
    model, _ = load_trained(tmp_path / "run" / "checkpoint.pt")
    x = torch.randn(64, 2)
    assert model.log_prob_unnormalized(x).abs().max() <= 3.0 + 50.0  # finite and moderate


def test_sample_script_writes_samples_of_a_trained_run(tmp_path):
    cfg = _cfg(tmp_path, "ebm_toy2d.yaml", "train.steps=5", "train.eval_every=5",
               "model.hidden=[16]", "model.grid_resolution=20", "model.sample_steps=20")
    train(cfg)
    ckpt = tmp_path / "run" / "checkpoint.pt"
    assert sample_main(["--checkpoint", str(ckpt), "--num", "50", "--out", str(tmp_path / "s.pt")]) == 0
    samples = torch.load(tmp_path / "s.pt")
    assert samples.shape == (50, 2) and torch.isfinite(samples).all()
    assert sample_main(["--checkpoint", str(ckpt), "--num", "50", "--out", str(tmp_path / "s.png")]) == 0
    assert (tmp_path / "s.png").stat().st_size > 0


@pytest.mark.parametrize("overrides", [
    ["data.name=two_moons", "model.grid_reference=two_moons", "train.lr=1e-3", "model.energy_reg=0.01"],
    ["data.name=checkerboard", "model.grid_reference=checkerboard"],
    ["data.name=pinwheel", "model.grid_reference=null", "train.lr=1e-3", "model.energy_reg=0.01"],
    ["model.sampler=mala", "model.step_size=0.05"],
    ["model.sampler=mh", "model.step_size=0.3"],
])
def test_every_documented_toy_variant_runs(tmp_path, overrides):
    cfg = _cfg(tmp_path, "ebm_toy2d.yaml", "train.steps=3", "train.eval_every=3",
               "model.hidden=[16]", "model.grid_resolution=20", "train.eval_size=200", *overrides)
    rec = train(cfg).records[-1]
    assert math.isfinite(rec["grid_nll"])
    assert ("grid_kl" in rec) == bool(cfg.model.grid_reference)


def test_digits_config_runs_and_keeps_images_in_range(tmp_path):
    cfg = _cfg(tmp_path, "ebm_digits.yaml", "train.steps=3", "train.eval_every=3",
               "train.fid_samples=0", "model.sample_steps=5", "model.hidden=[32]", "model.mcmc_steps=2")
    result = train(cfg)
    samples = result.model.sample(8, generator=torch.Generator().manual_seed(0))
    assert samples.shape == (8, 1, 8, 8)
    assert samples.min() >= 0.0 and samples.max() <= 1.0


def test_config_errors_name_the_dotted_key(tmp_path):
    with pytest.raises(ValueError, match=r"model\.sampler"):
        _cfg(tmp_path, "ebm_toy2d.yaml", "model.sampler=gibbs")
    with pytest.raises(ValueError, match=r"model\.reinit_prob"):
        _cfg(tmp_path, "ebm_toy2d.yaml", "model.reinit_prob=2.0")
    with pytest.raises(ValueError, match=r"model\.buffer_sz"):
        _cfg(tmp_path, "ebm_toy2d.yaml", "model.buffer_sz=3")


@pytest.mark.slow
def test_eight_gaussians_reach_grid_kl_below_0_15(tmp_path):
    # The committed config as is: 1500 CD steps with persistent ULA negatives, EMA weights
    # evaluated on the 180 x 180 grid over [-4, 4]^2 (about 2 min on one idle core). Final KL
    # for train.seed 0..4: 0.066, 0.080, 0.114, 0.052, 0.079 (benchmarks/ebm.md; the
    # median of the last 5 evaluations: 0.101, 0.126, 0.114, 0.071, 0.084).
    result = train(_cfg(tmp_path, "ebm_toy2d.yaml"))
    kl = [r["grid_kl"] for r in result.records]
    assert kl[-1] < 0.15, kl
