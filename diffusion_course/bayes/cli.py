"""``dcourse sgld`` / ``scripts/sgld.py``: run one SGLD worked problem from its config.

    dcourse sgld --config configs/sgld_mixture.yaml [--out runs/sgld] [--set key=value ...]

The config's ``problem`` key picks the problem (mixture, linreg, bnn, wells);
every other key overrides a field of that problem's config dataclass. Results
(JSON + PNG) go to ``<out>/<problem>/``.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import sys
from pathlib import Path

from diffusion_course.errors import did_you_mean, read_yaml, unknown_key

__all__ = ["PROBLEMS", "main"]

# Names map to (module, config class) only here, at the entry point.
PROBLEMS = {
    "mixture": ("diffusion_course.bayes.mixture", "MixtureConfig"),
    "linreg": ("diffusion_course.bayes.linreg", "LinRegConfig"),
    "bnn": ("diffusion_course.bayes.bnn", "BNNConfig"),
    "wells": ("diffusion_course.bayes.wells", "WellsConfig"),
}


def _sgld(argv: list[str]) -> int:
    from diffusion_course.bayes.config import from_dict, parse_overrides
    from diffusion_course.cli import check_device, command_parser

    parser = command_parser("dcourse sgld", __doc__)
    parser.add_argument("--config", type=Path, required=True, help="configs/sgld_*.yaml")
    parser.add_argument("--out", type=Path, default=Path("runs/sgld"))
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                        help="override config values, e.g. --set chains=20 num_steps=200")
    parser.add_argument("--no-progress", action="store_true")
    parser.add_argument("--device", default=None, help="shortcut for --set device=...")
    args = parser.parse_args(argv)
    values = read_yaml(args.config, "config file")
    values.update(parse_overrides(args.set))
    if args.device is not None:
        values["device"] = args.device
    if isinstance(values.get("device"), str):
        check_device(values["device"], "device")
    problem = values.get("problem")
    if problem not in PROBLEMS:
        raise ValueError(f"problem: expected one of {', '.join(sorted(PROBLEMS))}, got {problem!r}"
                         + did_you_mean(str(problem), PROBLEMS))
    module_name, class_name = PROBLEMS[problem]
    module = importlib.import_module(module_name)
    cls = getattr(module, class_name)
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - fields)
    if unknown:
        raise unknown_key(problem, unknown[0], fields)
    cfg = from_dict(cls, values)
    out = args.out / problem
    result = module.run(cfg, out_dir=out, progress=not args.no_progress)
    summary = {k: v for k, v in result.items() if not isinstance(v, (dict, list))}
    print(json.dumps(summary, indent=2))
    print(f"results in {out.resolve()}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Load ``--config``, run its problem into ``--out``; the exit code."""
    from diffusion_course.cli import run_command

    return run_command("dcourse sgld", _sgld, sys.argv[1:] if argv is None else argv)
