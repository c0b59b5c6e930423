"""The one console command, ``dcourse``, and its sub-commands.

Each sub-command lives in the module that owns it and exposes ``main(argv)``;
this file only maps names to modules, importing them lazily so that
``dcourse render`` never pays for importing the models and vice versa.
"""

from __future__ import annotations

import importlib
import sys

# sub-command -> (module with ``main(argv)``, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("diffusion_course.demo", "build the course report, runs/demo/index.html"),
    "train": ("diffusion_course.train.cli", "train a model from a YAML config"),
    "sample": ("diffusion_course.train.sample", "sample from a trained checkpoint"),
    "render": ("diffusion_course.render.cli", "render a scene file"),
}


def _usage() -> str:
    lines = ["usage: dcourse COMMAND [ARGS ...]", "", "commands:"]
    lines += [f"  {name:<10} {help_}" for name, (_, help_) in COMMANDS.items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Dispatch ``dcourse COMMAND ARGS`` to ``COMMAND``'s module."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"dcourse: unknown command {name!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    module = importlib.import_module(COMMANDS[name][0])
    return int(module.main(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())
