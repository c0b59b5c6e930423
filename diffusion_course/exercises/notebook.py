"""A Jupyter notebook per exercise: each step's equation and hint, its code, and ``check``.

The notebook works on the same workspace files as ``dcourse exercise check``:
its first cell points the import overlay at the workspace, so importing the
library gives the student's copies; each step's cell shows the student's
current region and runs that step's checkers.
"""

from __future__ import annotations

from pathlib import Path

from .catalog import Exercise
from .regions import PACKAGE_ROOT, module_path


def build_notebook(ex: Exercise, ws: Path):
    """The notebook (an ``nbformat`` v4 object) for exercise ``ex`` in workspace ``ws``."""
    import nbformat.v4 as nbf

    cells = [nbf.new_markdown_cell(
        f"# {ex.title}\n\nCourse section **{ex.section}**. {ex.summary}\n\n"
        "Write each step in the workspace file named below its heading (your editor, or "
        "`%load` it here), then run the step's cell: it checks your code and prints PASS, "
        "FAIL (with what was expected and where the tolerance comes from) or *not started*. "
        "The same check runs from a shell as `dcourse exercise check " + ex.id + "`.")]
    cells.append(nbf.new_code_cell(
        "import os, sys\n"
        f"os.environ['DCOURSE_EXERCISES'] = {str(ws)!r}  # the overlay: your copies shadow the library\n"
        f"sys.path.insert(0, {str(PACKAGE_ROOT.parent)!r})\n"
        "from diffusion_course.exercises import catalog\n"
        "from diffusion_course.exercises.check import check_workspace, format_report\n"
        f"EX = catalog.exercise({ex.id!r})\n"
        "def check(step=None):\n"
        "    steps = None if step is None else {step}\n"
        f"    results = check_workspace(EX.id, {str(ws)!r}, steps)\n"
        "    print(format_report(EX.id, results))\n"
        "    return results"))
    for s in ex.steps:
        eq = f"The equation ({s.reading}):\n\n```\n{s.equation}\n```\n\n" if s.equation else ""
        cells.append(nbf.new_markdown_cell(
            f"## Step {s.number}: {s.title}\n\n{eq}"
            f"Your region `{s.id}` is in `{module_path(s.module, ws)}`.\n\n"
            f"<details><summary>hint</summary>\n\n{s.hint}\n\n</details>"))
        cells.append(nbf.new_code_cell(
            "import importlib\n"
            f"mod = importlib.import_module({s.module!r})  # your copy, through the overlay\n"
            "print(mod.__file__)\n"
            f"check({s.number});"))
    cells.append(nbf.new_markdown_cell("## All steps"))
    cells.append(nbf.new_code_cell("results = check()"))
    nb = nbf.new_notebook(cells=cells)
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    return nb


def write_notebook(ex: Exercise, ws: Path) -> Path:
    """Write ``<ws>/<exercise>.ipynb`` unless it exists (a student's notes are kept)."""
    import nbformat

    path = Path(ws) / f"{ex.id}.ipynb"
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        nbformat.write(build_notebook(ex, Path(ws)), str(path))
    return path


__all__ = ["build_notebook", "write_notebook"]
