"""The exercise catalog: ``catalog.yaml`` read into records, checked against the library.

The catalog orders the exercises as the course does, titles each step and
gives its hint and equation; which module holds a step is read from the
library's regions, so the catalog cannot point at code that is not there.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import yaml

from .regions import Region, library_regions

CATALOG = Path(__file__).with_name("catalog.yaml")


@dataclass(frozen=True)
class Step:
    """One step: ``id`` ``<exercise>.<k>``, its module, region, title, hint, equation and reading."""

    id: str
    number: int
    title: str
    hint: str
    equation: str
    reading: str
    module: str
    region: Region


@dataclass(frozen=True)
class Exercise:
    """One exercise: its steps in order, the course section it follows, and a summary."""

    id: str
    title: str
    section: str
    summary: str
    steps: tuple[Step, ...]

    @property
    def modules(self) -> list[str]:
        return list(dict.fromkeys(s.module for s in self.steps))

    def step(self, k: int) -> Step:
        for s in self.steps:
            if s.number == k:
                return s
        raise KeyError(f"exercise {self.id} has no step {k} (steps 1..{len(self.steps)})")


@lru_cache(maxsize=1)
def load() -> dict[str, Exercise]:
    """All exercises in course order, ``id -> Exercise``; raises ``ValueError`` on a mismatch."""
    raw = yaml.safe_load(CATALOG.read_text(encoding="utf-8"))
    regions = library_regions()
    out: dict[str, Exercise] = {}
    for ex in raw["exercises"]:
        steps = []
        for k, st in enumerate(ex["steps"], start=1):
            sid = f"{ex['id']}.{k}"
            if sid not in regions:
                raise ValueError(f"catalog.yaml: step {sid} has no region in the library")
            module, region = regions[sid]
            steps.append(Step(sid, k, st["title"], st["hint"].strip(), st.get("equation", ""),
                              st.get("reading", ""), module, region))
        if not 2 <= len(steps) <= 6:
            raise ValueError(f"catalog.yaml: exercise {ex['id']} has {len(steps)} steps (2-6)")
        out[ex["id"]] = Exercise(ex["id"], ex["title"], ex["section"], ex.get("summary", "").strip(),
                                 tuple(steps))
    orphans = sorted(set(regions) - {s.id for e in out.values() for s in e.steps})
    if orphans:
        raise ValueError(f"library regions not in catalog.yaml: {', '.join(orphans)}")
    return out


def exercise(name: str) -> Exercise:
    """The exercise called ``name``; ``ValueError`` listing the known ones otherwise."""
    cat = load()
    if name not in cat:
        raise ValueError(f"unknown exercise {name!r}; known: {', '.join(cat)}")
    return cat[name]


def step(step_id: str) -> Step:
    """The step ``<exercise>.<k>``; ``ValueError`` naming what is wrong otherwise."""
    ex_id, _, k = step_id.partition(".")
    if not k.isdigit():
        raise ValueError(f"step ids look like <exercise>.<step>, e.g. langevin.1; got {step_id!r}")
    try:
        return exercise(ex_id).step(int(k))
    except KeyError as e:
        raise ValueError(str(e.args[0])) from None


__all__ = ["Step", "Exercise", "load", "exercise", "step", "CATALOG"]
