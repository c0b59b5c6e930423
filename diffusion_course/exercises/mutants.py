"""Mutation testing of the checkers: every typical mistake must be caught and named.

``mutants.yaml`` lists find/replace edits, each inside one region, with the
mistake's name. ``run_mutant`` applies one to the reference code, runs that
step's checkers in-process and reports whether the step failed (killed) and
whether the report's "looks like" line names the mistake. A mutant whose
``find`` no longer occurs exactly once in its region is *stale*.

``python -m diffusion_course.exercises.mutants --write benchmarks/exercises.md``
writes the kill and naming rates per exercise.
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import dataclass
from pathlib import Path

import yaml

from . import catalog
from .check import check_sources
from .regions import module_path
from .runner import FAIL

MUTANTS = Path(__file__).with_name("mutants.yaml")


@dataclass(frozen=True)
class Mutant:
    step: str
    name: str
    find: str
    replace: str


@dataclass
class Outcome:
    mutant: Mutant
    stale: bool
    killed: bool
    named: bool
    status: str
    looks_like: str | None
    message: str


def load() -> list[Mutant]:
    raw = yaml.safe_load(MUTANTS.read_text(encoding="utf-8"))["mutants"]
    return [Mutant(m["step"], m["name"], m["find"], m["replace"]) for m in raw]


def mutated_source(m: Mutant) -> tuple[str, str] | None:
    """``(module, text)`` of the library module with ``m`` applied; ``None`` when stale."""
    s = catalog.step(m.step)
    body = "\n".join(s.region.body)
    if body.count(m.find) != 1:
        return None
    text = module_path(s.module).read_text(encoding="utf-8")
    from .regions import render
    new_body = body.replace(m.find, m.replace).split("\n")
    return s.module, render(text, replace={m.step: new_body})


def run_mutant(m: Mutant) -> Outcome:
    """Apply ``m`` and run its step's default checkers."""
    got = mutated_source(m)
    if got is None:
        return Outcome(m, True, False, False, "stale", None,
                       f"find text not found exactly once in region {m.step}")
    module, text = got
    ex = catalog.step(m.step).id.split(".")[0]
    sources = {mod: (module_path(mod).read_text(encoding="utf-8"), f"<mutant {m.step}>/{mod}")
               for mod in catalog.exercise(ex).modules}
    sources[module] = (text, f"<mutant {m.step}>/{module}")
    (r,) = check_sources(ex, sources, steps={catalog.step(m.step).number})
    killed = r.status == FAIL
    return Outcome(m, False, killed, killed and r.looks_like == m.name, r.status, r.looks_like,
                   r.message)


def report(outcomes: list[Outcome], seconds: float) -> str:
    """The markdown table of kill and naming rates per exercise."""
    lines = ["# Exercise checkers against typical mistakes", "",
             "Each mutant is one typical mistake applied as a find/replace inside one solution",
             "region (`diffusion_course/exercises/mutants.yaml`). *Killed*: the step's default",
             "checkers (exact, property, statistical tiers) fail it. *Named*: the report's",
             "\"looks like\" line gives the mistake's name. Written by",
             "`python -m diffusion_course.exercises.mutants --write benchmarks/exercises.md`.",
             "The list is written beside the checkers, so a full rate says every listed mistake",
             "is caught and named, not that every possible mistake is; a mistake a student finds",
             "that slips through belongs in the list.", "",
             "| exercise | mutants | killed | named | kill rate | naming rate |",
             "|---|---|---|---|---|---|"]
    by_ex: dict[str, list[Outcome]] = {}
    for o in outcomes:
        by_ex.setdefault(o.mutant.step.split(".")[0], []).append(o)
    for ex in catalog.load():
        os_ = by_ex.get(ex, [])
        n, k, nm = len(os_), sum(o.killed for o in os_), sum(o.named for o in os_)
        rate = (lambda a, n=n: f"{a / n:.0%}" if n else "-")
        lines.append(f"| {ex} | {n} | {k} | {nm} | {rate(k)} | {rate(nm)} |")
    n = len(outcomes)
    k, nm = sum(o.killed for o in outcomes), sum(o.named for o in outcomes)
    lines.append(f"| **all** | {n} | {k} | {nm} | {k / n:.0%} | {nm / n:.0%} |")
    lines += ["", "The mutants, step by step:", "", "| step | mistake | verdict | named as |",
              "|---|---|---|---|"]
    for o in outcomes:
        verdict = "stale" if o.stale else ("killed" if o.killed else "survived")
        lines.append(f"| `{o.mutant.step}` | {o.mutant.name} | {verdict} | "
                     f"{'yes' if o.named else repr(o.looks_like)} |")
    missed = [o for o in outcomes if not o.named]
    if missed:
        lines += ["", "Not killed or not named:", ""]
        lines += [f"- `{o.mutant.step}` {o.mutant.name}: {o.status}, looks like {o.looks_like!r}"
                  for o in missed]
    lines += ["", f"{n} mutants checked in {seconds:.1f} s on one thread "
              f"(load average {os.getloadavg()[0]:.1f})."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--write", help="write the markdown report to this file")
    args = p.parse_args(argv)
    t = time.perf_counter()
    outcomes = [run_mutant(m) for m in load()]
    text = report(outcomes, time.perf_counter() - t)
    if args.write:
        from ..atomic import atomic_write_text
        atomic_write_text(args.write, text)
    print(text)
    return 0 if all(o.named for o in outcomes) else 1


if __name__ == "__main__":
    raise SystemExit(main())


__all__ = ["Mutant", "Outcome", "load", "run_mutant", "mutated_source", "report", "main"]
