"""``check``: run an exercise's checkers on the student's workspace and print a report."""

from __future__ import annotations

from pathlib import Path

from . import catalog, workspace
from .checks import checks_for
from .runner import (DEFAULT_TIERS, FAIL, NOT_STARTED, PASS, THOROUGH_TIME_LIMIT, TIERS, Context,
                     StepResult, run_step)


def check_sources(name: str, sources: dict[str, tuple[str, str]], steps=None, thorough=False,
                  ws: Path | None = None, time_limit: float | None = None) -> list[StepResult]:
    """Judge exercise ``name`` given the student's module ``sources`` (``module -> (text, file)``).

    A module missing from ``sources`` means the exercise was not started: its
    steps are "not started" without running anything.
    """
    ex = catalog.exercise(name)
    tiers = TIERS if thorough else DEFAULT_TIERS
    ctx = Context(sources=dict(sources), thorough=thorough, workspace=ws)
    results = []
    for s in ex.steps:
        if steps is not None and s.number not in steps:
            continue
        if s.module not in sources:
            results.append(StepResult(s.id, s.title, NOT_STARTED,
                                      f"no workspace copy of {s.module}: run "
                                      f"`dcourse exercise start {name}`", hint=s.hint))
            continue
        if time_limit is None and thorough:
            time_limit = THOROUGH_TIME_LIMIT
        kw = {} if time_limit is None else {"time_limit": time_limit}
        results.append(run_step(s.id, checks_for(s.id, tiers), ctx, s.title, s.hint, **kw))
    return results


def check_workspace(name: str, directory=None, steps=None, thorough=False) -> list[StepResult]:
    """Judge exercise ``name`` on the files in the workspace."""
    ex = catalog.exercise(name)
    ws = workspace.resolve(directory)
    return check_sources(name, workspace.sources(ex, ws), steps, thorough, ws)


def format_report(name: str, results: list[StepResult]) -> str:
    """The per-step report: verdict, the failure message, the hint and the named mistake."""
    ex = catalog.exercise(name)
    lines = [f"{ex.id}: {ex.title}  (course section {ex.section})"]
    for r in results:
        tiers = "+".join(r.tiers) if r.tiers else "-"
        lines.append(f"  [{r.status}] {r.id} {r.title}  ({tiers}, {r.seconds:.1f} s)")
        if r.status != PASS:
            if r.message:
                lines.append(f"      {r.message}")
            if r.looks_like:
                lines.append(f"      looks like: {r.looks_like}")
            if r.hint:
                lines.append(f"      hint: {r.hint}")
        if r.output:
            shown = r.output if len(r.output) < 400 else r.output[:400] + " ..."
            lines.append(f"      your code printed: {shown!r}")
    done = sum(r.status == PASS for r in results)
    lines.append(f"  {done}/{len(results)} steps pass"
                 + ("" if done == len(results) else
                    f"; {sum(r.status == FAIL for r in results)} fail, "
                    f"{sum(r.status == NOT_STARTED for r in results)} not started"))
    return "\n".join(lines)


__all__ = ["check_sources", "check_workspace", "format_report"]
