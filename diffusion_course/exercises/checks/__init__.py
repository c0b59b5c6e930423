"""The checkers, one module per exercise, registered per step and tier.

``@check("langevin.1", "exact")`` registers a function ``fn(ctx)``; a step may
have several checkers in several tiers, run in the order of ``TIERS``.
"""

from __future__ import annotations

import importlib

from ..runner import TIERS, Check

REGISTRY: dict[str, list[Check]] = {}


def check(step: str, tier: str):
    """Register ``fn(ctx)`` as a checker of ``step`` in ``tier``."""
    if tier not in TIERS:
        raise ValueError(f"tier must be one of {TIERS}, got {tier!r}")

    def register(fn):
        REGISTRY.setdefault(step, []).append(Check(step, tier, fn, fn.__name__))
        return fn

    return register


def checks_for(step: str, tiers) -> list[Check]:
    """The checkers of ``step`` in ``tiers``, cheapest tier first."""
    exercise = step.split(".")[0]
    importlib.import_module(f"{__name__}.{exercise}")
    found = [c for c in REGISTRY.get(step, []) if c.tier in tiers]
    return sorted(found, key=lambda c: TIERS.index(c.tier))


__all__ = ["check", "checks_for", "REGISTRY"]
