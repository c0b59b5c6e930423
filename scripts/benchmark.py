"""Run benchmark sections and assemble ``benchmarks/BENCHMARKS.md``.

    python scripts/benchmark.py samplers      # one section
    python scripts/benchmark.py all           # every section

A section is ``scripts/bench/<name>.py`` with ``run(out_dir) -> str``: it
writes its JSON and PNG files into ``out_dir`` (``benchmarks/``) and returns its
Markdown section, saved as ``benchmarks/<name>.md``. BENCHMARKS.md is the
concatenation of the saved sections, so one section can be re-run alone.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BENCH = ROOT / "benchmarks"
SECTIONS = ["samplers", "sgld", "vae", "diffusion", "score", "ebm", "render", "exercises"]


def _load(name: str):
    path = Path(__file__).parent / "bench" / f"{name}.py"
    if not path.exists():
        return None
    spec = importlib.util.spec_from_file_location(f"bench_{name}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def assemble() -> Path:
    """Concatenate the saved sections into BENCHMARKS.md, in course order."""
    parts = ["# Benchmarks\n\nWritten by `make bench` (`python scripts/benchmark.py all`). "
             "Each section compares methods side by side in one run; ratios are "
             "more trustworthy than absolute times on a shared machine.\n"]
    for name in SECTIONS:
        md = BENCH / f"{name}.md"
        if md.exists():
            parts.append(md.read_text().strip() + "\n")
    out = BENCH / "BENCHMARKS.md"
    out.write_text("\n".join(parts))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("section", choices=SECTIONS + ["all"])
    parser.add_argument("--quick", action="store_true", help="smaller runs, for a smoke test")
    args = parser.parse_args(argv)
    BENCH.mkdir(exist_ok=True)
    names = SECTIONS if args.section == "all" else [args.section]
    for name in names:
        module = _load(name)
        if module is None:
            print(f"[bench] {name}: no section in this build, skipped")
            continue
        print(f"[bench] {name} ...", flush=True)
        text = module.run(BENCH, quick=args.quick)
        (BENCH / f"{name}.md").write_text(text.strip() + "\n")
    print(f"[bench] wrote {assemble()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
