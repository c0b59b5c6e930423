"""Report chapter on score-based generative models (course Section 5.3): annealed Langevin
and the probability-flow ODE with the exact score.

The 8-mode ring's noised score is known in closed form, so no network is trained:

1. NCSN's annealed Langevin dynamics (the core's ``AnnealedLangevin`` kernel)
   on geometric noise levels from the data's largest pairwise distance down
   to 0.01: the chains at a few levels, and the levels themselves;
2. the probability-flow ODE of the VE SDE from prior draws to the data
   (Heun), with its trajectories drawn, and its sliced W2 against wall time
   for a few step counts;
3. a trained score network on eight Gaussians (``configs/score_toy2d.yaml``: the
   model shipped in ``diffusion_course.pretrained``, or trained here), sampled by
   the predictor-corrector, with its held-out loss against training time.
"""

from __future__ import annotations

from pathlib import Path

import torch

from ..metrics import sliced_wasserstein2
from ..models.diffusion import ExactMixtureModel, ring_mixture
from ..models.score import VESDE, annealed_langevin_sample, pf_ode_sample, sigma_max_from_data
from .plotting import figure, log_ticks
from .results import ChapterResult, Measure
from .trained import trained_model

__all__ = ["chapter"]

_CONFIG = Path(__file__).resolve().parents[2] / "configs" / "score_toy2d.yaml"
_BOX = dict(xlim=(-5, 5), ylim=(-5, 5), aspect="equal", xlabel="x₁", ylabel="x₂")


def _sw2(x, ref) -> float:
    return sliced_wasserstein2(x, ref, 128, torch.Generator().manual_seed(3))


def _annealed(ctx, mix, sde, ref, n):
    levels, steps = ctx.size(10, 30, 60), 5
    model = ExactMixtureModel(mix, sde)
    snaps: dict[float, torch.Tensor] = {}
    record = lambda info: snaps.setdefault(info["sigma"], info["x"].clone())
    x0 = sde.prior_sample((n, 2), torch.Generator().manual_seed(1), dtype=torch.float64)
    with ctx.clock() as c:
        x = annealed_langevin_sample(model, sde, x0, levels * steps + 1, steps_per_level=steps,
                                     eps=2e-4, generator=torch.Generator().manual_seed(2),
                                     callback=record)
    sigmas = [s for s in snaps if s > 0]
    show = [sigmas[0], sigmas[len(sigmas) // 3], sigmas[2 * len(sigmas) // 3], 0.0]
    fig, axes = figure(len(show) + 1, width=3.4, height=3.4)
    for ax, s in zip(axes, show):
        pts = (snaps[s] if s > 0 else x).float()
        ax.scatter(pts[:, 0], pts[:, 1], s=2, alpha=0.5)
        ax.set(**_BOX, title="after the final denoising step" if s == 0 else f"entering σ = {s:.3g}")
    axes[-1].semilogy(range(1, len(sigmas) + 1), sigmas, "o-", ms=3)
    axes[-1].set(xlabel="level i", ylabel="σ_i", title=f"{levels} levels, {steps} steps each")
    sw, tv = _sw2(x, ref), mix.mode_weight_error(x)
    fig_ = ctx.figure(fig, "annealed_langevin.png",
                      f"Annealed Langevin dynamics with the exact noised score of the 8-mode ring: "
                      f"the chains entering a few of the {levels} noise levels, and the levels.")
    numbers = [Measure(f"annealed Langevin ({levels * steps + 1} NFE): sliced W2", sw, "", c.seconds),
               Measure("annealed Langevin: mode-weight TV", tv)]
    return fig_, numbers


def _flow(ctx, mix, sde, ref, n, floor):
    model = ExactMixtureModel(mix, sde)
    x_T = sde.prior_sample((n, 2), torch.Generator().manual_seed(4), dtype=torch.float64)
    path, curve, numbers = [], [], []
    for nfe in ctx.size((5, 11, 21), (5, 11, 21, 41), (5, 11, 21, 41, 81)):
        keep = nfe == 41 or (ctx.budget == "tiny" and nfe == 21)
        cb = (lambda info: path.append(info["x"][:200].clone())) if keep else None
        with ctx.clock() as c:
            x = pf_ode_sample(model, sde, x_T, nfe, method="heun", coordinates="ddim", callback=cb)
        sw = _sw2(x, ref)
        curve.append((c.seconds, sw, nfe))
        numbers.append(Measure(f"PF-ODE Heun, {nfe} NFE: sliced W2", sw, "", c.seconds))
        if keep:
            final, final_nfe, final_sw = x, nfe, sw
    traj = torch.stack(path).float()                                    # (steps, 200, 2)
    fig, axes = figure(3, width=3.6, height=3.6)
    for k in range(traj.shape[1]):
        axes[0].plot(traj[:, k, 0], traj[:, k, 1], lw=0.4, alpha=0.5, color="C0")
    axes[0].scatter(traj[-1, :, 0], traj[-1, :, 1], s=4, color="C3", zorder=3)
    axes[0].set(**_BOX, title="PF-ODE paths, prior to data")
    axes[1].scatter(final[:, 0], final[:, 1], s=2, alpha=0.5)
    axes[1].set(**_BOX, title=f"Heun, {final_nfe} NFE: SW2 {final_sw:.3f}")
    t, e, _ = zip(*curve)
    axes[2].loglog(t, e, "o-", ms=4, label="PF-ODE, Heun")
    axes[2].axhline(floor, color="gray", ls="--", lw=1, label="two exact sample sets")
    axes[2].legend(fontsize=8)
    for ti, ei, k in curve:
        axes[2].annotate(f"{k} NFE", (ti, ei), textcoords="offset points", xytext=(4, 4), fontsize=8)
    axes[2].set(xlabel="wall-clock seconds", ylabel="sliced W2 to the data", title="error against time")
    # Three time labels: four spread over the short times of a tiny run (0.008 to 0.05 s)
    # print over each other in this 3.6-inch panel. The errors are labelled at their values.
    log_ticks(axes[2], num=3)
    log_ticks(axes[2], sorted({float(f"{v:.2g}") for v in e}), axis="y")
    fig_ = ctx.figure(fig, "pf_ode.png", "The probability-flow ODE of the VE SDE integrated by "
                      "Heun's method from prior draws: 200 trajectories, the samples, and the "
                      "sliced W2 against wall time for a few step counts.")
    return fig_, numbers


def _trained(ctx):
    from ..data import load_dataset
    from ..train import load_config

    steps = ctx.size(100, 1000, 4000)
    overrides = [f"train.steps={steps}", f"train.eval_every={max(steps // 5, 1)}",
                 f"train.checkpoint_every={steps}", "train.progress=false",
                 f"out_dir={ctx.out_dir / 'run'}"]
    make = lambda: load_config(_CONFIG, overrides)
    t = trained_model(ctx, "score_toy2d", make)
    _, test = load_dataset(make().data)
    test = test[:ctx.size(400, 1000, len(test))]
    nfe = ctx.size(40, 100, 200)
    with ctx.clock() as c:
        x = t.model.sample(len(test), generator=torch.Generator().manual_seed(7), nfe=nfe)
    sw = _sw2(x.double(), test.double())
    fig, axes = figure(3, width=3.4, height=3.4)
    axes[0].scatter(test[:, 0], test[:, 1], s=2, alpha=0.5)
    axes[0].set(**_BOX, title=f"held-out data ({len(test)})")
    axes[1].scatter(x[:, 0], x[:, 1], s=2, alpha=0.5, color="C1")
    axes[1].set(**_BOX, title=f"predictor-corrector, {nfe} NFE")
    key = t.model.cfg.loss
    curve = [(r["wall_time"], r[key]) for r in t.records
             if r.get(key) is not None and r.get("wall_time", 0) > 0]
    if curve:
        axes[2].plot(*zip(*curve), "o-")
    axes[2].set(xscale="log", xlabel="training seconds", ylabel=f"held-out {key} loss",
                title="error against time")
    log_ticks(axes[2])
    fig_ = ctx.figure(fig, "score_trained.png", "A trained score network on eight Gaussians "
                      f"({t.source.split(' (')[0]}): held-out data, predictor-corrector samples, "
                      "and the held-out loss against training time.")
    numbers = t.numbers + [Measure(f"trained score network, PC sampler ({nfe} NFE): sliced W2 to "
                                   "held-out data", sw, "", c.seconds)]
    return fig_, numbers, t.source


def chapter(ctx) -> ChapterResult:
    """Annealed Langevin and the PF-ODE on the 8-mode ring with the exact score."""
    mix, n = ring_mixture(), ctx.size(400, 1500, 4000)
    ref = mix.sample(n, torch.Generator().manual_seed(0))
    sigma_max = sigma_max_from_data(mix.sample(5000, torch.Generator().manual_seed(5)))
    sde = VESDE(0.01, sigma_max)
    fig_a, numbers = _annealed(ctx, mix, sde, ref, n)
    floor = _sw2(mix.sample(n, torch.Generator().manual_seed(6)), ref)
    fig_f, more = _flow(ctx, mix, sde, ref, n, floor)
    numbers = [Measure("σ_max from the data's largest pairwise distance", sigma_max)] + numbers + more
    numbers.append(Measure("a second exact sample set: sliced W2 (the metric's floor)", floor))
    fig_t, more, source = _trained(ctx)
    numbers += more
    return ChapterResult(
        text=["A score-based model learns the score ∇ log p_σ(x) of the data blurred by Gaussian "
              "noise of every level σ. Sampling then follows the scores from a wide Gaussian down "
              "to the data: annealed Langevin dynamics runs a few Langevin steps at each of a "
              "geometric ladder of noise levels (NCSN), and the probability-flow ODE moves every "
              "point deterministically along the same family of densities (the VE SDE's "
              "noise-free twin).",
              "Here the data is the 8-mode ring, whose noised score is known in closed form, so "
              "no network is trained and the samplers' own error is what is measured: sliced "
              f"W2 against {n} exact draws. The largest noise level comes from the data's largest "
              "pairwise distance; the dashed floor is the distance between two exact sample sets.",
              "Last, a score network trained by denoising score matching on eight Gaussians "
              f"replaces the exact score: {source}."],
        equation=["x_{i+1} = x_i + h_σ ∇ log p_σ(x_i) + √(2 h_σ) z_i,   h_σ = ε σ² / σ_L²",
                  "dx/dt = -½ g(t)² ∇ log p_t(x)   (VE SDE: g(t)² = dσ(t)²/dt)"],
        figures=[fig_a, fig_f, fig_t], numbers=numbers)
