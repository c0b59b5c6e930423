"""Demo segment ``diffusion``: exact-score sampling of a 2-D mixture, and a tiny digits run.

1. The 8-mode ring has a closed-form noised score, so DDPM, DDIM, Heun and
   DPM-Solver++ run with the exact eps-model, no training: the scatter plots
   show what each sampler makes of it at a given number of model evaluations.
2. A DDPM with a small UNet trains for a few hundred steps on the 8x8 digits
   through the shared training loop and draws a grid of samples.
"""

from __future__ import annotations

from pathlib import Path

import torch

from diffusion_course.atomic import atomic_save_figure
from diffusion_course.metrics import sliced_wasserstein2
from diffusion_course.models.diffusion import (
    ExactMixtureModel,
    ddim_sample,
    ddpm_sample,
    dpmpp_2m_sample,
    heun_sample,
    linear_schedule,
    ring_mixture,
)

__all__ = ["run"]


def _atomic_savefig(fig, path: Path) -> None:
    atomic_save_figure(fig, path, close=False, dpi=100)


def _exact_ring(out_dir: Path, plt) -> list[str]:
    mix = ring_mixture()
    sched = linear_schedule()
    n = 1500
    g = torch.Generator().manual_seed(0)
    ref = mix.sample(n, g)
    x_T = torch.randn(n, 2, generator=g)
    runs = {
        "exact samples (a second set)": mix.sample(n, g).float(),
        "DDPM ancestral, 1000 NFE": ddpm_sample(ExactMixtureModel(mix, sched), sched, x_T,
                                                generator=g),
        "DDIM, 10 NFE": ddim_sample(ExactMixtureModel(mix, sched), sched, x_T, 10),
        "Heun, 9 NFE": heun_sample(ExactMixtureModel(mix, sched), sched, x_T, 9),
        "DPM-Solver++(2M), 10 NFE": dpmpp_2m_sample(ExactMixtureModel(mix, sched), sched, x_T, 10),
    }
    fig, axes = plt.subplots(1, len(runs), figsize=(4 * len(runs), 4))
    lines = []
    for ax, (name, x) in zip(axes, runs.items()):
        sw = sliced_wasserstein2(x.double(), ref, 128, torch.Generator().manual_seed(1))
        ax.scatter(x[:, 0], x[:, 1], s=2, alpha=0.5)
        ax.set(xlim=(-4, 4), ylim=(-4, 4), aspect="equal",
               title=f"{name}\nSW2 {sw:.3f}, mode TV {mix.mode_weight_error(x):.3f}")
        lines.append(f"    {name}: sliced W2 to exact samples {sw:.3f}")
    fig.tight_layout()
    path = out_dir / "exact_ring_samplers.png"
    _atomic_savefig(fig, path)
    plt.close(fig)
    return [f"{path}: exact-score sampling of the 8-mode ring"] + lines


def _tiny_digits(out_dir: Path, plt) -> list[str]:
    from diffusion_course.train.config import load_config
    from diffusion_course.train.loop import train

    config = Path(__file__).resolve().parents[2] / "configs" / "ddpm_digits.yaml"
    run_dir = out_dir / "ddpm_digits_tiny"
    # EMA off: with 0.999 a few hundred steps would still sample mostly the initial weights.
    cfg = load_config(config, ["train.steps=500", "train.eval_every=250", "train.fid_samples=0",
                               "train.batch_size=64", "model.channels=[16,32]",
                               "train.checkpoint_every=500", "train.ema_decay=0",
                               f"out_dir={run_dir}",
                               "train.progress=false"])
    result = train(cfg, resume=False)
    with torch.no_grad():
        x = result.model.eval().sample(36, generator=torch.Generator().manual_seed(0), nfe=10)
    img = ((x + 1) / 2).clamp(0, 1).reshape(6, 6, 8, 8).permute(0, 2, 1, 3).reshape(48, 48)
    fig, ax = plt.subplots(figsize=(4, 4))
    ax.imshow(img, cmap="gray_r")
    ax.set(title="DDPM, 500 steps, DPM-Solver++ 10 NFE", xticks=[], yticks=[])
    path = out_dir / "ddpm_digits_tiny_samples.png"
    _atomic_savefig(fig, path)
    plt.close(fig)
    bpd = [r["bpd"] for r in result.records if r.get("bpd") is not None]
    return [f"{path}: 36 digits from a DDPM trained for 500 steps",
            f"{run_dir}: its run folder (checkpoint, metrics, curve); final test bits/dim "
            f"{bpd[-1]:.2f}" if bpd else f"{run_dir}: its run folder"]


def run(out_dir: Path) -> list[str]:
    """Write the two figures (and the tiny run's folder) under ``out_dir``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    return _exact_ring(out_dir, plt) + _tiny_digits(out_dir, plt)
