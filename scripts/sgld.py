"""Run one SGLD worked problem from its config.

    python scripts/sgld.py --config configs/sgld_mixture.yaml [--out runs/sgld] [--set key=value ...]

The config's ``problem`` key picks the problem (mixture, linreg, bnn, wells);
every other key overrides a field of that problem's config dataclass. Results
(JSON + PNG) go to ``<out>/<problem>/``.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from pathlib import Path

from diffusion_course.bayes.config import from_dict, load_yaml, parse_overrides

# Names map to (module, config class) only here, at the entry point.
PROBLEMS = {
    "mixture": ("diffusion_course.bayes.mixture", "MixtureConfig"),
    "linreg": ("diffusion_course.bayes.linreg", "LinRegConfig"),
    "bnn": ("diffusion_course.bayes.bnn", "BNNConfig"),
    "wells": ("diffusion_course.bayes.wells", "WellsConfig"),
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", type=Path, required=True)
    parser.add_argument("--out", type=Path, default=Path("runs/sgld"))
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    values = load_yaml(args.config)
    values.update(parse_overrides(args.set))
    problem = values.get("problem")
    if problem not in PROBLEMS:
        raise ValueError(f"problem must be one of {sorted(PROBLEMS)}, got {problem!r}")
    module_name, class_name = PROBLEMS[problem]
    module = importlib.import_module(module_name)
    cfg = from_dict(getattr(module, class_name), values)
    out = args.out / problem
    result = module.run(cfg, out_dir=out, progress=not args.no_progress)
    summary = {k: v for k, v in result.items() if not isinstance(v, (dict, list))}
    print(json.dumps(summary, indent=2))
    print(f"results in {out.resolve()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
