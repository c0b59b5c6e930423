"""Demo segment ``score``: annealed Langevin and the probability-flow ODE with the exact score.

The 8-mode ring's noised score is known in closed form, so no network is trained:

1. NCSN's annealed Langevin dynamics (the core's ``AnnealedLangevin`` kernel)
   on geometric noise levels from the data's largest pairwise distance down
   to 0.01: the chains at a few levels, and the levels themselves;
2. the probability-flow ODE of the VE SDE from prior draws to the data
   (Heun), with its trajectories drawn.

``run(out_dir)`` writes the figures and ``numbers.json`` and returns one line per
number or file, for the summary.
"""

from __future__ import annotations

from pathlib import Path

import torch

from diffusion_course.atomic import atomic_save_figure, atomic_write_json
from diffusion_course.metrics import sliced_wasserstein2
from diffusion_course.models.diffusion import ExactMixtureModel, ring_mixture
from diffusion_course.models.score import (VESDE, annealed_langevin_sample, pf_ode_sample,
                                           sigma_max_from_data)

__all__ = ["run"]


def _annealed(mix, sde, ref, n, plt, out_dir: Path) -> tuple[dict, list[str]]:
    levels, steps = 30, 5
    model = ExactMixtureModel(mix, sde)
    snaps: dict[float, torch.Tensor] = {}
    record = lambda info: snaps.setdefault(info["sigma"], info["x"].clone())
    x0 = sde.prior_sample((n, 2), torch.Generator().manual_seed(1), dtype=torch.float64)
    x = annealed_langevin_sample(model, sde, x0, levels * steps + 1, steps_per_level=steps,
                                 eps=2e-4, generator=torch.Generator().manual_seed(2),
                                 callback=record)
    sigmas = [s for s in snaps if s > 0]
    show = [sigmas[0], sigmas[len(sigmas) // 3], sigmas[2 * len(sigmas) // 3], 0.0]
    fig, axes = plt.subplots(1, len(show) + 1, figsize=(4 * (len(show) + 1), 4))
    for ax, s in zip(axes, show):
        pts = (snaps[s] if s > 0 else x).float()
        ax.scatter(pts[:, 0], pts[:, 1], s=2, alpha=0.5)
        ax.set(xlim=(-5, 5), ylim=(-5, 5), aspect="equal",
               title="after the final denoising step" if s == 0 else f"entering sigma = {s:.3g}")
    axes[-1].semilogy(range(1, len(sigmas) + 1), sigmas, "o-", ms=3)
    axes[-1].set(xlabel="level i", ylabel="sigma_i", title=f"{levels} geometric levels, "
                 f"{steps} steps each")
    fig.tight_layout()
    atomic_save_figure(fig, out_dir / "annealed_langevin.png", dpi=100)
    sw = sliced_wasserstein2(x, ref, 128, torch.Generator().manual_seed(3))
    numbers = {"sigma_max": sde.sigma_max, "annealed_langevin_sw2": sw,
               "annealed_langevin_mode_tv": mix.mode_weight_error(x)}
    return numbers, [f"    annealed Langevin ({levels * steps + 1} NFE): sliced W2 {sw:.3f}, "
                     f"mode-weight TV {numbers['annealed_langevin_mode_tv']:.3f}",
                     f"    wrote {out_dir / 'annealed_langevin.png'}"]


def _flow(mix, sde, ref, n, plt, out_dir: Path) -> tuple[dict, list[str]]:
    model = ExactMixtureModel(mix, sde)
    path = []
    x_T = sde.prior_sample((n, 2), torch.Generator().manual_seed(4), dtype=torch.float64)
    x = pf_ode_sample(model, sde, x_T, 41, method="heun", coordinates="ddim",
                      callback=lambda info: path.append(info["x"][:200].clone()))
    traj = torch.stack(path).float()                                    # (steps, 200, 2)
    fig, axes = plt.subplots(1, 2, figsize=(9, 4.5))
    for k in range(traj.shape[1]):
        axes[0].plot(traj[:, k, 0], traj[:, k, 1], lw=0.4, alpha=0.5, color="C0")
    axes[0].scatter(traj[-1, :, 0], traj[-1, :, 1], s=4, color="C3", zorder=3)
    axes[0].set(xlim=(-5, 5), ylim=(-5, 5), aspect="equal",
                title="PF-ODE trajectories, prior to data (200 of them)")
    axes[1].scatter(x[:, 0], x[:, 1], s=2, alpha=0.5)
    sw = sliced_wasserstein2(x, ref, 128, torch.Generator().manual_seed(3))
    axes[1].set(xlim=(-5, 5), ylim=(-5, 5), aspect="equal",
                title=f"PF-ODE Heun, 41 NFE: SW2 {sw:.3f}")
    fig.tight_layout()
    atomic_save_figure(fig, out_dir / "pf_ode.png", dpi=100)
    return {"pf_ode_heun41_sw2": sw}, [f"    PF-ODE Heun (41 NFE): sliced W2 {sw:.3f}",
                                       f"    wrote {out_dir / 'pf_ode.png'}"]


def run(out_dir: Path) -> list[str]:
    """Write the segment's figures and numbers into ``out_dir``; return summary lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    mix, n = ring_mixture(), 1500
    ref = mix.sample(n, torch.Generator().manual_seed(0))
    sigma_max = sigma_max_from_data(mix.sample(5000, torch.Generator().manual_seed(5)))
    sde = VESDE(0.01, sigma_max)
    numbers, lines = _annealed(mix, sde, ref, n, plt, out_dir)
    more, more_lines = _flow(mix, sde, ref, n, plt, out_dir)
    numbers.update(more)
    floor = sliced_wasserstein2(mix.sample(n, torch.Generator().manual_seed(6)), ref, 128,
                                torch.Generator().manual_seed(3))
    numbers["exact_sw2_floor"] = floor
    atomic_write_json(out_dir / "numbers.json", numbers)
    return ["score:", f"    sigma_max from the data's largest pairwise distance: {sigma_max:.2f}",
            *lines, *more_lines, f"    (a second exact sample set: sliced W2 {floor:.3f})",
            f"    wrote {out_dir / 'numbers.json'}"]
