"""Benchmark section ``ebm``: contrastive divergence with ULA, MALA and MH negatives.

Part 1, 8 Gaussians: the committed ``configs/ebm_toy2d.yaml`` run through the
shared training loop for each negative sampler (ULA, MALA, random-walk MH,
each at its config step size, persistent chains in the replay buffer) and,
as the baseline, plain contrastive divergence (CD-10: ULA chains restarted
from the data batch at every step), each with ``SEEDS`` training seeds.
Every evaluation logs KL(true || model) on the 180 x 180 grid over [-4, 4]^2
against training wall time. The KL swings from one evaluation to the next,
so a run's headline is the median of its last ``TAIL`` evaluations (of the
second half of training), and the table reports the median over seeds with
its range (``_headline.py``). Figures: the curves; the true density beside the
learned ones; samples of each model.

Part 2, digits: ``configs/ebm_digits.yaml`` through the same loop, one
training run; the Fréchet digits distance (``diffusion_course.fid``) of 500
samples against the test split for each of ``SEEDS`` sampling seeds, reported
as the median with its range, beside the metric's floor (test vs train
split); a sample grid.

``DCOURSE_BENCH_WORKERS=N`` (N > 1) runs the 8-Gaussians trainings in N
processes and the digits part in one more, beside them.

Writes ``ebm_toy2d.json``, ``ebm_digits.json``, ``ebm_kl_vs_time.png``,
``ebm_density.png``, ``ebm_samples_toy2d.png``, ``ebm_samples_digits.png``.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import time
import warnings
from pathlib import Path

import sys

import torch

from diffusion_course.data import toy_density
from diffusion_course.metrics import density_grid, grid_mode_mass
from diffusion_course.train import load_config, train
from diffusion_course.atomic import atomic_save_figure
from diffusion_course.train.checkpoint import atomic_write_text
from diffusion_course.train.sample import image_grid

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _headline import fmt_spread, over_seeds, tail_median  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
SEEDS = 5  # headline statistics need at least five
TAIL = 5  # evaluations per run in its headline median
SAMPLERS = {  # name -> overrides; step sizes are each kernel's own scale (see the config)
    "ULA": ["model.sampler=ula", "model.step_size=0.02"],
    "MALA": ["model.sampler=mala", "model.step_size=0.05"],
    "MH": ["model.sampler=mh", "model.step_size=0.3"],
    # the baseline: short ULA chains from the data batch, no buffer (Hinton's CD-k)
    "CD-10 (ULA from data)": ["model.sampler=ula", "model.step_size=0.02", "model.init=data"],
}
BASELINE = "CD-10 (ULA from data)"


def _modes(grid: torch.Tensor) -> dict:
    """How much of a learned 8-Gaussians grid ``(180, 180)`` sits on the true modes.

    Per mode, the mass within two standard deviations of its centre, where the
    true density holds (1 - e^-2)/8 = 0.108; a mode counts as held when the
    model puts at least three quarters of that there. A ring of the modes'
    width puts 0.068 in each disk (0.54 in all, against 0.86): no mode held.
    """
    truth = toy_density("eight_gaussians")
    mass = grid_mode_mass(grid, truth.centers(dtype=torch.float64), 2 * truth.std)
    target = (1 - math.exp(-2.0)) / 8
    return {"held": int((mass >= 0.75 * target).sum()), "disk_mass": float(mass.sum()),
            "true_disk_mass": 8 * target}


def _run(config: str, overrides: list[str], tmp: str):
    cfg = load_config(ROOT / "configs" / config, [f"out_dir={tmp}", "train.progress=false", *overrides])
    start, cpu = time.perf_counter(), time.process_time()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RuntimeWarning)
        result = train(cfg)
    result.cpu_seconds = time.process_time() - cpu  # the machine is shared: wall time is not ours
    return result, time.perf_counter() - start, sorted({str(w.message)[:120] for w in caught})


def _toy_job(name: str, overrides: list[str], seed: int, steps: int) -> dict:
    """One 8-Gaussians training run: its per-seed record (and for seed 0 what the figures need)."""
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        result, seconds, notes = _run("ebm_toy2d.yaml", [f"train.steps={steps}",
                                                         f"train.seed={seed}", *overrides], tmp)
    records = result.records
    grid = result.model.density_grid(180)
    modes = _modes(grid)
    out = {"seed": seed, "modes_held": modes["held"], "cpu_seconds": result.cpu_seconds,
           "mode_disk_mass": modes["disk_mass"], "total_seconds": seconds, "warnings": notes,
           "wall_time": [r["wall_time"] for r in records],
           "step": [r["step"] for r in records],
           "grid_kl": [r["grid_kl"] for r in records],
           "grid_nll": [r["grid_nll"] for r in records],
           "final_grid_kl": records[-1]["grid_kl"],
           # the last TAIL evaluations of the second half of training
           "tail_median_grid_kl": tail_median(
               [r["grid_kl"] for r in records if r["step"] >= steps / 2], TAIL),
           "seconds_per_step": records[-1]["wall_time"] / max(records[-1]["step"], 1)}
    print(f"  ebm {name} seed {seed}: KL median of last {TAIL} evaluations "
          f"{out['tail_median_grid_kl']:.3f}, final {out['final_grid_kl']:.3f}, "
          f"modes held {modes['held']}/8, {seconds:.0f} s ({result.cpu_seconds:.0f} CPU s)",
          flush=True)
    figures = None
    if seed == 0:
        figures = {"grid": grid, "sample_steps": result.model.cfg.sample_steps,
                   "samples": result.model.sample(1000, generator=torch.Generator().manual_seed(0))}
    return {"record": out, "figures": figures}


def _toy(out_dir: Path, quick: bool) -> tuple[str, dict]:
    steps = 150 if quick else 1500
    jobs = [(name, overrides, seed, steps) for name, overrides in SAMPLERS.items()
            for seed in range(SEEDS)]
    workers = int(os.environ.get("DCOURSE_BENCH_WORKERS", "1"))
    if workers > 1:  # independent runs; each worker process uses one thread
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(workers) as pool:
            done = list(pool.map(_toy_job, *zip(*jobs)))
    else:
        done = [_toy_job(*job) for job in jobs]
    runs, figures = {}, {}
    for name, overrides in SAMPLERS.items():
        mine = [d for job, d in zip(jobs, done) if job[0] == name]
        per_seed = [d["record"] for d in mine]
        figures[name] = mine[0]["figures"]
        first = per_seed[0]
        runs[name] = {"overrides": overrides, "seeds": per_seed,
                      "headline_grid_kl": over_seeds([r["tail_median_grid_kl"] for r in per_seed]),
                      "final_grid_kl_over_seeds": over_seeds([r["final_grid_kl"] for r in per_seed]),
                      "modes_held": over_seeds([r["modes_held"] for r in per_seed]),
                      "mode_disk_mass": over_seeds([r["mode_disk_mass"] for r in per_seed]),
                      # seed 0's curve, for the figures
                      "wall_time": first["wall_time"], "grid_kl": first["grid_kl"],
                      "final_grid_kl": first["final_grid_kl"],
                      "seconds_per_step": sum(r["seconds_per_step"] for r in per_seed) / SEEDS,
                      "cpu_seconds_per_step": sum(r["cpu_seconds"] for r in per_seed) / (SEEDS * steps)}
    atomic_write_text(out_dir / "ebm_toy2d.json", json.dumps(
        {"steps": steps, "seeds": SEEDS, "tail": TAIL, "runs": runs}, indent=1))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    for name, run in runs.items():
        line, = ax.plot(run["wall_time"], run["grid_kl"], marker="o", ms=3, label=f"{name} (seed 0)")
        for other in run["seeds"][1:]:
            ax.plot(other["wall_time"], other["grid_kl"], color=line.get_color(), alpha=0.3, lw=0.8)
    ax.set_yscale("log")
    ax.set_xlabel("training wall time (s)")
    ax.set_ylabel("KL(true || model), 180x180 grid")
    ax.set_title("EBM on 8 Gaussians: negatives by sampler")
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    fig.tight_layout()
    atomic_save_figure(fig, out_dir / "ebm_kl_vs_time.png", dpi=100)

    box = (-4.0, 4.0, -4.0, 4.0)
    true = density_grid(lambda x: toy_density("eight_gaussians").log_prob(x).double(), box, 180)
    panels = [("true", true)] + [(n, f["grid"]) for n, f in figures.items()]
    fig, axes = plt.subplots(1, len(panels), figsize=(3.0 * len(panels), 3.4), layout="constrained")
    for ax, (name, grid) in zip(axes, panels):
        ax.imshow(grid.T.numpy(), origin="lower", extent=box, cmap="viridis")  # [ix, iy] -> rows y
        kl = ("" if name == "true" else
              f"\nseed 0: KL {runs[name]['seeds'][0]['tail_median_grid_kl']:.3f} (last {TAIL}), "
              f"{runs[name]['seeds'][0]['modes_held']}/8 modes")
        ax.set_title(f"{name}{kl}", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    atomic_save_figure(fig, out_dir / "ebm_density.png", dpi=100)

    fig, axes = plt.subplots(1, len(figures), figsize=(3.0 * len(figures), 3.4), layout="constrained")
    for ax, (name, fig_data) in zip(axes, figures.items()):
        x = fig_data["samples"].numpy()
        ax.scatter(x[:, 0], x[:, 1], s=1, alpha=0.5)
        ax.set_xlim(-4, 4)
        ax.set_ylim(-4, 4)
        ax.set_aspect("equal")
        ax.set(xlabel="x1", ylabel="x2")
        ax.set_title(f"{name}:\n{fig_data['sample_steps']} steps from noise", fontsize=9)
    atomic_save_figure(fig, out_dir / "ebm_samples_toy2d.png", dpi=100)

    rows = "\n".join(
        f"| {n} | {' '.join(r['overrides'])} | {fmt_spread(r['headline_grid_kl'])} | "
        f"{fmt_spread(r['final_grid_kl_over_seeds'])} | {fmt_spread(r['modes_held'], 0)} | "
        f"{fmt_spread(r['mode_disk_mass'], 2)} | {1e3 * r['seconds_per_step']:.1f} | "
        f"{1e3 * r['cpu_seconds_per_step']:.1f} |"
        for n, r in runs.items())
    per_seed_rows = "\n".join(
        f"| {n} | " + " | ".join(f"{s['tail_median_grid_kl']:.3f} ({s['final_grid_kl']:.3f})"
                                 for s in r["seeds"]) + " |" for n, r in runs.items())
    text = (f"### 8 Gaussians, {steps} CD steps per sampler, {SEEDS} seeds\n\n"
            f"KL(true || model) on the grid, evaluated every {runs[BASELINE]['seeds'][0]['step'][1]} "
            f"steps. Headline: per run the median of its last {TAIL} evaluations in the second "
            "half of training (the KL swings between evaluations), then the median over seeds "
            "[min, max]; beside it the same statistics of the single final evaluation. Modes held: "
            "of the 8 true modes, how many carry at least 3/4 of their true mass within two "
            "standard deviations of the centre (final model); disk mass: the model's total mass in "
            f"those 8 disks (true: {_modes_true():.2f}).\n\n"
            f"| negatives | overrides of configs/ebm_toy2d.yaml | KL, median of last {TAIL} evals | "
            "final KL | modes held | disk mass | wall ms / step | CPU ms / step |\n"
            "|---|---|---|---|---|---|---|---|\n" + rows
            + "\n\n" + _compare(runs) + "\n\n"
            f"Per seed, KL median of the last {TAIL} evaluations (final evaluation):\n\n"
            "| negatives | " + " | ".join(f"seed {i}" for i in range(SEEDS)) + " |\n"
            + "|---" * (SEEDS + 1) + "|\n" + per_seed_rows + "\n\n"
            "![KL against wall time](ebm_kl_vs_time.png)\n\n"
            "`ebm_kl_vs_time.png`: KL(true || model) on the grid (log scale) against training "
            "wall time, seed 0 marked and the other seeds faint, one colour per negative "
            "sampler. `ebm_density.png`: the true density, then each learned exp(f) (seed 0) "
            "normalized on the same cells, titled with seed 0's headline KL and modes held. "
            "`ebm_samples_toy2d.png`: 1000 samples of each seed-0 model, chains from uniform "
            "noise. Times: wall ms per training step (evaluations included) and CPU ms of this "
            "process per step, means over seeds; the machine is shared, so the CPU column is the "
            "one to compare.\n")
    return text, runs


def _modes_true() -> float:
    """Mass of the true 8-Gaussians density in the disks of ``_modes``."""
    return 1 - math.exp(-2.0)


def _compare(runs: dict) -> str:
    """One sentence per persistent-chain sampler: its headline against the plain-CD baseline."""
    base = runs[BASELINE]["headline_grid_kl"]
    parts = []
    for name, r in runs.items():
        if name == BASELINE:
            continue
        h = r["headline_grid_kl"]
        if not (h["n"] and base["n"]):
            continue
        if h["max"] < base["min"]:
            verdict = "below the baseline on every seed (the ranges do not overlap)"
        elif h["median"] < base["median"]:
            verdict = (f"median {base['median'] - h['median']:.3f} below the baseline's, but the "
                       "ranges overlap")
        else:
            verdict = f"median {h['median'] - base['median']:.3f} above the baseline's"
        parts.append(f"{name}: {verdict}")
    return (f"Against plain CD ({BASELINE}, median {base['median']:.3f} "
            f"[{base['min']:.3f}, {base['max']:.3f}]): " + "; ".join(parts) + ".")


def _digits(out_dir: Path, quick: bool) -> str:
    from diffusion_course.data import DataConfig, load_dataset
    from diffusion_course.fid import frechet_digits_distance, frechet_floor

    steps = 100 if quick else 2000
    _, test = load_dataset(DataConfig(name="digits"))
    # one training run (2000 steps cost minutes on a shared core); the spread is over sampling
    with tempfile.TemporaryDirectory() as tmp:
        result, seconds, notes = _run("ebm_digits.yaml", [f"train.steps={steps}"], tmp)
    model0 = result.model
    curve = [(r["wall_time"], r.get("fd")) for r in result.records]
    per_seed, samples0 = [], None
    for seed in range(SEEDS):
        samples = model0.sample(500, generator=torch.Generator().manual_seed(1 + seed))
        per_seed.append({"sampling_seed": seed, "fd": frechet_digits_distance(samples, test)})
        print(f"  ebm digits sampling seed {seed}: FD {per_seed[-1]['fd']:.3f}", flush=True)
        if seed == 0:
            samples0 = samples
    floor = frechet_floor()
    fd_stats = over_seeds([r["fd"] for r in per_seed])
    tail_fd = tail_median([f for _, f in curve], 3)
    atomic_write_text(out_dir / "ebm_digits.json", json.dumps(
        {"steps": steps, "sampling_seeds": SEEDS, "training_runs": 1, "fd": fd_stats,
         "tail_median_logged_fd": tail_fd, "fd_floor": floor, "sampling": per_seed,
         "total_seconds": seconds, "cpu_seconds": result.cpu_seconds,
         "train_seconds": result.records[-1]["wall_time"], "fd_vs_wall_time": curve,
         "warnings": notes}, indent=1))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grid = image_grid(samples0[:64])
    fig, ax = plt.subplots(figsize=(4, 4))
    ax.imshow(grid[0].numpy(), cmap="gray", vmin=0, vmax=1, interpolation="nearest")
    ax.axis("off")
    ax.set_title(f"EBM digits (sampling seed 0), FD {per_seed[0]['fd']:.2f} (floor {floor:.2f})",
                 fontsize=9)
    fig.tight_layout()
    atomic_save_figure(fig, out_dir / "ebm_samples_digits.png", dpi=100)
    cfg = model0.cfg
    return (f"### Digits, {steps} CD steps (configs/ebm_digits.yaml), {SEEDS} sampling seeds\n\n"
            f"Fréchet digits distance of 500 samples to the test split: "
            f"**{fmt_spread(fd_stats)}**, median [min, max] over {SEEDS} sampling seeds of one "
            "trained model (the spread covers sampling and the metric's noise, not training: "
            f"one training run costs {result.records[-1]['wall_time']:.0f} s here, five more than "
            "this section's budget on a shared machine). Per sampling seed: "
            + ", ".join(f"{r['fd']:.2f}" for r in per_seed)
            + f". The metric's floor, test vs train split: {floor:.3f}. The median of the run's "
            f"last 3 logged evaluations (500 samples each, during training): {tail_fd:.3f}. "
            f"Negatives by `{cfg.sampler}` (step {cfg.step_size:g}, noise {cfg.noise_scale:g}). "
            f"`ebm_samples_digits.png`: 64 samples of sampling seed 0 ({cfg.sample_steps} steps "
            f"from {cfg.sample_from}, clamped to [0, 1]).\n")


def run(out_dir: Path, quick: bool = False) -> str:
    """Run both parts, write JSON and PNG files into ``out_dir``, return the Markdown section."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
    if int(os.environ.get("DCOURSE_BENCH_WORKERS", "1")) > 1:  # digits beside the toy runs
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(1) as side:
            digits = side.submit(_digits, out_dir, quick)
            toy_text, runs = _toy(out_dir, quick)
            digits_text = digits.result()
    else:
        toy_text, runs = _toy(out_dir, quick)
        digits_text = _digits(out_dir, quick)
    best = min(runs, key=lambda n: runs[n]["headline_grid_kl"]["median"])
    finite = all(math.isfinite(r["headline_grid_kl"]["median"]) for r in runs.values())
    summary = (f"Lowest headline KL on 8 Gaussians: {best} "
               f"({fmt_spread(runs[best]['headline_grid_kl'])}). " if finite else "")
    return ("## Energy-based models (contrastive divergence)\n\n"
            "The EBM p(x) = exp(f(x))/Z is trained by contrastive divergence; the negatives are "
            "drawn by the sampler core's kernels with the EBM as target (8 Gaussians: persistent "
            "chains in a replay buffer; digits: short-run chains from noise). "
            f"{summary}Timings are on this machine's shared CPU.\n\n"
            + toy_text + "\n![densities](ebm_density.png)\n\n" + digits_text
            + "\n![digit samples](ebm_samples_digits.png)\n")
