"""Run configuration: YAML files mapped onto dataclasses, validated on load.

A run config has four sections::

    model:   {name: vae, <fields of VAE.Config>}
    data:    {name: digits, <fields of DataConfig>}
    train:   {steps: 2000, batch_size: 128, lr: 1e-3, ...}   # TrainConfig
    out_dir: runs/vae_digits

Every section is a dataclass; YAML only overrides its defaults. Unknown keys,
wrong types and out-of-range values raise ``ValueError`` naming the dotted key
(``train.lr``). Range checks live in each dataclass's ``__post_init__``, whose
messages start with the field name; the loader prefixes the section, so a
model author writes ``raise ValueError(f"latent_dim must be >= 1, got {v}")``
and the user reads ``model.latent_dim must be >= 1, got 0``.

This file is about parsing and validation only; the loop is in ``loop.py``.
"""

from __future__ import annotations

import dataclasses
import re
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

from diffusion_course.data import DataConfig
from diffusion_course.errors import check_at_least, read_yaml, unknown_key
from diffusion_course.models.registry import resolve_model

__all__ = [
    "TrainConfig",
    "RunConfig",
    "from_dict",
    "build_config",
    "load_config",
    "parse_overrides",
    "apply_overrides",
    "to_dict",
]

_DEVICE = re.compile(r"^(cpu|cuda(:\d+)?|mps)$")


# ----------------------------------------------------------------------------
# Sections
# ----------------------------------------------------------------------------
@dataclass
class TrainConfig:
    """Settings of the one training loop (``diffusion_course.train.loop``).

    ``batch_size`` is the *global* batch: under ``torchrun`` each of the W
    processes takes ``batch_size / W`` rows of the same global batch.
    ``eval_every`` / ``checkpoint_every`` count optimizer steps.
    ``eval_size = 0`` evaluates on the whole test split. ``fid_samples > 0``
    adds the Fréchet digits distance (``diffusion_course.fid``) of that many
    model samples to every evaluation (digits data only). ``ema_decay > 0``
    keeps an exponential moving average of the weights, used for evaluation,
    sampling and saved in the checkpoint (``torch.optim.swa_utils.AveragedModel``).
    ``grad_clip = 0`` disables clipping.

    Learning rate (``torch.optim.lr_scheduler``): a linear warm-up from
    ``lr / warmup_steps`` to ``lr`` over ``warmup_steps`` steps, then
    ``lr_schedule``: ``constant``, or ``cosine`` / ``linear`` decay to
    ``lr * lr_final_ratio`` at ``steps``.

    Divergence (``diffusion_course.train.divergence``): the run stops when the
    training loss stays above ``divergence_sigmas`` running standard deviations
    of its running mean for ``divergence_patience`` consecutive steps
    (``divergence_sigmas = 0`` disables the check; NaN/inf always stop it).
    ``keep_checkpoints`` is how many checkpoints are kept in ``out_dir``
    (``checkpoint.pt`` the newest, ``checkpoint.1.pt`` the one before, ...).
    """

    steps: int = 1000
    batch_size: int = 64
    lr: float = 1e-3
    seed: int = 0
    eval_every: int = 100
    checkpoint_every: int = 500
    device: str = "cpu"
    optimizer: Literal["adam", "adamw", "sgd"] = "adam"
    weight_decay: float = 0.0
    warmup_steps: int = 0
    lr_schedule: Literal["constant", "cosine", "linear"] = "constant"
    lr_final_ratio: float = 0.0
    grad_clip: float = 0.0
    ema_decay: float = 0.0
    eval_size: int = 0
    eval_batch_size: int = 512
    fid_samples: int = 0
    progress: bool = True
    divergence_sigmas: float = 10.0
    divergence_patience: int = 5
    keep_checkpoints: int = 2

    def __post_init__(self) -> None:
        check_at_least(self, 1, "steps", "batch_size", "eval_every", "checkpoint_every",
                       "eval_batch_size", "divergence_patience", "keep_checkpoints")
        check_at_least(self, 0, "warmup_steps", "eval_size", "fid_samples")
        if not self.lr > 0:
            raise ValueError(f"lr must be > 0, got {self.lr}")
        check_at_least(self, 0, "weight_decay", "grad_clip")
        if self.divergence_sigmas < 0:
            raise ValueError(f"divergence_sigmas must be >= 0 (0: off), got {self.divergence_sigmas}")
        if not 0.0 <= self.lr_final_ratio <= 1.0:
            raise ValueError(f"lr_final_ratio must be in [0, 1], got {self.lr_final_ratio}")
        if not 0.0 <= self.ema_decay < 1.0:
            raise ValueError(f"ema_decay must be in [0, 1), got {self.ema_decay}")
        if not _DEVICE.match(self.device):
            raise ValueError(f"device must be cpu, cuda, cuda:N or mps, got {self.device!r}")
        if self.fid_samples == 1:
            raise ValueError("fid_samples must be 0 (off) or >= 2, got 1")


@dataclass
class RunConfig:
    """A whole run: the model's name and config, data, training, output folder."""

    model_name: str
    model: Any
    data: DataConfig = field(default_factory=DataConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    out_dir: str = "runs/default"


# ----------------------------------------------------------------------------
# Typed dataclass construction
# ----------------------------------------------------------------------------
def _coerce(value: Any, tp: Any, key: str) -> Any:
    """Check ``value`` against the annotation ``tp``; return it (converted)."""
    origin = typing.get_origin(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, key)
            except ValueError as err:
                errors.append(str(err))
        raise ValueError(errors[0] if errors else f"{key}: bad value {value!r}")
    if origin is Literal:
        choices = typing.get_args(tp)
        if value not in choices:
            raise ValueError(f"{key} must be one of {list(choices)}, got {value!r}")
        return value
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"{key} must be a list, got {type(value).__name__} {value!r}")
        args = typing.get_args(tp)
        item = args[0] if args else Any
        out = [_coerce(v, item, f"{key}[{i}]") for i, v in enumerate(value)]
        return tuple(out) if origin is tuple else out
    if tp is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{key} must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{key} must be an integer, got {type(value).__name__} {value!r}")
        return value
    if tp is float:
        # PyYAML (YAML 1.1) reads "1e-3" as a string; accept numeric strings here.
        if isinstance(value, str):
            try:
                value = float(value)
            except ValueError:
                raise ValueError(f"{key} must be a number, got {value!r}") from None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{key} must be a number, got {type(value).__name__} {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ValueError(f"{key} must be a string, got {type(value).__name__} {value!r}")
        return value
    raise ValueError(f"{key}: unsupported field type {tp!r}")


def from_dict(cls: type, values: dict | None, prefix: str) -> Any:
    """Build the dataclass ``cls`` from ``values``; errors name ``prefix.key``.

    Unknown keys, wrong types (from the annotations) and the range checks of
    ``cls.__post_init__`` all raise ``ValueError`` with the dotted key.
    """
    values = {} if values is None else values
    if not isinstance(values, dict):
        raise ValueError(f"{prefix} must be a mapping, got {type(values).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(values) - names)
    if unknown:
        raise unknown_key(prefix, unknown[0], names)
    kwargs = {k: _coerce(v, hints[k], f"{prefix}.{k}") for k, v in values.items()}
    try:
        return cls(**kwargs)
    except ValueError as err:
        raise ValueError(f"{prefix}.{err}") from None


def to_dict(cfg: RunConfig) -> dict:
    """The resolved config as plain YAML-able data (tuples become lists)."""

    def plain(obj: Any) -> Any:
        if dataclasses.is_dataclass(obj):
            return {f.name: plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
        if isinstance(obj, (list, tuple)):
            return [plain(v) for v in obj]
        return obj

    return {
        "model": {"name": cfg.model_name, **plain(cfg.model)},
        "data": plain(cfg.data),
        "train": plain(cfg.train),
        "out_dir": cfg.out_dir,
    }


# ----------------------------------------------------------------------------
# Overrides and loading
# ----------------------------------------------------------------------------
def parse_overrides(items: list[str] | None) -> list[tuple[str, Any]]:
    """``["train.steps=100", "model.hidden=[64,64]"]`` -> ``[(key, value)]``.

    Values are parsed as YAML, so ``100`` is an int, ``null`` is None and
    ``[64, 64]`` a list.
    """
    out = []
    for item in items or []:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--set {item!r}: expected KEY=VALUE, e.g. train.steps=100")
        out.append((key.strip(), yaml.safe_load(raw) if raw.strip() else None))
    return out


def apply_overrides(raw: dict, overrides: list[tuple[str, Any]]) -> dict:
    """Return a copy of the raw config dict with dotted-key overrides applied."""
    raw = {k: (dict(v) if isinstance(v, dict) else v) for k, v in raw.items()}
    for key, value in overrides:
        parts = key.split(".")
        if len(parts) == 1:
            raw[parts[0]] = value
        elif len(parts) == 2:
            section = raw.setdefault(parts[0], {})
            if not isinstance(section, dict):
                raise ValueError(f"{parts[0]} must be a mapping to set {key}")
            section[parts[1]] = value
        else:
            raise ValueError(f"--set {key}: keys are SECTION.FIELD or a top-level name")
    return raw


def build_config(raw: dict) -> RunConfig:
    """Validate a raw config dict (as read from YAML) into a ``RunConfig``."""
    if not isinstance(raw, dict):
        raise ValueError(f"config must be a mapping, got {type(raw).__name__}")
    unknown = sorted(set(raw) - {"model", "data", "train", "out_dir"})
    if unknown:
        raise unknown_key("", unknown[0], ["model", "data", "train", "out_dir"], "top-level key")
    model_raw = dict(raw.get("model") or {})
    if "name" not in model_raw:
        raise ValueError("model.name: missing (a registry key such as vae, or module:Class)")
    name = model_raw.pop("name")
    if not isinstance(name, str):
        raise ValueError(f"model.name must be a string, got {name!r}")
    try:
        model_cls = resolve_model(name)
    except (KeyError, ImportError, AttributeError) as err:
        raise ValueError(f"model.name: {err}") from None
    model_cfg = from_dict(model_cls.Config, model_raw, "model")
    out_dir = raw.get("out_dir", f"runs/{name.split(':')[-1].lower()}")
    if not isinstance(out_dir, str):
        raise ValueError(f"out_dir must be a string, got {out_dir!r}")
    data = from_dict(DataConfig, raw.get("data"), "data")
    train = from_dict(TrainConfig, raw.get("train"), "train")
    if train.fid_samples and data.name != "digits":
        raise ValueError(f"train.fid_samples: the Fréchet digits distance needs data.name: "
                         f"digits, not {data.name} (set train.fid_samples: 0)")
    return RunConfig(model_name=name, model=model_cfg, data=data, train=train, out_dir=out_dir)


def load_config(path: str | Path | None = None, overrides: list[str] | None = None,
                raw: dict | None = None) -> RunConfig:
    """Read a YAML file (or take ``raw``), apply ``--set`` overrides, validate.

    ``overrides`` are strings ``"section.key=value"``.
    """
    if path is not None:
        raw = read_yaml(path, "config file")
    raw = apply_overrides(raw or {}, parse_overrides(overrides))
    return build_config(raw)
