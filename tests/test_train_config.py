"""Run configs: YAML onto dataclasses, errors that name the dotted key, overrides."""

from pathlib import Path

import pytest
import yaml

from diffusion_course.data import DataConfig
from diffusion_course.models.vae import VAEConfig
from diffusion_course.train.config import (
    TrainConfig,
    build_config,
    load_config,
    parse_overrides,
    to_dict,
)

BASE = {"model": {"name": "vae", "latent_dim": 4, "hidden": [16]},
        "data": {"name": "digits"}, "train": {"steps": 10}, "out_dir": "runs/x"}


def with_(section, **kv):
    raw = {k: (dict(v) if isinstance(v, dict) else v) for k, v in BASE.items()}
    raw[section] = {**raw.get(section, {}), **kv}
    return raw


def test_defaults_and_types_resolve():
    cfg = build_config(BASE)
    assert isinstance(cfg.model, VAEConfig) and cfg.model.hidden == (16,)
    assert isinstance(cfg.data, DataConfig) and isinstance(cfg.train, TrainConfig)
    assert cfg.train.steps == 10 and cfg.train.lr == TrainConfig().lr
    # the resolved dict round-trips through YAML to the same config
    again = build_config(yaml.safe_load(yaml.safe_dump(to_dict(cfg))))
    assert again == cfg


@pytest.mark.parametrize("section,key,value,message", [
    ("train", "stpes", 10, r"train\.stpes: unknown key"),
    ("model", "latent", 3, r"model\.latent: unknown key"),
    ("data", "nmae", "digits", r"data\.nmae: unknown key"),
    ("train", "steps", "ten", r"train\.steps must be an integer"),
    ("train", "steps", 2.5, r"train\.steps must be an integer"),
    ("train", "steps", True, r"train\.steps must be an integer"),
    ("train", "lr", "fast", r"train\.lr must be a number"),
    ("train", "progress", "yes", r"train\.progress must be true or false"),
    ("train", "steps", 0, r"train\.steps must be >= 1"),
    ("train", "lr", -1.0, r"train\.lr must be > 0"),
    ("train", "ema_decay", 1.0, r"train\.ema_decay must be in \[0, 1\)"),
    ("train", "device", "gpu", r"train\.device must be cpu, cuda"),
    ("train", "optimizer", "lion", r"train\.optimizer must be one of"),
    ("model", "latent_dim", 0, r"model\.latent_dim must be >= 1"),
    ("model", "hidden", 16, r"model\.hidden must be a list"),
    ("model", "hidden", [16, "a"], r"model\.hidden\[1\] must be an integer"),
    ("model", "likelihood", "poisson", r"model\.likelihood must be one of"),
    ("data", "name", "cifar", r"data\.name must be one of"),
    ("data", "test_fraction", 1.5, r"data\.test_fraction must be in \(0, 1\)"),
    ("data", "name", "mnist", r"data\.root: mnist needs data\.root"),
])
def test_bad_values_name_the_key(section, key, value, message):
    with pytest.raises(ValueError, match=message):
        build_config(with_(section, **{key: value}))


def test_fid_needs_digits():
    raw = with_("train", fid_samples=100)
    assert build_config(raw).train.fid_samples == 100
    raw["data"] = {"name": "two_moons"}
    with pytest.raises(ValueError, match=r"train\.fid_samples: .* needs data\.name: digits"):
        build_config(raw)


def test_model_name_errors():
    with pytest.raises(ValueError, match=r"model\.name: missing"):
        build_config({"model": {}})
    with pytest.raises(ValueError, match=r"model\.name: .*unknown model 'gan'"):
        build_config({"model": {"name": "gan"}})
    with pytest.raises(ValueError, match=r"model\.name: .*cannot be imported"):
        build_config({"model": {"name": "no_such_pkg.mod:Model"}})
    with pytest.raises(ValueError, match=r"extra: unknown top-level key"):
        build_config({**BASE, "extra": 1})


def test_yaml_exponent_strings_are_floats(tmp_path):
    # PyYAML reads 1e-3 (no dot) as a string; float fields accept it as a number.
    path = tmp_path / "c.yaml"
    path.write_text("model: {name: vae}\ntrain: {lr: 1e-3}\n")
    assert load_config(path).train.lr == pytest.approx(1e-3)


def test_overrides_parse_as_yaml_and_apply(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(BASE))
    cfg = load_config(path, ["train.steps=7", "model.hidden=[8, 8]", "out_dir=elsewhere",
                             "train.ema_decay=0.5"])
    assert cfg.train.steps == 7 and cfg.out_dir == "elsewhere" and cfg.train.ema_decay == 0.5
    assert cfg.model.hidden == (8, 8) and cfg.model.latent_dim == 4
    # a model switched on the command line validates against its own Config
    with pytest.raises(ValueError, match=r"model\.latent_dim: unknown key"):
        load_config(path, ["model.name=hvae"])
    assert parse_overrides(["a.b=null"]) == [("a.b", None)]
    with pytest.raises(ValueError, match="expected KEY=VALUE"):
        parse_overrides(["train.steps"])
    with pytest.raises(ValueError, match=r"train\.setps: unknown key"):
        load_config(path, ["train.setps=3"])
    with pytest.raises(ValueError, match="does not exist"):
        load_config(tmp_path / "missing.yaml")


@pytest.mark.parametrize("path", sorted((Path(__file__).resolve().parent.parent / "configs")
                                        .glob("*vae_*.yaml")), ids=lambda p: p.name)
def test_shipped_vae_configs_validate(path):
    cfg = load_config(path)
    assert cfg.model_name in ("vae", "hvae") and cfg.out_dir.startswith("runs/")
