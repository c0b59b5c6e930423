"""Demo segment ``ebm``: a short contrastive-divergence run on 8 Gaussians.

Trains ``configs/ebm_toy2d.yaml`` (shrunk to a few hundred steps) through the
shared training loop, then draws the learned density exp(f) beside the true
one, samples from the model with two kernels of the sampler core (ULA and
MALA), and writes the relative importance exp(f(x) - f(x')) of a mode centre
against the origin, which needs no partition function.
"""

from __future__ import annotations

import math
from pathlib import Path

import torch

__all__ = ["run"]

_CONFIG = Path(__file__).resolve().parents[2] / "configs" / "ebm_toy2d.yaml"
_OVERRIDES = ["train.steps=250", "train.eval_every=125", "train.checkpoint_every=250",
              "model.hidden=[64, 64]", "model.grid_resolution=100", "train.batch_size=128",
              "train.progress=false"]


def _figure(model, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from diffusion_course.data import toy_density
    from diffusion_course.metrics import density_grid
    from diffusion_course.samplers import MALA, ULA
    from diffusion_course.atomic import atomic_save_figure

    box = model.grid_box
    true = density_grid(lambda x: toy_density("eight_gaussians").log_prob(x).double(), box, 100)
    fig, axes = plt.subplots(1, 4, figsize=(12, 3.2))
    for ax, (title, grid) in zip(axes[:2], [("true density", true), ("learned exp(f)", model.density_grid(100))]):
        ax.imshow(grid.T.numpy(), origin="lower", extent=box)
        ax.set_title(title, fontsize=9)
    g = torch.Generator().manual_seed(0)
    for ax, kernel in zip(axes[2:], [ULA(step_size=0.02), MALA(step_size=0.05)]):
        res = model.sample_with(kernel, n=1000, warmup=300, adapt=None, generator=g)
        x = res.final_state.x.numpy()
        ax.scatter(x[:, 0], x[:, 1], s=1, alpha=0.5)
        ax.set_xlim(box[0], box[1])
        ax.set_ylim(box[2], box[3])
        ax.set_title(f"{type(kernel).__name__} samples (accept {res.accept_rate:.2f})", fontsize=9)
    for ax in axes:
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
    fig.tight_layout()
    atomic_save_figure(fig, out, dpi=90)


def run(out_dir: Path) -> list[str]:
    """Train, plot, write; returns one line per file written."""
    from diffusion_course.train import load_config, train
    from diffusion_course.atomic import atomic_write_text

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    cfg = load_config(_CONFIG, [f"out_dir={out_dir / 'run'}", *_OVERRIDES])
    result = train(cfg)
    model = result.model.eval()
    first, last = result.records[0], result.records[-1]
    _figure(model, out_dir / "ebm_density.png")
    centre = torch.tensor([[4.0 / math.sqrt(2.0), 0.0]])
    origin = torch.zeros(1, 2)
    ratio = model.relative_importance(centre, origin).item()
    text = (f"EBM on 8 Gaussians, {last['step']} CD steps with {cfg.model.sampler.upper()} "
            f"negatives in {last['wall_time']:.1f} s of training\n"
            f"grid KL(true || model): {first['grid_kl']:.3f} at start -> {last['grid_kl']:.3f}\n"
            f"relative importance p(mode centre) / p(origin) = exp(f(x) - f(x')) = {ratio:.3g}\n")
    atomic_write_text(out_dir / "ebm_summary.txt", text)
    print(text, end="")
    return [f"{out_dir / 'ebm_density.png'}: true vs learned density, ULA and MALA samples",
            f"{out_dir / 'ebm_summary.txt'}: KL before/after training, a relative importance",
            f"{out_dir / 'run'}: the training run (config, checkpoint, metrics, curve)"]
