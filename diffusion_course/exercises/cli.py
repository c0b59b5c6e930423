"""``dcourse exercise``: list, start, check, hint, reveal, reset, status."""

from __future__ import annotations

import argparse
import sys

from . import catalog, workspace
from .check import check_workspace, format_report
from .runner import PASS


def _list(args) -> int:
    for ex in catalog.load().values():
        print(f"{ex.id:<10} {ex.title}  [{ex.section}; {len(ex.steps)} steps]")
        if args.steps:
            for s in ex.steps:
                print(f"    {s.id:<13} {s.title}  ({s.module})")
    print("\nstart one with: dcourse exercise start <exercise>")
    return 0


def _start(args) -> int:
    ws, messages = workspace.start(args.exercise, args.dir, args.upto)
    print("\n".join(messages))
    ex = catalog.exercise(args.exercise)
    if args.notebook:
        from .notebook import write_notebook
        print(f"wrote {write_notebook(ex, ws)}")
    print(f"\n{ex.title}: fill in the regions marked TODO({ex.id}.k) in the files above, then run\n"
          f"  dcourse exercise check {ex.id}")
    for s in ex.steps:
        print(f"  {s.id:<13} {s.title}:  {s.equation}  [{s.reading}]")
    return 0


def _check(args) -> int:
    steps = None if args.step is None else {args.step}
    results = check_workspace(args.exercise, args.dir, steps, args.thorough)
    print(format_report(args.exercise, results))
    return 0 if all(r.status == PASS for r in results) else 1


def _hint(args) -> int:
    s = catalog.step(args.id)
    print(f"{s.id} {s.title}\n  {s.equation}\n  reading: {s.reading}\n  hint: {s.hint}\n"
          f"  where: {s.module}")
    return 0


def _reveal(args) -> int:
    s = catalog.step(args.id)
    print(f"# reference for {s.id} ({s.module})")
    print("\n".join(s.region.body))
    return 0


def _reset(args) -> int:
    print("\n".join(workspace.reset(args.exercise, args.dir, args.force)))
    return 0


def _status(args) -> int:
    st = workspace.status(args.dir)
    print(f"workspace: {st['workspace']}")
    print(f"overlay:   {'on, reading ' + str(st['overlay']) if st['overlay'] else 'off'}")
    for name, info in st["started"].items():
        print(f"started:   {name} (from step {info['upto']})")
    for mod, path in st["shadowed"].items():
        print(f"shadowed:  {mod} -> {path}")
    if st["overlay"] and not st["shadowed"]:
        print("shadowed:  none")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dcourse exercise",
                                description="Step-by-step exercises on the library's own code.")
    sub = p.add_subparsers(dest="command", required=True)
    dir_help = "workspace folder (default: the active one, else exercises/ in the checkout)"

    s = sub.add_parser("list", help="the exercises in course order")
    s.add_argument("--steps", action="store_true", help="also list each exercise's steps")
    s.set_defaults(fn=_list)

    s = sub.add_parser("start", help="write an exercise's modules, regions stubbed, into the workspace")
    s.add_argument("exercise")
    s.add_argument("--upto", type=int, default=1, metavar="K",
                   help="keep the reference for steps before K; stub K and later")
    s.add_argument("--dir", help=dir_help)
    s.add_argument("--notebook", action="store_true", help="also write a Jupyter notebook")
    s.set_defaults(fn=_start)

    s = sub.add_parser("check", help="check your code: PASS / FAIL / not started per step")
    s.add_argument("exercise")
    s.add_argument("--step", type=int, metavar="K", help="check only step K")
    s.add_argument("--thorough", action="store_true",
                   help="add the integration tier (inside the real kernels, models, renderer)")
    s.add_argument("--dir", help=dir_help)
    s.set_defaults(fn=_check)

    s = sub.add_parser("hint", help="the hint and equation of a step, e.g. langevin.1")
    s.add_argument("id")
    s.set_defaults(fn=_hint)

    s = sub.add_parser("reveal", help="print the reference code of a step, e.g. langevin.1")
    s.add_argument("id")
    s.set_defaults(fn=_reveal)

    s = sub.add_parser("reset", help="stub an exercise's regions again (asks before discarding edits)")
    s.add_argument("exercise")
    s.add_argument("--force", action="store_true", help="do not ask")
    s.add_argument("--dir", help=dir_help)
    s.set_defaults(fn=_reset)

    s = sub.add_parser("status", help="the workspace, the overlay and the modules it shadows")
    s.add_argument("--dir", help=dir_help)
    s.set_defaults(fn=_status)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.fn(args) or 0)
    except ValueError as e:
        print(f"dcourse exercise: {e}", file=sys.stderr)
        return 2


__all__ = ["main", "build_parser"]
