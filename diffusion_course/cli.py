"""The one console command, ``dcourse``, its sub-commands and their one error style.

Each sub-command lives in the module that owns it and exposes ``main(argv)``;
this file maps names to modules, importing them lazily so that ``dcourse
render`` never pays for importing the models and vice versa. Adding a
sub-command is one line in ``COMMANDS``.

Every sub-command runs inside ``run_command``, which gives them one behaviour:
an error is one line on stderr, ``dcourse NAME: error: <input>: <what is
wrong>``, with the exit codes of ``diffusion_course.errors`` (listed by every
``--help``); ``--debug`` prints the traceback as well; ``--device cuda`` (or
``mps``) on a machine without it is refused before any work starts.
"""

from __future__ import annotations

import argparse
import contextlib
import contextvars
import importlib
import io
import sys
import textwrap
import traceback
from typing import Callable

from diffusion_course.errors import (
    EXIT_BAD_INPUT,
    EXIT_CHECKPOINT,
    EXIT_CODES,
    EXIT_DIVERGED,
    EXIT_INTERNAL,
    CheckpointError,
    DivergenceError,
    did_you_mean,
)

__all__ = ["COMMANDS", "main", "run_command", "check_device", "UsageError", "command_parser"]

# sub-command -> (module with ``main(argv)``, one-line help, optional --help description)
COMMANDS: dict[str, tuple[str, str, str | None]] = {
    "demo": ("diffusion_course.demo", "build the course report, runs/demo/index.html",
             "Build the course report: one chapter per course section, each with its text, "
             "equation, figures, measured numbers and the command that made them, written to "
             "--out (default runs/demo/) as index.html and its images."),
    "train": ("diffusion_course.train.cli", "train a model from a YAML config", None),
    "sample": ("diffusion_course.train.sample", "sample from a trained checkpoint", None),
    "render": ("diffusion_course.render.cli", "render a scene file", None),
    "sgld": ("diffusion_course.bayes.cli", "run an SGLD worked problem from a YAML config", None),
    "sample-target": ("diffusion_course.study", "run a sampler study: kernel, target, budget "
                      "from YAML", None),
    "exercise": ("diffusion_course.exercises.cli", "step-by-step exercises: list, start, check",
                 None),
}

_ACTIVE = contextvars.ContextVar("dcourse_command_active", default=False)


class UsageError(ValueError):
    """A bad command line (raised instead of argparse's print-usage-and-exit)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, through run_command, instead of usage + exit
        raise UsageError(f"{message} (see {self.prog} --help)")


def command_parser(prog: str, description: str | None = None) -> argparse.ArgumentParser:
    """An ``ArgumentParser`` whose errors are ``UsageError`` (exit code 2, one line)."""
    return _Parser(prog=prog, description=description,
                   formatter_class=argparse.RawDescriptionHelpFormatter)


def _footer() -> str:
    lines = ["", "common options:", "  --debug     print the full traceback of an error", "",
             "exit codes:"]
    lines += [f"  {code}  {name}" + (f": {todo}" if todo else "")
              for code, (name, todo) in EXIT_CODES.items()]
    return "\n".join(lines)


def check_device(name: str, where: str = "--device") -> None:
    """``ValueError`` naming ``where`` unless torch can use device ``name`` here."""
    if name == "cpu":
        return
    import torch

    kind, _, index = name.partition(":")
    if kind == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"{where} {name}: CUDA is not available on this machine "
                             "(torch.cuda.is_available() is False); use --device cpu")
        if index and (not index.isdigit() or int(index) >= torch.cuda.device_count()):
            raise ValueError(f"{where} {name}: this machine has {torch.cuda.device_count()} "
                             "CUDA device(s)")
    elif kind == "mps":
        if not torch.backends.mps.is_available():
            raise ValueError(f"{where} {name}: MPS is not available on this machine; "
                             "use --device cpu")
    else:
        raise ValueError(f"{where} {name!r}: unknown device{did_you_mean(name, ['cpu', 'cuda', 'mps'])}"
                         " (cpu, cuda, cuda:N or mps)")


def _devices_in(argv: list[str]) -> list[str]:
    out = []
    for i, arg in enumerate(argv):
        if arg == "--device" and i + 1 < len(argv):
            out.append(argv[i + 1])
        elif arg.startswith("--device="):
            out.append(arg.split("=", 1)[1])
    return out


def _message(err: BaseException) -> str:
    if isinstance(err, OSError) and err.strerror:
        name = f"{err.filename}: " if err.filename else ""
        return f"{name}{err.strerror}"
    text = str(err) or type(err).__name__
    if isinstance(err, KeyError):  # str(KeyError) is the quoted key alone
        text = f"missing key {text}"
    return " ".join(text.split())  # one line


@contextlib.contextmanager
def _one_line_argparse_errors():
    """Sub-commands build their own parsers; their errors take the one-line form too."""
    original = argparse.ArgumentParser.error
    argparse.ArgumentParser.error = _Parser.error
    try:
        yield
    finally:
        argparse.ArgumentParser.error = original


def run_command(prog: str, main: Callable[[list[str]], int | None],
                argv: list[str] | None = None, description: str | None = None) -> int:
    """Run ``main(argv)`` with the shared error style; return the exit code.

    ``--debug`` is taken out of ``argv`` and turns on tracebacks; ``--help``
    output gets the common options and exit codes appended (and, with
    ``description``, that text in place of the sub-command's own). Nested calls
    (a sub-command's ``main`` that wraps itself, called by ``dcourse``) run
    straight through: the outermost call handles the errors.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    if _ACTIVE.get():
        return int(main(argv) or 0)
    debug = "--debug" in argv
    argv = [a for a in argv if a != "--debug"]
    wants_help = any(a in ("-h", "--help") for a in argv)
    token = _ACTIVE.set(True)
    try:
        with _one_line_argparse_errors():
            for device in _devices_in(argv):
                check_device(device)
            if wants_help and description is not None:
                buf = io.StringIO()
                with contextlib.redirect_stdout(buf), contextlib.suppress(SystemExit):
                    main(argv)
                print(_replace_description(buf.getvalue(), description), end="")
                code = 0
            else:
                code = int(main(argv) or 0)
        return code
    except SystemExit as stop:  # argparse's --help (0); anything else passes its code on
        code = stop.code if isinstance(stop.code, int) else (0 if stop.code is None else 1)
        return code
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except Exception as err:
        if isinstance(err, DivergenceError):
            code = EXIT_DIVERGED
        elif isinstance(err, CheckpointError):
            code = EXIT_CHECKPOINT
        elif isinstance(err, (ValueError, OSError, KeyError)) or type(err).__module__.startswith(
                "yaml"):  # a YAML syntax error in a file the sub-command read itself
            code = EXIT_BAD_INPUT
        else:
            code = EXIT_INTERNAL
        if debug:
            traceback.print_exc()
        text = _message(err)
        if code == EXIT_INTERNAL:
            text = (f"internal error: {type(err).__name__}: {text}"
                    + ("" if debug else " (re-run with --debug for the traceback)"))
        print(f"{prog}: error: {text}", file=sys.stderr)
        return code
    finally:
        _ACTIVE.reset(token)
        if wants_help:
            print(_footer())


def _replace_description(help_text: str, description: str) -> str:
    """argparse help with its description paragraph(s) replaced by ``description``."""
    usage, _, rest = help_text.partition("\n\n")
    head, sep, options = rest.partition("options:")
    description = textwrap.fill(description, width=79)
    return f"{usage}\n\n{description}\n\n{sep}{options}" if sep else f"{usage}\n\n{description}\n"


def _usage() -> str:
    lines = ["usage: dcourse [--version] COMMAND [ARGS ...] [--debug]", "", "commands:"]
    lines += [f"  {name:<14} {entry[1]}" for name, entry in COMMANDS.items()]
    lines += ["", "dcourse COMMAND --help describes each command."]
    return "\n".join(lines) + "\n" + _footer()


def _version() -> str:
    from importlib import metadata

    try:
        return metadata.version("diffusion_course")
    except metadata.PackageNotFoundError:
        import diffusion_course

        return diffusion_course.__version__


def main(argv: list[str] | None = None) -> int:
    """Dispatch ``dcourse COMMAND ARGS`` to ``COMMAND``'s module; return the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0
    if argv[0] in ("-V", "--version"):
        print(f"dcourse {_version()}")
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"dcourse: error: unknown command {name!r}{did_you_mean(name, COMMANDS)} "
              f"(commands: {', '.join(COMMANDS)}; see dcourse --help)", file=sys.stderr)
        return EXIT_BAD_INPUT
    module_name, _, description = COMMANDS[name]

    def call(args: list[str]) -> int:
        return importlib.import_module(module_name).main(args)

    return run_command(f"dcourse {name}", call, rest, description)


if __name__ == "__main__":
    sys.exit(main())
