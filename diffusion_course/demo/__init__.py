"""The course tour run by ``make demo``: one short segment per chapter.

Each segment is a module ``diffusion_course.demo.<name>`` with
``run(out_dir: pathlib.Path) -> list[str]`` that writes its figures and tables
under ``out_dir`` and returns one line per file it wrote, for the summary.
"""

from __future__ import annotations

import argparse
import importlib
import time
from pathlib import Path

# In course order. A segment whose module is absent is skipped with a note.
SEGMENTS = ["samplers", "sgld", "vae", "diffusion", "score", "ebm", "render"]


def main(argv: list[str] | None = None) -> int:
    """Run every segment (or those named with ``--only``) into ``--out``."""
    parser = argparse.ArgumentParser(prog="dcourse demo", description=__doc__)
    parser.add_argument("--out", type=Path, default=Path("runs/demo"))
    parser.add_argument("--only", nargs="*", choices=SEGMENTS, default=None)
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    written: list[str] = []
    for name in args.only or SEGMENTS:
        try:
            module = importlib.import_module(f"diffusion_course.demo.{name}")
        except ModuleNotFoundError as err:
            if err.name != f"diffusion_course.demo.{name}":
                raise
            print(f"[demo] {name}: not part of this build, skipped")
            continue
        start = time.perf_counter()
        print(f"[demo] {name} ...", flush=True)
        lines = module.run(args.out / name)
        print(f"[demo] {name} done in {time.perf_counter() - start:.1f} s")
        written += lines
    print("\nThe tour wrote:")
    for line in written:
        print("  " + line)
    print(f"\nEverything is under {args.out.resolve()}")
    return 0
