"""Atomic file writes, written once for every package.

A file is written to a temporary name in its own folder, flushed to disk and
moved over the target with ``os.replace`` (atomic on POSIX and Windows): a run
killed mid-write leaves the previous file intact, never a torn one.
"""

from __future__ import annotations

import io
import json
import os
import tempfile
from pathlib import Path
from typing import Callable

__all__ = ["atomic_write", "atomic_write_bytes", "atomic_write_text", "atomic_write_json",
           "atomic_save_figure"]


def atomic_write(path: str | Path, write: Callable, before_replace: Callable | None = None) -> Path:
    """Call ``write(binary_file)`` on a temporary file, then move it to ``path``.

    ``before_replace()``, if given, runs once the new file is complete and just
    before it takes ``path``'s place (checkpoint rotation moves the old one aside).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; give the file ordinary permissions
        if before_replace is not None:
            before_replace()
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""
    return atomic_write(path, lambda fh: fh.write(data))


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | Path, obj, indent: int = 2) -> Path:
    """Write ``obj`` as JSON (with a trailing newline) atomically."""
    return atomic_write_text(path, json.dumps(obj, indent=indent) + "\n")


def atomic_save_figure(fig, path: str | Path, close: bool = True, **savefig_kwargs) -> Path:
    """Render a matplotlib figure as PNG in memory, write it atomically, close it."""
    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png", **savefig_kwargs)
    finally:
        if close:
            import matplotlib.pyplot as plt
            plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())
