"""Exercise regions inside the library's own source: parse them, stub them.

A region is the body a student writes, marked in the reference code::

    ### BEGIN SOLUTION langevin.1
    return x + step_size * score + (2.0 * step_size) ** 0.5 * noise
    ### END SOLUTION
    #: # TODO(langevin.1): move by h along the score, then add sqrt(2h) noise.
    #: raise NotImplementedError("langevin.1")

Ids are ``<exercise>.<step>``; regions never nest. The ``#:`` lines right
after ``END SOLUTION`` are the stub (default ``raise NotImplementedError(id)``).
A stubbed file keeps the markers around the stub, so the same parser finds the
student's region in a workspace copy.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

BEGIN = re.compile(r"^(?P<indent>[ \t]*)### BEGIN SOLUTION (?P<id>[a-z][a-z0-9_]*\.[0-9]+)[ \t]*$")
END = re.compile(r"^[ \t]*### END SOLUTION[ \t]*$")
STUB = re.compile(r"^(?P<indent>[ \t]*)#:(?: (?P<text>.*)|)$")
ANY_MARKER = re.compile(r"### (BEGIN|END) SOLUTION")

PACKAGE_ROOT = Path(__file__).resolve().parents[1]  # .../diffusion_course


class RegionError(ValueError):
    """A malformed region: unclosed, nested, a bad id, or a duplicate id."""


@dataclass(frozen=True)
class Region:
    """One exercise region of one file (line numbers 0-based, ``end`` = the END line)."""

    id: str
    begin: int
    end: int
    indent: str
    body: tuple[str, ...]      # the reference lines between the markers
    stub: tuple[str, ...]      # the stub lines, ``#:`` removed and indentation kept
    stub_end: int              # first line after the ``#:`` block

    @property
    def exercise(self) -> str:
        return self.id.split(".")[0]

    @property
    def step(self) -> int:
        return int(self.id.split(".")[1])


def parse(text: str, where: str = "<source>") -> list[Region]:
    """All regions of ``text`` in file order; raises ``RegionError`` naming ``where``."""
    lines = text.splitlines()
    regions, seen, i = [], set(), 0
    while i < len(lines):
        m = BEGIN.match(lines[i])
        if m is None:
            if ANY_MARKER.search(lines[i]):
                raise RegionError(f"{where}:{i + 1}: marker outside a region or with a bad id "
                                  f"(ids are <exercise>.<step>): {lines[i].strip()!r}")
            i += 1
            continue
        rid, indent = m["id"], m["indent"]
        if rid in seen:
            raise RegionError(f"{where}:{i + 1}: region {rid} appears twice")
        j = i + 1
        while j < len(lines) and not END.match(lines[j]):
            if ANY_MARKER.search(lines[j]):
                raise RegionError(f"{where}:{j + 1}: region {rid} is not closed before the next "
                                  "marker (regions never nest)")
            j += 1
        if j == len(lines):
            raise RegionError(f"{where}:{i + 1}: region {rid} has no END SOLUTION")
        k, stub = j + 1, []
        while k < len(lines) and (s := STUB.match(lines[k])) is not None:
            stub.append(s["indent"] + (s["text"] or ""))
            k += 1
        if not stub:
            stub = [f'{indent}raise NotImplementedError("{rid}")']
        regions.append(Region(rid, i, j, indent, tuple(lines[i + 1:j]), tuple(stub), k))
        seen.add(rid)
        i = k
    return regions


def render(text: str, stubbed=(), replace: dict[str, list[str]] | None = None) -> str:
    """``text`` with the regions in ``stubbed`` replaced by their stubs.

    ``replace`` maps a region id to its new body lines instead (a mutant, or a
    student's code carried over). Unlisted regions are left as they are, so
    ``render(text) == text``.
    """
    stubbed, replace = set(stubbed), dict(replace or {})
    lines = text.splitlines(keepends=True)
    out, pos = [], 0
    for r in parse(text):
        if r.id not in stubbed and r.id not in replace:
            continue
        body = replace[r.id] if r.id in replace else list(r.stub)
        out += lines[pos:r.begin + 1]
        out += [b.rstrip("\n") + "\n" for b in body]
        out.append(lines[r.end])
        pos = r.end + 1 if r.id in replace else r.stub_end  # a stubbed copy drops its #: block
    out += lines[pos:]
    return "".join(out)


def module_name(path: Path) -> str:
    """``.../diffusion_course/samplers/rules.py`` -> ``diffusion_course.samplers.rules``."""
    rel = Path(path).resolve().relative_to(PACKAGE_ROOT.parent).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def module_path(name: str, root: Path | None = None) -> Path:
    """The file of module ``name`` under ``root`` (default: the library's own checkout)."""
    root = PACKAGE_ROOT.parent if root is None else Path(root)
    return root.joinpath(*name.split(".")).with_suffix(".py")


def library_regions() -> dict[str, tuple[str, Region]]:
    """Every region of the library: ``id -> (module name, Region)``."""
    found: dict[str, tuple[str, Region]] = {}
    for path in sorted(PACKAGE_ROOT.rglob("*.py")):
        if "exercises" in path.relative_to(PACKAGE_ROOT).parts:
            continue
        text = path.read_text(encoding="utf-8")
        if "### BEGIN SOLUTION" not in text:
            continue
        name = module_name(path)
        for r in parse(text, str(path)):
            if r.id in found:
                raise RegionError(f"region {r.id} is in both {found[r.id][0]} and {name}")
            found[r.id] = (name, r)
    return found


__all__ = ["Region", "RegionError", "parse", "render", "module_name", "module_path",
           "library_regions", "PACKAGE_ROOT"]
