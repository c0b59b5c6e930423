"""Run chapters and render the report: ``runs/demo/index.html`` and its images.

Each chapter's result is stored as ``<out>/<chapter>/chapter.json`` next to its
figures, so the page can be rebuilt from stored results after re-running only
some chapters. The page is rendered from the jinja2 templates in
``demo/templates``: one self-contained HTML file (inline CSS, no script, no
network), images referenced by relative paths.
"""

from __future__ import annotations

import datetime
import importlib
import json
import os
import platform
import re
import time
from pathlib import Path

import torch

from ..atomic import atomic_write_text
from .chapters import CHAPTERS, PARTS, Chapter
from .results import ChapterResult, Context

__all__ = ["run_chapter", "load_result", "build_page", "ROOT"]

ROOT = Path(__file__).resolve().parents[2]
TEMPLATES = Path(__file__).resolve().parent / "templates"
RESULT_FILE = "chapter.json"


def _absent(chapter: Chapter) -> ChapterResult:
    return ChapterResult(text=[f"The segment of this chapter ({chapter.segment}) is not part of "
                               "this build."],
                         warnings=["not built: its module is absent"])


def _segment(chapter: Chapter):
    module_name, _, func = chapter.segment.partition(":")
    full = f"diffusion_course.demo.{module_name}"
    try:
        module = importlib.import_module(full)
    except ModuleNotFoundError as err:
        if err.name != full:
            raise
        return None
    return getattr(module, func)


def run_chapter(chapter: Chapter, root: Path, budget: str = "demo", strict: bool = False,
                seed: int = 0) -> ChapterResult:
    """Run one chapter's segment into ``root/<name>``, store its JSON, return its result.

    Seeds torch's global generator (for the trainers that draw from it); every
    segment also passes its own generators to the samplers.
    """
    root = Path(root)
    ctx = Context(root / chapter.name, root, budget, strict)
    fn = _segment(chapter)
    start = time.perf_counter()
    if fn is None:
        result = _absent(chapter)
    else:
        torch.manual_seed(seed)
        result = fn(ctx)
        result.warnings += [f"figure check: {p}" for p in ctx.figure_problems]
    result.seconds = time.perf_counter() - start
    result.budget = budget
    atomic_write_text(ctx.out_dir / RESULT_FILE, json.dumps(result.to_json(), indent=1))
    return result


def load_result(chapter: Chapter, root: Path) -> ChapterResult | None:
    """The stored result of ``chapter`` under ``root``, or ``None``."""
    path = Path(root) / chapter.name / RESULT_FILE
    if not path.exists():
        return None
    return ChapterResult.from_json(json.loads(path.read_text()))


def _link(path: str, out: Path) -> dict:
    """A repository path as the page links it (relative to the page), if the file exists."""
    target = ROOT / path
    matches = [target] if target.exists() else sorted(ROOT.glob(path))
    href = Path(os.path.relpath(matches[0], out.resolve())).as_posix() if matches else None
    return {"text": path, "href": href}


_SUB = re.compile(r"_\{([^{}]*)\}|_([A-Za-z0-9])")
_SUP = re.compile(r"\^\{([^{}]*)\}|\^\(([^()]*)\)|\^([-+]?[A-Za-z0-9]+)")


def math_html(text: str):
    """Plain-text math as HTML: ``x_{t+1}`` and ``x_t`` as subscripts, ``d^{-1/3}``,
    ``d^(-1/3)`` and ``x^2`` as superscripts; everything else escaped."""
    import markupsafe

    out = str(markupsafe.escape(text))
    out = _SUB.sub(lambda m: f"<sub>{m.group(1) if m.group(1) is not None else m.group(2)}</sub>", out)
    out = _SUP.sub(lambda m: f"<sup>{next(g for g in m.groups() if g is not None)}</sup>", out)
    return markupsafe.Markup(out)


def _command(chapter: Chapter, budget: str) -> str:
    extra = " --full" if budget == "full" else ""
    return f"dcourse demo --chapter {chapter.name}{extra}"


def build_page(root: Path, results: dict[str, ChapterResult] | None = None) -> Path:
    """Render ``root/index.html`` from ``results`` (stored results fill in the rest)."""
    import jinja2

    root = Path(root)
    results = dict(results or {})
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(TEMPLATES),
                             autoescape=jinja2.select_autoescape(["html", "j2"]),
                             undefined=jinja2.StrictUndefined, trim_blocks=True,
                             lstrip_blocks=True)
    env.filters["math"] = math_html
    parts = []
    for p_index, part in enumerate(PARTS, 1):
        entries = []
        for c in (c for c in CHAPTERS if c.part == part):
            res = results.get(c.name) or load_result(c, root)
            entries.append({"chapter": c, "result": res, "command": _command(c, res.budget if res else "demo"),
                            "module": _link(c.module, root), "test": _link(c.test, root)})
        parts.append({"index": p_index, "name": part, "entries": entries})
    built = [e["result"] for p in parts for e in p["entries"] if e["result"] is not None]
    html = env.get_template("index.html.j2").render(
        parts=parts,
        total_seconds=sum(r.seconds for r in built),
        built=len(built), num_chapters=len(CHAPTERS),
        generated=datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        machine=f"{platform.machine()}, {os.cpu_count()} CPU(s), torch {torch.__version__}, "
                f"{torch.get_num_threads()} thread(s)",
        load=" / ".join(f"{x:.1f}" for x in os.getloadavg()) if hasattr(os, "getloadavg") else "n/a")
    path = root / "index.html"
    atomic_write_text(path, html)
    return path
