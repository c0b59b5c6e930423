"""``dcourse train`` / ``scripts/train.py``: train a model from a YAML config.

    python scripts/train.py --config configs/vae_digits.yaml --set train.steps=100
    python scripts/train.py --config configs/vae_digits.yaml --resume
    torchrun --nproc_per_node=2 scripts/train.py --config configs/vae_digits.yaml

Exit status: 0 on success, 1 when the loss became non-finite (the last good
checkpoint is kept), 2 for a bad config or command line.
"""

from __future__ import annotations

import argparse
import sys

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    """Parse the command line, load and validate the config, run ``train``."""
    parser = argparse.ArgumentParser(prog="dcourse train", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", required=True, help="YAML run config (configs/*.yaml)")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="KEY=VALUE", help="override a config value, e.g. train.steps=100")
    parser.add_argument("--resume", action="store_true",
                        help="continue from out_dir/checkpoint.pt if it exists")
    parser.add_argument("--device", default=None, help="shortcut for --set train.device=...")
    args = parser.parse_args(argv)

    from diffusion_course.train.config import load_config
    from diffusion_course.train.loop import NonFiniteLossError, train

    overrides = list(args.overrides)
    if args.device is not None:
        overrides.append(f"train.device={args.device}")
    try:
        cfg = load_config(args.config, overrides)
        result = train(cfg, resume=args.resume)
    except ValueError as err:
        print(f"dcourse train: error: {err}", file=sys.stderr)
        return 2
    except NonFiniteLossError as err:
        print(f"dcourse train: {err}", file=sys.stderr)
        return 1
    last = result.records[-1] if result.records else {}
    summary = ", ".join(f"{k}={v:.4g}" for k, v in last.items()
                        if isinstance(v, float) and k != "wall_time")
    print(f"trained {cfg.model_name} for {result.step} steps -> {result.run_dir} ({summary})")
    return 0
