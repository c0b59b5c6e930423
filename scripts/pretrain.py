"""Train the small models shipped in ``diffusion_course/pretrained`` and record their metrics.

    python scripts/pretrain.py                 # every model
    python scripts/pretrain.py vae_digits      # one

Each run goes through the shared training loop with a fixed seed; the slim
checkpoint (config, data shape, weights) and a JSON of how it was made (steps,
seconds, load average, the training log and the recomputed held-out metric) are
written next to ``diffusion_course/pretrained/__init__.py``.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from diffusion_course import pretrained  # noqa: E402
from diffusion_course.atomic import atomic_write_bytes, atomic_write_text  # noqa: E402
from diffusion_course.demo.vae import DEMO_CONFIG, HVAE_CONFIG  # noqa: E402
from diffusion_course.train import build_config, load_config, train  # noqa: E402
from diffusion_course.train.checkpoint import load_checkpoint  # noqa: E402


def _configs(out: str) -> dict:
    vae = {**DEMO_CONFIG, "train": {**DEMO_CONFIG["train"], "steps": 3000, "eval_every": 500,
                                    "checkpoint_every": 3000, "fid_samples": 0}}
    hvae = {**HVAE_CONFIG, "train": {**HVAE_CONFIG["train"], "steps": 3000, "eval_every": 500,
                                     "checkpoint_every": 3000}}
    return {
        "vae_digits": lambda: build_config({**vae, "out_dir": f"{out}/vae"}),
        "hvae_digits": lambda: build_config({**hvae, "out_dir": f"{out}/hvae"}),
        "ddpm_digits": lambda: load_config(ROOT / "configs" / "ddpm_digits.yaml", [
            "train.steps=3000", "train.eval_every=1000", "train.fid_samples=0",
            "train.batch_size=64", "model.channels=[16,32]", "train.checkpoint_every=3000",
            "train.ema_decay=0.995", "train.progress=false", f"out_dir={out}/ddpm"]),
        "vdm_digits": lambda: load_config(ROOT / "configs" / "vdm_digits.yaml", [
            "train.steps=3000", "train.eval_every=500", "train.fid_samples=0",
            "train.batch_size=64", "model.channels=[16,32]", "train.checkpoint_every=3000",
            "train.ema_decay=0.995", "train.progress=false", f"out_dir={out}/vdm"]),
        "ebm_toy2d": lambda: load_config(ROOT / "configs" / "ebm_toy2d.yaml", [
            "train.steps=1500", "train.eval_every=300", "train.checkpoint_every=1500",
            "model.grid_resolution=100", "train.progress=false", f"out_dir={out}/ebm"]),
        "score_toy2d": lambda: load_config(ROOT / "configs" / "score_toy2d.yaml", [
            "train.checkpoint_every=4000", "train.progress=false", f"out_dir={out}/score"]),
    }


def make(name: str, out: str) -> dict:
    """Train ``name``, write its slim checkpoint and JSON; return the JSON's content."""
    cfg = _configs(out)[name]()
    load0, start = os.getloadavg()[0], time.perf_counter()
    result = train(cfg, resume=False)
    seconds = time.perf_counter() - start
    ckpt = load_checkpoint(result.run_dir / "checkpoint.pt")
    weights = ckpt["ema"] if ckpt.get("ema") is not None else ckpt["model"]
    slim = {"format": 1, "config": ckpt["config"], "model_name": ckpt["model_name"],
            "data_shape": ckpt["data_shape"], "step": ckpt["step"], "model": weights, "ema": None}
    buf = io.BytesIO()
    torch.save(slim, buf)
    atomic_write_bytes(pretrained.HERE / f"{name}.pt", buf.getvalue())
    model, resolved = pretrained.load(name)
    value = pretrained.metric(name, model, resolved)
    key, how = pretrained.PRETRAINED[name]
    spread = sorted(pretrained.metric(name, model, resolved, seed) for seed in range(5))
    value_se = pretrained.metric_se(name, model, resolved)
    meta = {"name": name, "metric": key, "value": value, "how": how,
            **({} if value_se is None else {"value_se": value_se}),
            "seed_spread": {"seeds": 5, "min": spread[0], "median": spread[2], "max": spread[-1]},
            "steps": ckpt["step"],
            "seed": ckpt["config"]["train"]["seed"], "train_seconds": seconds,
            "load_average": [load0, os.getloadavg()[0]], "torch": torch.__version__,
            "config": ckpt["config"], "records": result.records}
    atomic_write_text(pretrained.HERE / f"{name}.json", json.dumps(meta, indent=1))
    print(f"[pretrain] {name}: {key} = {value:.4g} after {ckpt['step']} steps, {seconds:.0f} s")
    return meta


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("names", nargs="*", help=f"any of {list(pretrained.PRETRAINED)}")
    args = parser.parse_args(argv)
    unknown = [n for n in args.names if n not in pretrained.PRETRAINED]
    if unknown:
        parser.error(f"unknown model(s) {unknown}; expected any of {list(pretrained.PRETRAINED)}")
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.names or list(pretrained.PRETRAINED):
            make(name, tmp)
    return 0


if __name__ == "__main__":
    sys.exit(main())
