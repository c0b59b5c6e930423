"""Running one exercise's checkers against a student's modules, safely.

A checker is a function ``check(ctx)`` registered for one step. It loads the
student's module through ``ctx.module(name)``, calls the student's function and
compares with ``ctx.close`` / ``ctx.require``, which raise ``Failure`` carrying
the observed and expected values, the tolerance and its source, and — when the
output equals what a known mistake would give — that mistake's name.

Whatever the student's code does (raise, return a wrong shape or NaN, loop
forever, print a lot) ends as a per-step message: each step runs under a time
limit (``signal`` alarm) with its output captured and capped.
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import itertools
import math
import signal
import sys
import threading
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import torch

from .regions import PACKAGE_ROOT, module_path

PASS, FAIL, NOT_STARTED = "PASS", "FAIL", "not started"
TIERS = ("exact", "property", "statistical", "integration")
DEFAULT_TIERS = ("exact", "property", "statistical")
STEP_TIME_LIMIT = 20.0  # seconds per step; the reference needs well under one
THOROUGH_TIME_LIMIT = 240.0  # with the integration tier (fresh interpreters)
OUTPUT_LIMIT = 2000     # characters of a step's printed output that are kept

_counter = itertools.count()


class Failure(Exception):
    """A checker's verdict on wrong output: a message and, maybe, the mistake it looks like."""

    def __init__(self, message: str, looks_like: str | None = None):
        super().__init__(message)
        self.message, self.looks_like = message, looks_like


class NotStarted(Exception):
    """The step's region (or one it needs) still raises its stub's ``NotImplementedError``."""

    def __init__(self, message: str = "the region still raises its stub's NotImplementedError"):
        super().__init__(message)
        self.message = message


class _Timeout(BaseException):
    pass


@dataclass
class StepResult:
    """The verdict on one step: ``status`` is PASS, FAIL or not started."""

    id: str
    title: str
    status: str
    message: str = ""
    looks_like: str | None = None
    hint: str = ""
    tiers: tuple[str, ...] = ()
    seconds: float = 0.0
    output: str = ""


@dataclass
class Check:
    """One checker of one step, in one tier."""

    step: str
    tier: str
    fn: object
    name: str = ""


# ---------------------------------------------------------------------------
# Loading the student's modules


def load_module(name: str, source: str, filename: str):
    """Execute ``source`` as a private copy of library module ``name``.

    The copy gets a unique name in ``sys.modules`` (dataclasses need one) and
    ``__package__`` of the real module, so its relative imports reach the
    library; the library's own module is left untouched.
    """
    private = f"_dcourse_exercise_{next(_counter)}_{name.replace('.', '_')}"
    spec = importlib.util.spec_from_loader(private, loader=None, origin=filename)
    mod = importlib.util.module_from_spec(spec)
    mod.__file__ = filename
    mod.__package__ = name.rpartition(".")[0]
    sys.modules[private] = mod
    code = compile(source, filename, "exec")
    exec(code, mod.__dict__)
    return mod


@dataclass
class Context:
    """What a checker sees: the student's modules, and comparison helpers.

    ``sources``: module name -> (source text, file name) of the student's copy;
    modules not listed are loaded from the library file (reference code).
    """

    sources: dict[str, tuple[str, str]] = field(default_factory=dict)
    thorough: bool = False
    workspace: Path | None = None
    _cache: dict = field(default_factory=dict)

    def module(self, name: str):
        """The student's copy of module ``name`` (loaded once per check run)."""
        if name not in self._cache:
            if name in self.sources:
                text, filename = self.sources[name]
            else:
                filename = str(module_path(name))
                text = Path(filename).read_text(encoding="utf-8")
            self._cache[name] = load_module(name, text, filename)
        return self._cache[name]

    def overlaid(self, code: str, timeout: float = 90.0) -> dict:
        """Run ``code`` in a fresh interpreter with the student's modules overlaid; its JSON.

        The integration tier: the student's copies shadow the library (the import
        overlay), so the real kernels, models and renderer call them. ``code``
        prints one JSON object on its last line of output.
        """
        import json
        import os
        import subprocess
        import tempfile

        with tempfile.TemporaryDirectory(prefix="dcourse-check-") as tmp:
            for name, (text, _) in self.sources.items():
                dest = module_path(name, Path(tmp))
                dest.parent.mkdir(parents=True, exist_ok=True)
                dest.write_text(text, encoding="utf-8")
            env = dict(os.environ, DCOURSE_EXERCISES=tmp, OMP_NUM_THREADS="1",
                       PYTHONPATH=os.pathsep.join([str(PACKAGE_ROOT.parent),
                                                   os.environ.get("PYTHONPATH", "")]))
            try:
                out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                                     text=True, timeout=timeout)
            except subprocess.TimeoutExpired:
                raise Failure(f"the integration run took longer than {timeout:g} s") from None
        if out.returncode != 0:
            tail = out.stderr.strip().splitlines()[-1:] or ["(no message)"]
            if tail[0].startswith("NotImplementedError"):
                raise NotImplementedError(tail[0].split(":", 1)[-1].strip().strip("'\""))
            raise Failure(f"the real library failed with your code: {tail[0]}")
        return json.loads(out.stdout.strip().splitlines()[-1])

    # -- comparisons ---------------------------------------------------------

    def require(self, ok: bool, message: str, looks_like: str | None = None) -> None:
        """Fail with ``message`` unless ``ok``."""
        if not ok:
            raise Failure(message, looks_like)

    def tensor(self, what: str, value, shape=None, dtype=None) -> torch.Tensor:
        """Check that ``value`` is a finite tensor of ``shape`` and ``dtype``; return it."""
        if not isinstance(value, torch.Tensor):
            raise Failure(f"{what}: expected a torch.Tensor, got {type(value).__name__}")
        if shape is not None and tuple(value.shape) != tuple(shape):
            raise Failure(f"{what}: expected shape {tuple(shape)}, got {tuple(value.shape)}")
        if dtype is not None and value.dtype != dtype:
            raise Failure(f"{what}: expected dtype {dtype}, got {value.dtype}")
        if value.is_floating_point() and not torch.isfinite(value).all():
            bad = (~torch.isfinite(value)).sum().item()
            raise Failure(f"{what}: {bad} of {value.numel()} entries are NaN or infinite")
        return value

    def close(self, what: str, observed, expected: torch.Tensor, *, atol: float, rtol: float = 0.0,
              source: str, mistakes: dict | None = None, dtype=None) -> None:
        """``observed`` must match ``expected`` within ``atol + rtol |expected|``.

        ``source`` says where the tolerance comes from; ``mistakes`` maps a named
        mistake to the output it would give, for the "looks like" line.
        """
        obs = self.tensor(what, observed, expected.shape, expected.dtype if dtype is None else dtype)
        exp = expected.to(obs.dtype)
        err = (obs - exp).abs()
        bound = atol + rtol * exp.abs()
        if bool((err <= bound).all()):
            return
        looks_like = None
        for name, alt in (mistakes or {}).items():
            alt = torch.as_tensor(alt, dtype=obs.dtype)
            if alt.shape == obs.shape and torch.isfinite(alt).all() and \
                    bool(((obs - alt).abs() <= atol + rtol * alt.abs()).all()):
                looks_like = name
                break
        i = int(torch.argmax((err - bound).reshape(-1)))
        o, e = obs.reshape(-1)[i].item(), exp.reshape(-1)[i].item()
        raise Failure(f"{what}: observed {o:.6g}, expected {e:.6g} (entry {i} of {obs.numel()}; "
                      f"max |error| {err.max().item():.3g}); tolerance {atol:.3g} + {rtol:.3g}*|expected|"
                      f" ({source})", looks_like)

    def within(self, what: str, observed: float, expected: float, stderr: float, *, k: float = 4.0,
               source: str, mistakes: dict | None = None, floor: float = 0.0) -> None:
        """A statistical check: ``|observed - expected| <= k * stderr + floor``."""
        if not math.isfinite(observed):
            raise Failure(f"{what}: observed {observed}, expected {expected:.6g}")
        tol = k * stderr + floor
        if abs(observed - expected) <= tol:
            return
        looks_like = None
        for name, alt in (mistakes or {}).items():
            if abs(observed - alt) <= tol:
                looks_like = name
                break
        raise Failure(f"{what}: observed {observed:.6g}, expected {expected:.6g}; tolerance "
                      f"{tol:.3g} = {k:g} standard errors of {stderr:.3g}"
                      f"{f' + {floor:.3g}' if floor else ''} ({source})", looks_like)


# ---------------------------------------------------------------------------
# Running one step safely


class _CappedOutput(io.TextIOBase):
    def __init__(self, limit: int):
        self.limit, self.kept, self.dropped = limit, [], 0
        self._size = 0

    def write(self, s: str) -> int:
        room = self.limit - self._size
        if room > 0:
            self.kept.append(s[:room])
            self._size += min(room, len(s))
        self.dropped += max(0, len(s) - max(room, 0))
        return len(s)

    def text(self) -> str:
        out = "".join(self.kept)
        return out + (f"\n... ({self.dropped} more characters not shown)" if self.dropped else "")


@contextlib.contextmanager
def _time_limit(seconds: float):
    """Raise ``_Timeout`` in the main thread after ``seconds`` (no limit off the main thread)."""
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "setitimer"):
        yield
        return

    def _alarm(signum, frame):
        raise _Timeout()

    old = signal.signal(signal.SIGALRM, _alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, old)


def _short(e: BaseException, limit: int = 300) -> str:
    text = str(e)
    return text if len(text) <= limit else text[:limit] + " ..."


def _student_frame(exc: BaseException, files: set[str]) -> str:
    """``file:line: code`` of the deepest traceback frame in the student's files, else the last frame."""
    where, frames = "", traceback.extract_tb(exc.__traceback__)
    for fs in frames:
        if fs.filename in files:
            where = f" (at {fs.filename}:{fs.lineno}: {(fs.line or '').strip()})"
    if not where and frames:  # raised outside the student's files: say where
        fs = frames[-1]
        where = f" (raised in {Path(fs.filename).name}:{fs.lineno}, called with your code's results)"
    return where


def run_step(step_id: str, checks: list[Check], ctx: Context, title: str = "", hint: str = "",
             time_limit: float = STEP_TIME_LIMIT) -> StepResult:
    """Run one step's checks in order; the first failure decides the verdict."""
    files = {f for _, f in ctx.sources.values()}
    out = _CappedOutput(OUTPUT_LIMIT)
    start = time.perf_counter()
    status, message, looks_like = PASS, "", None
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out), \
                _time_limit(time_limit), torch.random.fork_rng(devices=[]):
            for c in checks:
                torch.manual_seed(0)
                try:
                    c.fn(ctx)
                except NotImplementedError as e:
                    rid = str(e.args[0]) if e.args else ""
                    if rid == step_id:
                        raise NotStarted() from None
                    if rid and "." in rid:
                        raise NotStarted(f"waits for step {rid}, which still raises "
                                         "NotImplementedError: finish it first") from None
                    raise Failure(f"your code raised NotImplementedError: {_short(e)}"
                                  f"{_student_frame(e, files)}") from None
                except (Failure, NotStarted, _Timeout):
                    raise
                except SystemExit as e:
                    raise Failure(f"your code called sys.exit({e.code!r}){_student_frame(e, files)}") from None
                except Exception as e:
                    if isinstance(e, (RecursionError, MemoryError)):
                        raise Failure(f"your code raised {type(e).__name__}"
                                      f"{_student_frame(e, files)}") from None
                    raise Failure(f"your code raised {type(e).__name__}: {_short(e)}"
                                  f"{_student_frame(e, files)}") from None
    except NotStarted as e:
        status, message = NOT_STARTED, e.message
    except Failure as f:
        status, message, looks_like = FAIL, f.message, f.looks_like
    except _Timeout:
        status, message = FAIL, (f"took longer than the {time_limit:g} s time limit of this step "
                                 "(an endless loop?)")
    except Exception as e:  # raised while loading the student's module
        status = FAIL
        message = f"the checker could not run: {type(e).__name__}: {_short(e)}{_student_frame(e, files)}"
    seconds = time.perf_counter() - start
    return StepResult(step_id, title, status, message, looks_like, hint,
                      tuple(dict.fromkeys(c.tier for c in checks)), seconds, out.text())


__all__ = ["Failure", "NotStarted", "StepResult", "Check", "Context", "load_module", "run_step",
           "PASS", "FAIL", "NOT_STARTED", "TIERS", "DEFAULT_TIERS", "PACKAGE_ROOT"]
