"""Errors every command shares: named exception classes, exit codes, "did you mean".

The command line (``diffusion_course.cli``) turns these into one-line messages
and the exit codes below; library code raises them (or ``ValueError`` for bad
input) and never prints. This module imports nothing from the package, so any
part of it may use it.
"""

from __future__ import annotations

import difflib
from pathlib import Path
from typing import Iterable

__all__ = ["EXIT_OK", "EXIT_INTERNAL", "EXIT_BAD_INPUT", "EXIT_DIVERGED", "EXIT_CHECKPOINT",
           "EXIT_CODES", "DivergenceError", "CheckpointError", "did_you_mean", "unknown_key",
           "check_at_least", "read_yaml"]

EXIT_OK = 0
EXIT_INTERNAL = 1      # an unexpected error (a bug): re-run with --debug for the traceback
EXIT_BAD_INPUT = 2     # bad command line, config, scene, file, device or output folder
EXIT_DIVERGED = 3      # training diverged (non-finite or out-of-band loss); last good checkpoint kept
EXIT_CHECKPOINT = 4    # no checkpoint could be read (truncated, empty, not a checkpoint)

# code -> (name, what to do); printed by every sub-command's --help and the README
EXIT_CODES: dict[int, tuple[str, str]] = {
    EXIT_OK: ("success", ""),
    EXIT_INTERNAL: ("internal error", "re-run with --debug and report the traceback"),
    EXIT_BAD_INPUT: ("bad input", "fix the named file, key, value, device or folder"),
    EXIT_DIVERGED: ("training diverged", "lower train.lr or set train.grad_clip and train again"),
    EXIT_CHECKPOINT: ("unreadable checkpoint", "delete the named file or train again"),
}


class DivergenceError(RuntimeError):
    """Training stopped because its loss left its stable range (exit code 3).

    The last checkpoint written before the divergence is left on disk.
    """


class CheckpointError(RuntimeError):
    """A checkpoint file cannot be read or is not a checkpoint (exit code 4)."""


def did_you_mean(word: str, choices: Iterable[str], cutoff: float = 0.7) -> str:
    """``" (did you mean 'steps'?)"`` for the nearest of ``choices``, or ``""``.

    Nearness is ``difflib``'s similarity ratio; 0.7 admits one slip in a
    five-letter word (``stepz``, ``trian``) but not an unrelated word of
    similar letters (``extra`` for ``train`` scores 0.6).
    """
    close = difflib.get_close_matches(str(word), [str(c) for c in choices], n=1, cutoff=cutoff)
    return f" (did you mean {close[0]!r}?)" if close else ""


def unknown_key(where: str, key: str, known: Iterable[str], what: str = "key") -> ValueError:
    """The one message for an unknown key: ``where.key: unknown key (did you mean ..?) (known: ..)``."""
    known = sorted(str(k) for k in known)
    hint = did_you_mean(key, known)
    return ValueError(f"{where + '.' if where else ''}{key}: unknown {what}{hint} (known: "
                      f"{', '.join(known)})")


def check_at_least(config, bound, *names: str) -> None:
    """The one message for a setting below its bound: ``name must be >= bound, got value``.

    Checks the attributes ``names`` of ``config`` in order and raises a
    ``ValueError`` for the first one below ``bound``.
    """
    for name in names:
        value = getattr(config, name)
        if value < bound:
            raise ValueError(f"{name} must be >= {bound}, got {value}")


def read_yaml(path: str | Path, what: str = "file") -> dict:
    """Read a YAML mapping; a missing file or a syntax error is one ``ValueError`` line.

    The message names the file, and for a syntax error the line and column.
    """
    import yaml

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{what} {str(path)!r} does not exist")
    try:
        raw = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(err, "problem", None) or str(err).splitlines()[0]
        raise ValueError(f"{what} {str(path)!r}:{where}: not valid YAML ({problem})") from None
    except UnicodeDecodeError:
        raise ValueError(f"{what} {str(path)!r}: not a text file") from None
    if raw is None:
        return {}
    if not isinstance(raw, dict):
        raise ValueError(f"{what} {str(path)!r}: expected a mapping of keys to values, "
                         f"got {type(raw).__name__}")
    return raw
