"""The course as a report: ``dcourse demo`` builds ``runs/demo/index.html``.

One chapter per course section, in the course's order (``chapters.py``). Each
chapter's segment computes its figures, numbers and text (``results.py``);
``report.py`` stores them as JSON beside the page and renders the page from
jinja2 templates. ``--chapter NAME`` re-runs only that chapter and rebuilds the
page from the stored results of the others.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from .chapters import CHAPTERS
from .results import BUDGETS

__all__ = ["main"]


def _parser() -> argparse.ArgumentParser:
    names = [c.name for c in CHAPTERS]
    p = argparse.ArgumentParser(prog="dcourse demo", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("runs/demo"), help="report folder")
    p.add_argument("--chapter", action="append", choices=names, metavar="NAME",
                   help=f"re-run only this chapter (repeatable); one of: {', '.join(names)}")
    p.add_argument("--full", action="store_true",
                   help="longer runs: more dimensions in Table 1, longer training and renders")
    p.add_argument("--budget", choices=BUDGETS, default=None,
                   help="run size (default: demo; --full means full; tiny is the tests' build)")
    p.add_argument("--open", action="store_true",
                   help="print the report's file:// URL (building the report first if there is none)")
    p.add_argument("--threads", type=int, default=1,
                   help="torch threads (default 1: the report's tensors are small, and on a shared "
                        "machine a second thread's barriers cost more than it gains)")
    p.add_argument("--strict", action="store_true",
                   help="fail on a figure without axis labels, tick labels or an uncut title")
    return p


def main(argv: list[str] | None = None) -> int:
    """Build the report (all chapters, or those named with ``--chapter``); print its URL."""
    import torch

    args = _parser().parse_args(argv)
    if args.threads < 1:
        raise SystemExit(f"dcourse demo: --threads must be >= 1, got {args.threads}")
    threads = torch.get_num_threads()
    torch.set_num_threads(args.threads)
    try:
        return _build(args)
    finally:
        torch.set_num_threads(threads)  # a caller in the same process keeps its own setting


def _build(args) -> int:
    from .report import build_page, run_chapter

    budget = args.budget or ("full" if args.full else "demo")
    out = args.out
    index = out / "index.html"
    if args.open and not args.chapter and index.exists():
        print(index.resolve().as_uri())
        return 0
    out.mkdir(parents=True, exist_ok=True)
    chosen = [c for c in CHAPTERS if not args.chapter or c.name in args.chapter]
    results, start = {}, time.perf_counter()
    for c in chosen:
        print(f"[demo] {c.section} {c.title} ...", flush=True)
        res = run_chapter(c, out, budget=budget, strict=args.strict)
        results[c.name] = res
        note = f"; {len(res.warnings)} warning(s)" if res.warnings else ""
        print(f"[demo] {c.name} done in {res.seconds:.1f} s{note}", flush=True)
    page = build_page(out, results)
    print(f"\n{len(chosen)} chapter(s) in {time.perf_counter() - start:.0f} s. Open the course:")
    print(page.resolve().as_uri())
    return 0
