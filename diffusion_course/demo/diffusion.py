"""Report chapter on variational diffusion models (course Section 5.1.4, Fig. 9).

1. The 8-mode ring has a closed-form noised score, so DDPM, DDIM, Heun and
   DPM-Solver++ run with the exact eps-model, no training: the scatter plots
   show what each sampler makes of it at a given number of model evaluations.
2. A DDPM with a small UNet trains for the budget's steps on the 8x8 digits
   through the shared training loop: the forward chain noising test digits,
   and samples along the reverse chain.
"""

from __future__ import annotations

from pathlib import Path

import torch

from ..metrics import sliced_wasserstein2
from ..models.diffusion import (
    ExactMixtureModel,
    ddim_sample,
    ddpm_sample,
    dpmpp_2m_sample,
    heun_sample,
    linear_schedule,
    q_sample,
    ring_mixture,
)
from .plotting import figure, image_grid
from .results import ChapterResult, Measure
from .trained import trained_model

__all__ = ["chapter"]

_CONFIG = Path(__file__).resolve().parents[2] / "configs" / "ddpm_digits.yaml"


def _exact_ring(ctx):
    mix = ring_mixture()
    sched = linear_schedule()
    n = ctx.size(400, 1500)
    g = torch.Generator().manual_seed(0)
    ref = mix.sample(n, g)
    x_T = torch.randn(n, 2, generator=g)
    model = ExactMixtureModel(mix, sched)
    runs = {
        "exact samples": lambda: mix.sample(n, g).float(),
        "DDPM, 1000 NFE": lambda: ddpm_sample(model, sched, x_T, ctx.size(100, 1000), generator=g),
        "DDIM, 10 NFE": lambda: ddim_sample(model, sched, x_T, 10),
        "Heun, 9 NFE": lambda: heun_sample(model, sched, x_T, 9),
        "DPM-Solver++(2M), 10 NFE": lambda: dpmpp_2m_sample(model, sched, x_T, 10),
    }
    if ctx.budget == "tiny":
        runs["DDPM, 100 NFE"] = runs.pop("DDPM, 1000 NFE")
    fig, axes = figure(len(runs), width=2.9, height=3.1)
    numbers = []
    for ax, (name, make) in zip(axes, runs.items()):
        with ctx.clock() as c:
            x = make()
        sw = sliced_wasserstein2(x.double(), ref, 128, torch.Generator().manual_seed(1))
        tv = mix.mode_weight_error(x)
        ax.scatter(x[:, 0], x[:, 1], s=2, alpha=0.5)
        ax.set(xlim=(-4, 4), ylim=(-4, 4), aspect="equal", xlabel="x1", ylabel="x2",
               title=f"{name}\nSW2 {sw:.3f}, mode TV {tv:.3f}")
        numbers.append(Measure(f"{name}: sliced W2 to exact samples", float(sw), "", c.seconds))
    fig.suptitle("exact-score sampling of the 8-mode ring, no training")
    return ctx.figure(fig, "exact_ring_samplers.png", "Samplers driven by the exact noised score "
                      "of the 8-mode ring, each with its number of model evaluations (NFE)."), numbers


def _digits(ctx):
    from ..train.config import load_config

    steps = ctx.size(40, 500, 3000)
    # EMA off: with 0.999 a few hundred steps would still sample mostly the initial weights.
    make = lambda: load_config(_CONFIG, [
        f"train.steps={steps}", f"train.eval_every={ctx.size(steps // 2, steps // 4, steps // 6)}",
        "train.fid_samples=0", "train.batch_size=64", "model.channels=[16,32]",
        f"train.checkpoint_every={steps}", "train.ema_decay=0", f"out_dir={ctx.out_dir / 'run'}",
        "train.progress=false"])
    t = trained_model(ctx, "ddpm_digits", make)
    model, steps = t.model, t.steps
    from ..data import DataConfig, load_dataset

    _, test = load_dataset(DataConfig(name="digits", pixel_range="signed"))
    x0 = test[:6]
    T = model.schedule.T if hasattr(model.schedule, "T") else 1000
    ts = [0, T // 10, T // 4, T // 2, 3 * T // 4, T - 1]
    g = torch.Generator().manual_seed(0)
    noised = [q_sample(model.schedule, x0, torch.full((len(x0),), t), torch.randn(x0.shape, generator=g))
              for t in ts]
    along = []
    with torch.no_grad():
        record = lambda info: along.append(info["x"].clone())
        x_T = torch.randn((6, *model.data_shape), generator=torch.Generator().manual_seed(2))
        from ..models.diffusion import dpmpp_2m_sample as solver

        final = solver(model, model.schedule, x_T, 10, prediction=model.cfg.prediction,
                       clip_x0=model.cfg.data_range if model.cfg.clip_x0 else None,
                       callback=record)
    along = along[:: max(len(along) // 5, 1)][:5] + [final]
    to01 = lambda v: ((v + 1) / 2).clamp(0, 1)
    fig, axes = figure(3, width=3.9, height=3.6)
    fwd = torch.stack([to01(v) for v in noised], 1).reshape(-1, *x0.shape[1:])
    axes[0].imshow(image_grid(fwd, len(ts)).numpy(), cmap="gray_r", vmin=0, vmax=1,
                   interpolation="nearest")
    axes[0].set_title("forward: t = " + ", ".join(str(t) for t in ts), fontsize=8)
    axes[0].axis("off")
    rev = torch.stack([to01(v) for v in along], 1).reshape(-1, *x0.shape[1:])
    axes[1].imshow(image_grid(rev, len(along)).numpy(), cmap="gray_r", vmin=0, vmax=1,
                   interpolation="nearest")
    axes[1].set_title("reverse chain: noise → digit (10 NFE)", fontsize=9)
    axes[1].axis("off")
    bpd = [(r["wall_time"], r["bpd"]) for r in t.records
           if r.get("bpd") is not None and r["wall_time"] > 0]
    if bpd:
        axes[2].plot(*zip(*bpd), "o-")
    axes[2].set(xscale="log", xlabel="training wall-clock seconds", ylabel="test bits per dim",
                title=f"DDPM, {steps} steps")
    from .plotting import log_ticks

    log_ticks(axes[2])
    last = next((r for r in reversed(t.records) if r.get("bpd") is not None), {})
    shown = (f"{last['bpd']:.3g} ± {last['bpd_se']:.2g} (s.e.)" if last.get("bpd_se") is not None
             else bpd[-1][1] if bpd else float("nan"))
    numbers = t.numbers + [Measure("test bits/dim at the end of training", shown, "bits/dim")]
    return t.source, ctx.figure(fig, "ddpm_digits.png", "Fig. 9: the forward chain noising six test digits, "
                      "the reverse chain from noise to digits, and test bits/dim against "
                      "training time."), numbers


def chapter(ctx) -> ChapterResult:
    """Exact-score samplers on the ring, and a small DDPM on digits (Fig. 9)."""
    fig1, n1 = _exact_ring(ctx)
    source, fig2, n2 = _digits(ctx)
    return ChapterResult(
        text=["A diffusion model is a hierarchical VAE whose encoder is fixed: each step mixes "
              "the data with a little Gaussian noise until nothing but noise is left. The model "
              "learns only the reverse steps, by predicting the noise that was added (or, "
              "equivalently, the clean image or the score). Sampling runs the reverse chain from "
              "pure noise; deterministic solvers (DDIM, Heun, DPM-Solver++) take far fewer "
              "steps than the ancestral sampler. With an exact score, as on the ring, only the "
              "sampler's own error remains.",
              f"The digits model is {source}."],
        equation=["q(x_t | x_0) = N(√ᾱ_t x_0, (1 - ᾱ_t) I)",
                  "L_simple = E_{t, x_0, ε} ‖ε - ε_θ(√ᾱ_t x_0 + √(1 - ᾱ_t) ε, t)‖²",
                  "x_{t-1} ~ N(μ̃(x̂_0, x_t), β̃_t I)"],
        figures=[fig1, fig2], numbers=n1 + n2)
