"""What a chapter's segment hands back: text, an equation, figures, measured numbers, tables.

A segment is a function ``segment(ctx: Context) -> ChapterResult``. It computes,
draws its figures through ``ctx.figure`` (which checks them and saves them next
to the page) and returns plain records; ``report.py`` alone turns records into
HTML. Every record round-trips through JSON, so that ``dcourse demo --chapter
NAME`` can re-run one chapter and rebuild the page from the others' stored
results.
"""

from __future__ import annotations

import dataclasses
import math
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from ..atomic import atomic_save_figure
from .figcheck import FigureQualityError, check_figure

__all__ = ["Figure", "Measure", "Table", "ChapterResult", "Context", "BUDGETS"]

# "tiny": the test suite's build (seconds per chapter); "demo": `make demo`; "full": `--full`.
BUDGETS = ("tiny", "demo", "full")


@dataclass
class Figure:
    """A saved figure: ``path`` relative to the report folder, and its caption."""

    path: str
    caption: str


@dataclass
class Measure:
    """One measured number: ``value`` (a float, int or short string), its unit, and the
    wall-clock seconds the measurement took (``None`` where it is a by-product)."""

    name: str
    value: object
    unit: str = ""
    seconds: float | None = None

    def shown(self) -> str:
        """The value as the page prints it (3 significant digits for floats)."""
        v = self.value
        if isinstance(v, float):
            if not math.isfinite(v):
                return str(v)
            return f"{v:.3g}" if abs(v) < 1e4 else f"{v:.3e}"
        return str(v)


@dataclass
class Table:
    """A small table: a caption, a header row and rows of cells (already strings)."""

    caption: str
    header: list[str]
    rows: list[list[str]]


@dataclass
class ChapterResult:
    """Everything a chapter shows.

    text: paragraphs in plain words; equation: the key equation in plain Unicode
    (one line per equation); figures, numbers, tables: as above; warnings: what a
    reader must know before trusting the numbers (a run too short to converge,
    a missing integrator); seconds: the segment's wall time (filled by the
    report); budget: which budget made it.
    """

    text: list[str]
    equation: list[str] = field(default_factory=list)
    figures: list[Figure] = field(default_factory=list)
    numbers: list[Measure] = field(default_factory=list)
    tables: list[Table] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    seconds: float = 0.0
    budget: str = "demo"

    def to_json(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, data: dict) -> ChapterResult:
        data = dict(data)
        data["figures"] = [Figure(**f) for f in data.get("figures", [])]
        data["numbers"] = [Measure(**m) for m in data.get("numbers", [])]
        data["tables"] = [Table(**t) for t in data.get("tables", [])]
        return cls(**data)


class _Clock:
    seconds: float = 0.0


@dataclass
class Context:
    """What a segment gets: its folder, the report folder, the budget.

    ``strict``: a figure that fails ``check_figure`` raises (the tests build
    this way); otherwise its problems become warnings on the page.
    """

    out_dir: Path
    root: Path
    budget: str = "demo"
    strict: bool = False
    figure_problems: list[str] = field(default_factory=list)

    def __post_init__(self):
        if self.budget not in BUDGETS:
            raise ValueError(f"budget: expected one of {BUDGETS}, got {self.budget!r}")
        self.out_dir = Path(self.out_dir)
        self.root = Path(self.root)
        self.out_dir.mkdir(parents=True, exist_ok=True)

    def size(self, tiny, demo, full=None):
        """The value for this budget (``full`` defaults to ``demo``)."""
        return {"tiny": tiny, "demo": demo, "full": demo if full is None else full}[self.budget]

    @contextmanager
    def clock(self):
        """``with ctx.clock() as c: ...`` then ``c.seconds`` is the block's wall time."""
        c = _Clock()
        start = time.perf_counter()
        try:
            yield c
        finally:
            c.seconds = time.perf_counter() - start

    def figure(self, fig, name: str, caption: str, dpi: int = 100) -> Figure:
        """Check ``fig`` (labels, tick labels, uncut titles), save it as ``out_dir/name``, close it."""
        problems = check_figure(fig)
        if problems:
            if self.strict:
                import matplotlib.pyplot as plt

                plt.close(fig)
                raise FigureQualityError(f"{name}: " + "; ".join(problems))
            self.figure_problems += [f"{name}: {p}" for p in problems]
        path = self.out_dir / name
        atomic_save_figure(fig, path, dpi=dpi)
        return Figure(path.relative_to(self.root).as_posix(), caption)
