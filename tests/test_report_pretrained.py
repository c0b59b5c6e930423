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


def test_sample_command_takes_a_shipped_model(tmp_path):
    from diffusion_course.train.sample import main as sample_main

    name = pretrained.names()[0]
    out = tmp_path / "s.pt"
    assert sample_main(["--pretrained", name, "--num", "5", "--out", str(out)]) == 0
    assert torch.load(out, weights_only=True).shape[0] == 5
    assert sample_main(["--pretrained", "no_such_model", "--out", str(tmp_path / "x.pt")]) == 2
