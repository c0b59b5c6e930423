"""Report chapters on VAEs and hierarchical VAEs (course Sections 5.1.2-5.1.3).

Both show a small model of the 8x8 digits (the shipped one, or one trained here
through the shared loop, see ``trained.py``): its samples, its reconstructions
and its held-out bound against training time.
"""

from __future__ import annotations

from pathlib import Path

import torch

from ..data import DataConfig, load_dataset
from ..train import build_config
from .plotting import figure, image_grid
from .results import ChapterResult, Measure
from .trained import trained_model

__all__ = ["vae", "hvae", "DEMO_CONFIG", "HVAE_CONFIG", "metric_panel"]

DEMO_CONFIG = {
    "model": {"name": "vae", "latent_dim": 4, "hidden": [128], "likelihood": "bernoulli",
              "iwae_k": 20},
    "data": {"name": "digits", "binarize": True},
    "train": {"steps": 1200, "batch_size": 64, "lr": 2e-3, "eval_every": 200,
              "checkpoint_every": 1200, "fid_samples": 300, "progress": False},
}
HVAE_CONFIG = {
    "model": {"name": "hvae", "latent_dims": [16, 4], "hidden": [128], "likelihood": "bernoulli",
              "kl_warmup_steps": 300, "free_bits": 0.25, "iwae_k": 20},
    "data": {"name": "digits", "binarize": True},
    "train": {"steps": 1200, "batch_size": 64, "lr": 2e-3, "eval_every": 200,
              "checkpoint_every": 1200, "fid_samples": 0, "progress": False},
}


def _config(base: dict, ctx, run_dir: Path):
    steps = ctx.size(60, 1200, 4000)
    train_cfg = {**base["train"], "steps": steps, "eval_every": ctx.size(steps // 2, steps // 6),
                 "checkpoint_every": steps}
    if ctx.budget == "tiny":
        train_cfg["fid_samples"] = 0
    return build_config({**base, "train": train_cfg, "out_dir": str(run_dir)})


def metric_panel(ax, records: list[dict], keys: list[str], ylabel: str) -> None:
    """Held-out metrics against wall-clock seconds (log time: the first evaluation comes
    before most of the training and would squash a linear axis)."""
    for key in keys:
        pts = [(r["wall_time"], r[key]) for r in records
               if r.get(key) is not None and r.get("wall_time", 0) > 0]
        if pts:
            ax.plot(*zip(*pts), "o-", ms=3, label=key)
    ax.set_xscale("log")
    ax.set(xlabel="training wall-clock seconds", ylabel=ylabel, title="held-out metric")
    ax.legend(fontsize=8)
    from .plotting import log_ticks

    log_ticks(ax)


def _digits_ax(ax, images: torch.Tensor, nrow: int, title: str) -> None:
    ax.imshow(image_grid(images.clamp(0, 1), nrow, pad=1).numpy(), cmap="gray_r", vmin=0, vmax=1,
              interpolation="nearest")
    ax.set_title(title)
    ax.axis("off")


def vae(ctx) -> ChapterResult:
    """Train a 4-d-latent VAE on binarized digits; samples, reconstructions, bound vs time."""
    t = trained_model(ctx, "vae_digits", lambda: _config(DEMO_CONFIG, ctx, ctx.out_dir / "run"))
    model, last = t.model, t.records[-1]
    _, test = load_dataset(DataConfig(name="digits", binarize=True))
    x = test[:8]
    with torch.no_grad():
        samples = model.sample(36, torch.Generator().manual_seed(0))
        recon = model.reconstruct(x)
    fig, axes = figure(3, width=3.6, height=3.4)
    _digits_ax(axes[0], samples, 6, "36 samples")
    _digits_ax(axes[1], torch.cat([x, recon]), 8, "test digits (top), reconstructions")
    metric_panel(axes[2], t.records, ["elbo", "iwae20"], "nats per image")
    numbers = t.numbers + [Measure("held-out ELBO at the end of training", last["elbo"], "nats"),
                           Measure("held-out IWAE-20 bound", last["iwae20"], "nats")]
    if last.get("fd") is not None:
        numbers.append(Measure("Fréchet digits distance of samples", last["fd"]))
    return ChapterResult(
        text=["A variational autoencoder fits a latent-variable model p(x | z) p(z) by maximizing "
              "the evidence lower bound: an encoder q(z | x) proposes latents, the decoder "
              "explains the data from them, and a KL term keeps the encoder close to the prior. "
              "The reparameterization z = μ + σ ε makes the bound differentiable. The importance-"
              "weighted bound (IWAE) with k samples is tighter and approaches log p(x) as k grows.",
              f"The model shown is {t.source}."],
        equation=["log p(x) ≥ ELBO = E_{q(z|x)}[log p(x | z)] - KL(q(z | x) ‖ p(z))",
                  "IWAE_k = E[log (1/k) Σ_i p(x, z_i) / q(z_i | x)],   ELBO = IWAE_1 ≤ IWAE_k ≤ log p(x)"],
        figures=[ctx.figure(fig, "vae.png", "Samples and reconstructions of a VAE trained on "
                            f"binarized 8x8 digits for {t.steps} steps, and its held-out "
                            "bounds against training time.")],
        numbers=numbers)


def _down(model, z: torch.Tensor, level: int) -> torch.Tensor:
    """From the level-``level`` latent down to the image through the priors' means."""
    for prior in reversed(model.priors[:level - 1]):
        z = prior(z)[0]
    return model.decoder.mean(z)


def hvae(ctx) -> ChapterResult:
    """Fig. 8: a two-level Markovian HVAE; what each level keeps of a digit."""
    t = trained_model(ctx, "hvae_digits", lambda: _config(HVAE_CONFIG, ctx, ctx.out_dir / "run"))
    model, last = t.model, t.records[-1]
    _, test = load_dataset(DataConfig(name="digits", binarize=True))
    x = test[:8]
    levels = model.num_layers
    with torch.no_grad():
        path = model.mean_path(x)
        rows = [x] + [_down(model, path[k], k + 1).reshape(x.shape) for k in range(levels)]
        samples = model.sample(24, torch.Generator().manual_seed(0))
    fig, axes = figure(3, width=3.6, height=3.4)
    _digits_ax(axes[0], torch.cat(rows), 8, "x, then decoded from z_1 … z_T")
    _digits_ax(axes[1], samples, 6, "ancestral samples z_T → … → x")
    kls = [last.get(f"kl_{k + 1}", float("nan")) for k in range(levels)]
    dims = model.cfg.latent_dims
    axes[2].bar([f"z_{k + 1} ({dims[k]}-d)" for k in range(levels)], kls)
    axes[2].set(xlabel="latent level", ylabel="KL term [nats]", title="information per level")
    numbers = t.numbers + [Measure("held-out ELBO at the end of training", last["elbo"], "nats"),
                           Measure("held-out IWAE-20 bound", last["iwae20"], "nats")]
    numbers += [Measure(f"KL_{k + 1}", kls[k], "nats") for k in range(levels)]
    numbers += [Measure(f"active units in z_{k + 1}", last.get(f"active_{k + 1}"), "")
                for k in range(levels)]
    fig2, ax2 = figure(1, width=4.6, height=3.2)
    metric_panel(ax2[0], t.records, ["elbo", "iwae20"], "nats per image")
    return ChapterResult(
        text=["A hierarchical VAE stacks latent levels z_1 … z_T; in the Markovian version each "
              "level depends only on its neighbour, both in the encoder (bottom-up) and in the "
              "generative model (top-down). Decoding a digit from higher levels keeps less of it: "
              "the top level holds the class and rough shape, the lower levels the strokes. Fix "
              "the encoders to adding Gaussian noise, make the levels as wide as the data, and "
              "this hierarchy becomes a diffusion model (next chapter).",
              f"The model shown is {t.source}."],
        equation=["p(x, z_{1:T}) = p(z_T) Π_{t=2}^{T} p(z_{t-1} | z_t) · p(x | z_1)",
                  "q(z_{1:T} | x) = q(z_1 | x) Π_{t=2}^{T} q(z_t | z_{t-1})"],
        figures=[ctx.figure(fig, "hvae_levels.png", "Fig. 8: test digits, their decodings from "
                            "each level's posterior mean, samples, and the KL of each level."),
                 ctx.figure(fig2, "hvae_curve.png", "Held-out bounds against training time.")],
        numbers=numbers)
