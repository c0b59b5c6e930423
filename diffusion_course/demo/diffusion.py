"""Report chapter on variational diffusion models (course Section 5.1.4, Fig. 9).

1. The 8-mode ring has a closed-form noised score, so DDPM, DDIM, Heun and
   DPM-Solver++ run with the exact eps-model, no training: the scatter plots
   show what each sampler makes of it at a given number of model evaluations.
2. A DDPM with a small UNet on the 8x8 digits (the shipped one, or trained for
   the budget's steps through the shared training loop): the forward chain
   noising test digits, and samples along the reverse chain.
3. A continuous-time VDM with a learned noise schedule on the same digits
   (shipped, or trained likewise): its samples, its learned log-SNR against
   its starting line and the DDPM's cosine schedule, and both models' test
   bits/dim against training time.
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
_VDM_CONFIG = _CONFIG.with_name("vdm_digits.yaml")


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
    return t, ctx.figure(fig, "ddpm_digits.png", "Fig. 9: the forward chain noising six test digits, "
                      "the reverse chain from noise to digits, and test bits/dim against "
                      "training time."), numbers


def _bpd_curve(records: list[dict]) -> list[tuple[float, float]]:
    """(training seconds, test bits/dim) of a training log, the untimed first record dropped."""
    return [(r["wall_time"], r["bpd"]) for r in records
            if r.get("bpd") is not None and r["wall_time"] > 0]


def _vdm(ctx, ddpm):
    """The VDM on digits: samples, its learned schedule, bits/dim beside the DDPM's."""
    from ..models.diffusion import LinearGamma, dpmpp_2m_sample
    from ..train.config import load_config
    from .plotting import log_ticks

    steps = ctx.size(40, 500, 3000)
    make = lambda: load_config(_VDM_CONFIG, [
        f"train.steps={steps}", f"train.eval_every={ctx.size(steps // 2, steps // 4, steps // 6)}",
        "train.fid_samples=0", "train.batch_size=64", "model.channels=[16,32]",
        f"train.checkpoint_every={steps}", "train.ema_decay=0", f"out_dir={ctx.out_dir / 'vdm_run'}",
        "train.progress=false"])
    t = trained_model(ctx, "vdm_digits", make)
    model = t.model
    nfe = model.cfg.nfe
    with torch.no_grad(), ctx.clock() as c:
        x_T = torch.randn((24, *model.data_shape), generator=torch.Generator().manual_seed(3))
        x = dpmpp_2m_sample(model, model.schedule, x_T, nfe, prediction=model.cfg.prediction)
    fig, axes = figure(3, width=3.9, height=3.6)
    axes[0].imshow(image_grid(((x + 1) / 2).clamp(0, 1), 6).numpy(), cmap="gray_r", vmin=0,
                   vmax=1, interpolation="nearest")
    axes[0].set_title(f"VDM samples (DPM-Solver++, {nfe} NFE)", fontsize=9)
    axes[0].axis("off")
    grid = torch.linspace(0.0, 1.0, 101, dtype=torch.float64)
    with torch.no_grad():
        learned = model.schedule.log_snr(grid.float()).double()
        start = LinearGamma(model.cfg.gamma_min, model.cfg.gamma_max).log_snr(grid)
        T = ddpm.model.schedule.T
        cosine = ddpm.model.schedule.log_snr((grid * (T - 1)).round().long()).double()
    axes[1].plot(grid, learned, label="VDM, learned")
    axes[1].plot(grid, start, ":", label="VDM, at the start of training")
    axes[1].plot(grid, cosine, "--", label=f"DDPM, cosine ({T} steps)")
    axes[1].set(xlabel="diffusion time t (DDPM: step / T)", ylabel="log SNR(t) = -γ(t)",
                title="noise schedules")
    axes[1].legend(fontsize=7)
    for label, rec in (("DDPM", ddpm.records), ("VDM", t.records)):
        pts = _bpd_curve(rec)
        if pts:
            axes[2].plot(*zip(*pts), "o-", label=label)
    axes[2].set(xscale="log", xlabel="training wall-clock seconds", ylabel="test bits per dim",
                title=f"DDPM {ddpm.steps} vs VDM {t.steps} steps")
    axes[2].legend(fontsize=8)
    log_ticks(axes[2])
    final = _bpd_curve(t.records)
    with torch.no_grad():
        g0, g1 = (float(v) for v in model.schedule.gamma(torch.tensor([0.0, 1.0])))
    numbers = t.numbers + [
        Measure(f"24 samples, DPM-Solver++(2M), {nfe} NFE", "done", "", c.seconds),
        Measure("test bits/dim at the end of training (its log)",
                final[-1][1] if final else float("nan"), "bits/dim"),
        Measure("learned log-SNR at t = 0 and t = 1", f"{-g0:.2f}, {-g1:.2f}",
                f"(started at {-model.cfg.gamma_min:g}, {-model.cfg.gamma_max:g})")]
    return t, ctx.figure(fig, "vdm_digits.png", "The VDM on digits: samples from noise in "
                         f"{nfe} network evaluations; its learned log-SNR schedule against its "
                         "starting line and the DDPM's cosine schedule; test bits/dim of both "
                         "models against training time (each run on its own clock: the machine's load "
                         "differed between them)."), numbers


def chapter(ctx) -> ChapterResult:
    """Exact-score samplers on the ring, a small DDPM (Fig. 9) and a VDM on digits."""
    fig1, n1 = _exact_ring(ctx)
    ddpm, fig2, n2 = _digits(ctx)
    vdm, fig3, n3 = _vdm(ctx, ddpm)
    return ChapterResult(
        text=["A diffusion model is a hierarchical VAE whose encoder is fixed: each step mixes "
              "the data with a little Gaussian noise until nothing but noise is left. The model "
              "learns only the reverse steps, by predicting the noise that was added (or, "
              "equivalently, the clean image or the score). Sampling runs the reverse chain from "
              "pure noise; deterministic solvers (DDIM, Heun, DPM-Solver++) take far fewer "
              "steps than the ancestral sampler. With an exact score, as on the ring, only the "
              "sampler's own error remains.",
              f"The digits DDPM is {ddpm.source}.",
              "A variational diffusion model (VDM) takes the chain to continuous time and "
              "writes the noise level as a signal-to-noise ratio SNR(t) = exp(-γ(t)). Its "
              "ELBO then depends on the schedule only through its two ends, so γ can be "
              "learned: the ends by the ELBO, the shape in between to make the estimate's "
              "variance small. It is trained on the ELBO itself rather than the simple loss, "
              f"which is what its bits/dim measure. The digits VDM is {vdm.source}."],
        equation=["q(x_t | x_0) = N(√ᾱ_t x_0, (1 - ᾱ_t) I)",
                  "L_simple = E_{t, x_0, ε} ‖ε - ε_θ(√ᾱ_t x_0 + √(1 - ᾱ_t) ε, t)‖²",
                  "x_{t-1} ~ N(μ̃(x̂_0, x_t), β̃_t I)",
                  "VDM: z_t = α_t x + σ_t ε,   α_t² = sigmoid(-γ(t)),   σ_t² = sigmoid(γ(t))",
                  "L_∞ = ½ E_{t ~ U(0, 1), ε} [γ'(t) ‖ε - ε̂_θ(z_t; t)‖²]"],
        figures=[fig1, fig2, fig3], numbers=n1 + n2 + n3)
