"""The small models shipped in the package load, sample, and reproduce their recorded metric;
a chapter still trains its own model where none is shipped."""

from __future__ import annotations

import math

import pytest
import torch

from diffusion_course import pretrained
from diffusion_course.demo.chapters import chapter
from diffusion_course.demo.report import run_chapter


@pytest.mark.parametrize("name", pretrained.names())
def test_shipped_model_loads_samples_and_matches_its_metric(name):
    model, cfg = pretrained.load(name)
    meta = pretrained.info(name)
    assert meta["name"] == name and meta["steps"] > 0
    assert pretrained.path(name).stat().st_size < 8 * 2 ** 20          # a few MB at most
    with torch.no_grad():
        x = model.sample(8, generator=torch.Generator().manual_seed(0))
    shape = torch.load(pretrained.path(name), weights_only=True)["data_shape"]
    assert tuple(x.shape) == (8, *shape)
    assert torch.isfinite(x).all()
    # Same data, same seed: the metric is recomputed exactly up to float rounding across
    # machines (BLAS summation order), far below the differences a wrong model makes.
    value = pretrained.metric(name, model, cfg)
    assert math.isclose(value, meta["value"], rel_tol=1e-4, abs_tol=1e-4), (value, meta["value"])
    # A planted change to the weights moves the metric beyond that tolerance.
    with torch.no_grad():
        for p in model.parameters():
            p.mul_(0.5)
    moved = pretrained.metric(name, model, cfg)
    assert not math.isclose(moved, meta["value"], rel_tol=1e-2, abs_tol=1e-2)


def test_unknown_name_is_a_clear_error():
    with pytest.raises(ValueError, match="pretrained: expected one of"):
        pretrained.path("no_such_model")


def test_chapter_trains_its_own_model_where_none_is_shipped(tmp_path, monkeypatch):
    monkeypatch.setattr(pretrained, "names", lambda: [])
    res = run_chapter(chapter("vae"), tmp_path, budget="tiny", strict=True)
    assert any("trained here for" in t for t in res.text)
    assert (tmp_path / "vae" / "vae.png").exists()


def test_the_digits_vdm_is_shipped_and_named_by_its_short_name():
    assert "vdm_digits" in pretrained.names()
    assert pretrained.resolve("vdm") == "vdm_digits" == pretrained.resolve("vdm_digits")
    meta = pretrained.info("vdm")
    assert meta["config"]["model"]["name"] == "vdm" and meta["metric"] == "bpd"
    # Its learned schedule moved away from the line it started on (the ELBO trains its ends).
    model, _ = pretrained.load("vdm")
    with torch.no_grad():
        g0 = float(model.schedule.gamma(torch.tensor([0.0])))
    assert abs(g0 - meta["config"]["model"]["gamma_min"]) > 1.0
    with pytest.raises(ValueError, match="pretrained: expected one of"):
        pretrained.resolve("vd")


@pytest.mark.parametrize("name", ["vdm", "ddpm_digits"])
def test_sample_command_takes_a_shipped_model(tmp_path, name):
    from diffusion_course.train.sample import main as sample_main

    out = tmp_path / "s.pt"
    assert sample_main(["--pretrained", name, "--num", "5", "--out", str(out)]) == 0
    x = torch.load(out, weights_only=True)
    assert x.shape == (5, 1, 8, 8) and torch.isfinite(x).all()
    assert sample_main(["--pretrained", "no_such_model", "--out", str(tmp_path / "x.pt")]) == 2
