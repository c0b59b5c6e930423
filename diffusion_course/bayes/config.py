"""Worked-problem configs: a dataclass per problem, YAML and ``--set`` only override it.

Unknown keys, wrong types and out-of-range values are ``ValueError``s that
name the key. Range checks live in each config's ``__post_init__``.
"""

from __future__ import annotations

import dataclasses
import typing
from pathlib import Path

import yaml


def _coerce(name: str, value, annotation):
    """Check (and gently convert) ``value`` to the field's declared type."""
    kind = typing.get_origin(annotation) or annotation
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if kind is tuple:
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"{name} must be a list, got {value!r}")
        inner = typing.get_args(annotation)
        if inner and inner[-1] is not Ellipsis and len(inner) != len(value):
            raise ValueError(f"{name} must have {len(inner)} entries, got {len(value)}")
        item_type = inner[0] if inner else object
        return tuple(_coerce(f"{name}[{i}]", v, item_type) for i, v in enumerate(value))
    if kind in (int, float, str, bool):
        if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
            raise ValueError(f"{name} must be of type {kind.__name__}, got {value!r}")
    return value


def from_dict(cls, values: dict):
    """Build config ``cls`` from ``values``; unknown keys and wrong types name the key."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - names)
    if unknown:
        raise ValueError(f"unknown config key(s) for {cls.__name__}: {', '.join(unknown)}")
    return cls(**{k: _coerce(k, v, hints[k]) for k, v in values.items()})


def parse_overrides(items: list[str]) -> dict:
    """``["key=value", ...]`` -> dict, values parsed as YAML scalars or lists."""
    out = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"override {item!r} must look like key=value")
        key, text = item.split("=", 1)
        out[key.strip()] = yaml.safe_load(text)
    return out


def load_yaml(path: str | Path) -> dict:
    """Read a YAML mapping; the file's ``problem`` key selects the worked problem."""
    with open(path) as fh:
        values = yaml.safe_load(fh) or {}
    if not isinstance(values, dict):
        raise ValueError(f"config {path} must be a mapping, got {type(values).__name__}")
    return values


def check_positive_int(name: str, value: int, minimum: int = 1) -> None:
    """``ValueError`` naming ``name`` unless ``value`` is an int ``>= minimum``."""
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")


def check_positive(name: str, value: float, allow_zero: bool = False) -> None:
    """``ValueError`` naming ``name`` unless ``value > 0`` (or ``>= 0``)."""
    if not (value > 0 or (allow_zero and value == 0)):
        raise ValueError(f"{name} must be {'>= 0' if allow_zero else '> 0'}, got {value!r}")


__all__ = ["from_dict", "parse_overrides", "load_yaml", "check_positive_int", "check_positive"]
