"""Run benchmark sections and assemble ``BENCHMARKS.md``.

    python scripts/benchmark.py samplers          # one section, into benchmarks/
    python scripts/benchmark.py all               # every section, into benchmarks/
    python scripts/benchmark.py sgld --quick      # a smoke test, into runs/bench-quick/

A section is ``scripts/bench/<name>.py`` with ``run(out_dir, quick) -> str``: it
writes its JSON and PNG files into ``out_dir`` and returns its Markdown
section, saved as ``<out_dir>/<name>.md``. BENCHMARKS.md is the concatenation
of the saved sections, so one section can be re-run alone.

Only full runs write to the committed ``benchmarks/``: a ``--quick`` run goes
to a scratch folder (``runs/bench-quick/`` unless ``--out`` names another) and
never overwrites committed results. A section that runs for a while prints a
line every ``--heartbeat`` seconds, so a long run is never silent, and every
section ends with the machine's load average at its start and end.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BENCH = ROOT / "benchmarks"
SCRATCH = ROOT / "runs" / "bench-quick"
SECTIONS = ["samplers", "table1", "sgld", "vae", "diffusion", "score", "ebm", "render", "render_mcmc",
            "render_scaling", "exercises"]
# results of scripts run on their own (they compare against a git revision), assembled after
STANDALONE = ["render_wavefront"]


def _load(name: str):
    path = Path(__file__).parent / "bench" / f"{name}.py"
    if not path.exists():
        return None
    spec = importlib.util.spec_from_file_location(f"bench_{name}", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # importable by name, so worker processes can unpickle its functions
    spec.loader.exec_module(module)
    return module


def assemble(folder: Path = BENCH) -> Path:
    """Concatenate the saved sections in ``folder`` into its BENCHMARKS.md, in course order."""
    parts = ["# Benchmarks\n\nWritten by `make bench` (`python scripts/benchmark.py all`). "
             "Each section compares methods side by side in one run; ratios are "
             "more trustworthy than absolute times on a shared machine.\n"]
    for name in SECTIONS + STANDALONE:
        md = folder / f"{name}.md"
        if md.exists():
            parts.append(md.read_text().strip() + "\n")
    out = folder / "BENCHMARKS.md"
    out.write_text("\n".join(parts))
    return out


def load_line(start: float, end: float) -> str:
    """The sentence every section ends with: the machine's load while it ran."""
    return (f"Load average (1 min) on this {os.cpu_count()}-core machine: {start:.1f} when the "
            f"section started, {end:.1f} when it ended.\n")


def _heartbeat(name: str, every: float) -> threading.Event:
    """Print ``[bench] NAME: still running (T s)`` every ``every`` seconds until set."""
    done, start = threading.Event(), time.perf_counter()

    def beat() -> None:
        while not done.wait(every):
            print(f"[bench] {name}: still running ({time.perf_counter() - start:.0f} s)",
                  flush=True)

    if every > 0:
        threading.Thread(target=beat, daemon=True).start()
    return done


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("section", choices=SECTIONS + ["all", "assemble"],
                        help="a section, all of them, or `assemble` (only rebuild BENCHMARKS.md "
                             "from the sections saved in --out)")
    parser.add_argument("--quick", action="store_true",
                        help="smaller runs, for a smoke test (written to runs/bench-quick/)")
    parser.add_argument("--out", type=Path, default=None,
                        help="folder for the results (default: benchmarks/, or the scratch "
                             "folder with --quick)")
    parser.add_argument("--heartbeat", type=float, default=60.0,
                        help="seconds between progress lines of a running section (0: none)")
    args = parser.parse_args(argv)
    out = args.out or (SCRATCH if args.quick else BENCH)
    if args.quick and out.resolve() == BENCH.resolve():
        parser.error("--quick results never go to benchmarks/ (they would overwrite the "
                     "committed ones); leave --out out or name a scratch folder")
    out.mkdir(parents=True, exist_ok=True)
    if args.section == "assemble":
        print(f"[bench] wrote {assemble(out)}")
        return 0
    names = SECTIONS if args.section == "all" else [args.section]
    for name in names:
        module = _load(name)
        if module is None:
            print(f"[bench] {name}: no section in this build, skipped")
            continue
        print(f"[bench] {name} ... (into {out})", flush=True)
        start, load = time.perf_counter(), os.getloadavg()[0]
        done = _heartbeat(name, args.heartbeat)
        try:
            text = module.run(out, quick=args.quick)
        finally:
            done.set()
        (out / f"{name}.md").write_text(text.strip() + "\n\n" + load_line(load, os.getloadavg()[0]))
        print(f"[bench] {name} done in {time.perf_counter() - start:.0f} s", flush=True)
    print(f"[bench] wrote {assemble(out)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
