"""Divergence beyond NaN: a finite loss that leaves its running band stops the run (exit 3)."""

import math
import os
import re

import pytest
import torch
import yaml

from diffusion_course.errors import EXIT_DIVERGED
from diffusion_course.train import LossOutOfBandError, build_config, load_checkpoint, train
from diffusion_course.train.cli import main as train_main
from diffusion_course.train.divergence import LossBand


def test_band_ignores_noise_and_progress_and_trips_on_a_jump():
    g = torch.Generator().manual_seed(int(os.environ.get("DC_SEED_OFFSET", "0")))
    band = LossBand(sigmas=10, patience=5)
    # 2000 steps of a falling loss with unit Gaussian noise: a 10-sd excursion has
    # probability ~1e-23 per step, so no trip is expected at all
    for s, e in enumerate(torch.randn(2000, generator=g).tolist()):
        assert not band.update(100.0 * math.exp(-s / 300) + e), s
    # a loss that stays 10x higher: out of band at once, a stop after `patience` steps
    trips = [band.update(1000.0) for _ in range(5)]
    assert trips == [False, False, False, False, True]
    # one spike is forgiven: the streak restarts at the next in-band step
    band = LossBand(sigmas=10, patience=3)
    for x in [5.0, 5.1, 4.9, 1e6, 5.0, 1e6, 5.0]:
        assert not band.update(x)
    assert LossBand(sigmas=0).update(1e30) is False  # 0 disables the check


def test_band_state_round_trips():
    a, b = LossBand(), LossBand()
    for x in [3.0, 2.5, 2.7, 2.2]:
        a.update(x)
    b.load_state_dict(a.state_dict())
    assert a.upper() == b.upper() and a.update(50.0) == b.update(50.0)


def _adam_lr1(tmp_path):
    # Adam at lr 1.0 (1000x the config's 1e-3): the VAE's loss jumps from ~44 nats
    # to ~1e8 at step 1 and settles near 210 nats (a collapsed decoder) -- finite,
    # so the NaN check alone let this run finish with exit 0.
    return {"model": {"name": "vae", "latent_dim": 8, "hidden": [64, 64], "iwae_k": 4},
            "data": {"name": "digits", "binarize": True},
            "train": {"steps": 60, "batch_size": 64, "optimizer": "adam", "lr": 1.0,
                      "eval_every": 30, "eval_size": 64, "progress": False},
            "out_dir": str(tmp_path / "run")}


def test_vae_adam_lr_1_stops_with_exit_code_3(tmp_path, capsys):
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(_adam_lr1(tmp_path)))
    assert train_main(["--config", str(path)]) == EXIT_DIVERGED == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "training loss diverged at step" in err[0], err
    assert "above the band" in err[0] and "Lower train.lr" in err[0]


def test_divergence_keeps_the_checkpoint_from_before(tmp_path):
    # Adam warming up toward lr 1.0 over 200 steps: fine at first, the loss leaves its
    # band once the lr has grown tenfold past where it was stable (near step 60 here)
    raw = _adam_lr1(tmp_path)
    raw["train"].update(steps=200, warmup_steps=200, checkpoint_every=2, eval_every=100)
    with pytest.raises(LossOutOfBandError) as stop:
        train(build_config(raw))
    found = re.search(r"diverged at step (\d+).*last good checkpoint .* \(step (\d+)\) is kept",
                      str(stop.value))
    assert found, str(stop.value)
    stopped, kept = int(found.group(1)), int(found.group(2))
    first_bad = stopped - 4  # patience 5: the streak began four steps before the stop
    # a checkpoint is written only after its weights gave an in-band loss: the newest
    # one on disk is from before the first out-of-band step, and at most 2 steps before
    assert first_bad - 2 <= kept < first_bad
    ck = load_checkpoint(tmp_path / "run" / "checkpoint.pt", training=True)
    assert ck["step"] == kept and all(torch.isfinite(v).all() for v in ck["model"].values())
