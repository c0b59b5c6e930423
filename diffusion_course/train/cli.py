"""``dcourse train`` / ``scripts/train.py``: train a model from a YAML config.

    dcourse train --config configs/vae_digits.yaml --set train.steps=100
    dcourse train --config configs/vae_digits.yaml --resume
    torchrun --nproc_per_node=2 scripts/train.py --config configs/vae_digits.yaml

A run folder (out_dir) that already holds a run is continued with --resume or
replaced with --overwrite; without either the command refuses. A run whose loss
becomes non-finite or rises far above its running band stops (exit code 3) and
keeps the last checkpoint written before; --resume falls back to the previous
checkpoint when the newest cannot be read.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

__all__ = ["main"]

# files whose presence makes out_dir "a run" that --overwrite must be asked to replace
_RUN_FILES = ("checkpoint.pt", "config.yaml", "metrics.json")


def _train(argv: list[str]) -> int:
    from diffusion_course.cli import command_parser

    parser = command_parser("dcourse train", __doc__)
    parser.add_argument("--config", required=True, help="YAML run config (configs/*.yaml)")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="KEY=VALUE", help="override a config value, e.g. train.steps=100")
    runs = parser.add_mutually_exclusive_group()
    runs.add_argument("--resume", action="store_true",
                      help="continue from the newest readable checkpoint in out_dir")
    runs.add_argument("--overwrite", action="store_true",
                      help="replace the run already in out_dir")
    parser.add_argument("--device", default=None, help="shortcut for --set train.device=...")
    args = parser.parse_args(argv)

    from diffusion_course.train.config import load_config
    from diffusion_course.train.loop import train

    overrides = list(args.overrides)
    if args.device is not None:
        overrides.append(f"train.device={args.device}")
    cfg = load_config(args.config, overrides)
    run_dir = Path(cfg.out_dir)
    held = [n for n in _RUN_FILES if (run_dir / n).exists()]
    # under torchrun only rank 0 judges: the others may look after it has begun writing
    if os.environ.get("RANK", "0") == "0" and held and not (args.resume or args.overwrite):
        raise ValueError(f"out_dir {str(run_dir)!r} already holds a run ({', '.join(held)}): "
                         "pass --resume to continue it or --overwrite to replace it")
    result = train(cfg, resume=args.resume)
    last = result.records[-1] if result.records else {}
    summary = ", ".join(f"{k}={v:.4g}" for k, v in last.items()
                        if isinstance(v, float) and k != "wall_time")
    print(f"trained {cfg.model_name} for {result.step} steps -> {result.run_dir} ({summary})")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Parse the command line, load and validate the config, run ``train``; the exit code."""
    from diffusion_course.cli import run_command

    return run_command("dcourse train", _train, sys.argv[1:] if argv is None else argv)
