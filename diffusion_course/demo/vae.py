"""Demo segment: train a small VAE on digits for a few seconds and show what it learned.

Runs the shared training loop on a built-in config (no files needed), then
writes the run folder (config, checkpoint, metric log, curve) plus a grid of
samples and a row of reconstructions under ``out_dir``.
"""

from __future__ import annotations

from pathlib import Path

import torch

from diffusion_course.data import DataConfig, load_dataset
from diffusion_course.train import build_config, train
from diffusion_course.train.sample import save_png

__all__ = ["run", "DEMO_CONFIG"]

DEMO_CONFIG = {
    "model": {"name": "vae", "latent_dim": 4, "hidden": [128], "likelihood": "bernoulli",
              "iwae_k": 20},
    "data": {"name": "digits", "binarize": True},
    "train": {"steps": 1200, "batch_size": 64, "lr": 2e-3, "eval_every": 200,
              "checkpoint_every": 1200, "fid_samples": 300},
}


def run(out_dir: Path) -> list[str]:
    """Train the demo VAE into ``out_dir/run``; returns one line per file written."""
    out_dir = Path(out_dir)
    cfg = build_config({**DEMO_CONFIG, "out_dir": str(out_dir / "run")})
    result = train(cfg)
    model, last = result.model, result.records[-1]
    gen = torch.Generator().manual_seed(0)
    save_png(model.sample(64, gen), out_dir / "vae_samples.png",
             title=f"VAE samples, FD {last['fd']:.1f}")
    _, test = load_dataset(DataConfig(name="digits", binarize=True))
    x = test[:16]
    save_png(torch.cat([x, model.reconstruct(x)]), out_dir / "vae_reconstructions.png",
             title="test images (top) and reconstructions", nrow=16)
    run_dir = result.run_dir
    return [
        f"{run_dir / 'metrics.csv'}: test ELBO {last['elbo']:.2f}, IWAE-20 {last['iwae20']:.2f} "
        f"nats/image (Bernoulli, binarized digits) after {last['wall_time']:.1f} s of training",
        f"{run_dir / 'curve.png'}: held-out metrics against training time",
        f"{run_dir / 'checkpoint.pt'}: sample more with scripts/sample.py --checkpoint ...",
        f"{out_dir / 'vae_samples.png'}: 64 samples, Fréchet digits distance {last['fd']:.2f}",
        f"{out_dir / 'vae_reconstructions.png'}: 16 test digits and their reconstructions",
    ]
