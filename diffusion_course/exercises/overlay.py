"""The import overlay: workspace copies shadow library modules of the same name.

Enabled by ``DCOURSE_EXERCISES=<workspace>`` or, when that variable is unset,
by the one-line file ``.dcourse-exercises`` in the checkout (written by
``dcourse exercise start``) naming the workspace. ``DCOURSE_EXERCISES=off``
disables it. A workspace mirrors the package layout
(``<workspace>/diffusion_course/samplers/rules.py``), and every module found
there is loaded from there, so training, sampling, rendering and the demo run
the student's code. This file imports only the standard library: it is
installed when ``diffusion_course`` is imported, before any library module.
"""

from __future__ import annotations

import importlib.abc
import importlib.util
import os
import re
import sys
from pathlib import Path

ENV = "DCOURSE_EXERCISES"
_ROOT = Path(__file__).resolve().parents[2]
# A source checkout keeps its workspace and config file at its root; an installed
# package (no pyproject.toml beside it) uses the current directory instead.
CHECKOUT = _ROOT if (_ROOT / "pyproject.toml").is_file() else Path.cwd()
CONFIG = CHECKOUT / ".dcourse-exercises"


def active_workspace() -> Path | None:
    """The workspace the overlay reads, or ``None`` when it is off."""
    value = os.environ.get(ENV)
    if value is None and CONFIG.is_file():
        value = CONFIG.read_text(encoding="utf-8").strip()
    if not value or value.lower() in ("off", "0", "none"):
        return None
    return Path(value).expanduser().resolve()


def shadowed_modules(workspace: Path | None) -> dict[str, Path]:
    """``module name -> workspace file`` for every library module the workspace holds."""
    if workspace is None or not (workspace / "diffusion_course").is_dir():
        return {}
    found = {}
    for path in sorted((workspace / "diffusion_course").rglob("*.py")):
        rel = path.relative_to(workspace).with_suffix("")
        if rel.name != "__init__":
            found[".".join(rel.parts)] = path
    return found


class WorkspaceFinder(importlib.abc.MetaPathFinder):
    """Finds ``diffusion_course.*`` modules in the workspace before the library."""

    def __init__(self, workspace: Path):
        self.workspace = workspace
        self.modules = shadowed_modules(workspace)

    def find_spec(self, fullname, path=None, target=None):
        file = self.modules.get(fullname)
        if file is None:
            return None
        return importlib.util.spec_from_file_location(fullname, file)


def _explain_unfinished_step(previous):
    """An ``excepthook`` that adds one line when a stubbed exercise step ends the program."""

    def hook(kind, value, tb):
        previous(kind, value, tb)
        rid = str(value.args[0]) if issubclass(kind, NotImplementedError) and value.args else ""
        if re.fullmatch(r"[a-z][a-z0-9_]*\.[0-9]+", rid):
            print(f"\nexercise step {rid} is not written yet in your workspace: see "
                  f"`dcourse exercise check {rid.split('.')[0]}` ({ENV}=off runs the reference "
                  "library instead)", file=sys.stderr)

    return hook


def install() -> WorkspaceFinder | None:
    """Put the workspace finder first on ``sys.meta_path`` if a workspace is active."""
    for f in sys.meta_path:
        if isinstance(f, WorkspaceFinder):
            return f
    ws = active_workspace()
    if ws is None:
        return None
    finder = WorkspaceFinder(ws)
    if finder.modules:
        sys.meta_path.insert(0, finder)
        sys.excepthook = _explain_unfinished_step(sys.excepthook)
        return finder
    return None


__all__ = ["ENV", "CONFIG", "active_workspace", "shadowed_modules", "WorkspaceFinder", "install"]
