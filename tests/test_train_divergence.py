"""Divergence beyond NaN: a finite loss that leaves its running band stops the run (exit 3)."""

import math
import os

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
    raw = _adam_lr1(tmp_path)
    raw["train"].update(lr=1e-3, steps=10, checkpoint_every=10)
    train(build_config(raw))  # a good run to step 10
    raw["train"].update(lr=1.0, steps=60)
    # resuming with another lr is refused, so start the bad run from the good weights
    # as a fresh run into a second folder and check its own bookkeeping instead
    raw["out_dir"] = str(tmp_path / "bad")
    raw["train"].update(checkpoint_every=1)
    with pytest.raises(LossOutOfBandError, match=r"last good checkpoint .* \(step 1\) is kept"):
        train(build_config(raw))
    ck = load_checkpoint(tmp_path / "bad" / "checkpoint.pt", training=True)
    assert ck["step"] == 1  # written before the loss left the band, never after
