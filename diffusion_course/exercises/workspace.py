"""A student's workspace: full copies of the modules an exercise touches, regions stubbed.

``start`` writes ``<workspace>/diffusion_course/.../module.py`` for each module
of the exercise with that exercise's regions replaced by their stubs (from
step ``upto`` on); every other region keeps its reference code, so nobody is
blocked. A file that is already there is edited in place — only the regions
of the exercise being started are stubbed — and a region the student has
changed is never overwritten; ``reset`` asks first (or takes ``force``).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from . import catalog, overlay
from .regions import PACKAGE_ROOT, module_path, parse, render

DEFAULT_DIR = overlay.CHECKOUT / "exercises"
MANIFEST = ".dcourse-exercises.json"


def resolve(directory=None) -> Path:
    """The workspace folder: ``directory``, else the active one, else ``exercises/``."""
    if directory is not None:
        return Path(directory).expanduser().resolve()
    return overlay.active_workspace() or DEFAULT_DIR


def _manifest(ws: Path) -> dict:
    f = ws / MANIFEST
    return json.loads(f.read_text(encoding="utf-8")) if f.is_file() else {}


def _write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)


def _bodies(text: str, where: str) -> dict[str, tuple[str, ...]]:
    return {r.id: r.body for r in parse(text, where)}


def edited_steps(ex: catalog.Exercise, ws: Path) -> list[str]:
    """Steps of ``ex`` whose workspace region differs from both its stub and its reference."""
    out = []
    for name in ex.modules:
        f = module_path(name, ws)
        if not f.is_file():
            continue
        bodies = _bodies(f.read_text(encoding="utf-8"), str(f))
        for s in ex.steps:
            if s.module == name and s.id in bodies:
                body = tuple(line.rstrip() for line in bodies[s.id])
                if body not in (tuple(x.rstrip() for x in s.region.stub),
                                tuple(x.rstrip() for x in s.region.body)):
                    out.append(s.id)
    return out


def start(name: str, directory=None, upto: int = 1, activate: bool = True) -> tuple[Path, list[str]]:
    """Write exercise ``name`` into the workspace, stubbing steps ``upto`` and later.

    Returns ``(workspace, messages)``. Never overwrites a region the student has
    edited: an exercise already started is left as it is.
    """
    ex = catalog.exercise(name)
    if not 1 <= upto <= len(ex.steps):
        raise ValueError(f"--upto must be between 1 and {len(ex.steps)} for {name}, got {upto}")
    ws = resolve(directory)
    manifest = _manifest(ws)
    messages = []
    if name in manifest:
        messages.append(f"{name} is already started in {ws}; your files are kept "
                        f"(`dcourse exercise reset {name}` starts it again)")
    else:
        stub = {s.id for s in ex.steps if s.number >= upto}
        for module in ex.modules:
            f = module_path(module, ws)
            base = f.read_text(encoding="utf-8") if f.is_file() else \
                module_path(module).read_text(encoding="utf-8")
            _write(f, render(base, stub))
            messages.append(f"wrote {f}")
        manifest[name] = {"upto": upto, "modules": ex.modules}
        _write(ws / MANIFEST, json.dumps(manifest, indent=1) + "\n")
    if activate and os.environ.get(overlay.ENV) is None:
        _write(overlay.CONFIG, f"{ws}\n")
        messages.append(f"overlay on: {overlay.CONFIG} points at {ws} (the library now "
                        "imports your copies; DCOURSE_EXERCISES=off turns it off)")
    return ws, messages


def reset(name: str, directory=None, force: bool = False, confirm=input) -> list[str]:
    """Stub every region of exercise ``name`` again; asks before discarding edited steps."""
    ex = catalog.exercise(name)
    ws = resolve(directory)
    edited = edited_steps(ex, ws)
    if edited and not force:
        try:
            answer = confirm(f"reset {name} in {ws}? Your code in {', '.join(edited)} is lost [y/N] ")
        except EOFError:  # no terminal to ask: keep the student's code
            answer = ""
        if answer.strip().lower() not in ("y", "yes"):
            return ["nothing changed"]
    manifest = _manifest(ws)
    manifest.pop(name, None)
    _write(ws / MANIFEST, json.dumps(manifest, indent=1) + "\n")
    for module in ex.modules:
        f = module_path(module, ws)
        if f.is_file():  # put the reference back into this exercise's regions, keep the rest
            text = f.read_text(encoding="utf-8")
            ref = {s.id: list(s.region.body) for s in ex.steps if s.module == module}
            _write(f, render(text, replace=ref))
    return start(name, directory, activate=False)[1]


def sources(ex: catalog.Exercise, ws: Path) -> dict[str, tuple[str, str]]:
    """``module -> (text, file)`` of the exercise's workspace copies that exist."""
    out = {}
    for module in ex.modules:
        f = module_path(module, ws)
        if f.is_file():
            out[module] = (f.read_text(encoding="utf-8"), str(f))
    return out


def status(directory=None) -> dict:
    """Workspace, whether the overlay is on, started exercises and shadowed modules."""
    ws = resolve(directory)
    active = overlay.active_workspace()
    return {"workspace": ws, "overlay": active, "started": _manifest(ws),
            "shadowed": overlay.shadowed_modules(active) if active else {},
            "library": PACKAGE_ROOT}


__all__ = ["DEFAULT_DIR", "resolve", "start", "reset", "sources", "status", "edited_steps"]
