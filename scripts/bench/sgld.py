"""SGLD benchmark section: the four worked problems, side by side.

* mixture: time for SGLD to reach a total variation of 0.2 against the exact
  grid posterior (the paper's schedule, batch 1, and the same with batch 10),
  over ``SEEDS`` seeds: the headline is the median with its range
  (``_headline.py``); the figures are seed 0's;
* linreg: covariance inflation at constant steps, measured against the closed form;
* bnn: SGLD and SGHMC ensembles against SGD/MAP trained for the same wall time
  (accuracy, NLL, ECE);
* wells: deep-well occupancy, SGD vs SGLD.

Writes ``sgld_*.json`` and ``sgld_*.png`` into ``out_dir`` and returns the Markdown.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from pathlib import Path

import sys

import torch

from diffusion_course.bayes import bnn, linreg, mixture, wells

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _headline import fmt_spread, over_seeds  # noqa: E402

SEEDS = 5  # headline statistics need at least five


def _fmt(v, digits=3):
    return "n/a" if v is None else f"{v:.{digits}g}"


def run(out_dir: Path, quick: bool = False) -> str:
    """Run the section into ``out_dir``; return its Markdown."""
    out_dir = Path(out_dir)
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
    start = time.perf_counter()
    scale = 0.2 if quick else 1.0
    steps = lambda n: max(50, int(n * scale))

    # -- 1. mixture --------------------------------------------------------------------------
    mix_cfg = mixture.MixtureConfig(num_steps=steps(10000), burn_in=steps(500))
    settings = {"SGLD batch 1 (paper)": mix_cfg,
                "SGLD batch 10": dataclasses.replace(mix_cfg, batch_size=10)}
    mix, mix_stats = {}, {}
    for label, cfg in settings.items():
        per_seed = []
        for seed in range(SEEDS):
            paper_figures = seed == 0 and label.endswith("(paper)")
            r = mixture.run(dataclasses.replace(cfg, seed=seed), out_dir if paper_figures else None,
                            prefix="sgld_")
            per_seed.append(r)
            print(f"  sgld mixture {label} seed {seed}: final TV {r['final_tv']:.3f}", flush=True)
        mix[label] = per_seed[0]
        hit = [r["time_to_tv_target_s"] for r in per_seed]
        mix_stats[label] = {
            "final_tv": over_seeds([r["final_tv"] for r in per_seed]),
            "time_to_tv_target_s": over_seeds([math.inf if h is None else h for h in hit]),
            "reached_target": sum(h is not None for h in hit),
            "sampling_time_s": over_seeds([r["sampling_time_s"] for r in per_seed])}
    mix_rows = "\n".join(
        f"| {label} | {r['config']['chains']} | {r['config']['num_steps']} | "
        f"{fmt_spread(mix_stats[label]['time_to_tv_target_s'], 2)}, reached by "
        f"{mix_stats[label]['reached_target']}/{SEEDS} | {fmt_spread(mix_stats[label]['final_tv'])} | "
        f"{mix_stats[label]['sampling_time_s']['median']:.1f} | "
        f"{r['sgld_mode_a_mass']:.3f} (exact {r['exact_mode_a_mass']:.3f}) |"
        for label, r in mix.items())
    from diffusion_course.atomic import atomic_write_json

    atomic_write_json(out_dir / "sgld_mixture_seeds.json", {"seeds": SEEDS, "stats": mix_stats})

    # -- 2. linear regression -----------------------------------------------------------------
    lin = linreg.run(linreg.LinRegConfig(num_steps=steps(2000), burn_in=steps(200)), out_dir,
                     prefix="sgld_")
    lin_rows = []
    for label, r in lin["runs"].items():
        pred = r.get("predicted_ratio_with_minibatch")
        ula = r.get("predicted_ratio_discretisation")
        lin_rows.append(
            f"| {label} | {', '.join(f'{v:.3f}' for v in r['final_variance_ratio'])} | "
            + (f"{', '.join(f'{v:.3f}' for v in pred)} | {', '.join(f'{v:.3f}' for v in ula)}"
               if pred else "— | —") + f" | {r['cov_error'][-1]:.3f} |")

    # -- 3. BNN on digits ---------------------------------------------------------------------
    bnn_cfg = bnn.BNNConfig(num_steps=steps(4000), burn_in=steps(1000))
    net = bnn.run(bnn_cfg, out_dir, prefix="sgld_")
    bnn_rows = "\n".join(
        f"| {label} | {m['accuracy']:.4f} | {m['nll']:.4f} | {m['ece']:.4f} | {m['num_samples']} | "
        f"{m['steps']} | {m['wall_time_s']:.1f} |" for label, m in net["methods"].items())

    # -- 4. wells -----------------------------------------------------------------------------
    well = wells.run(wells.WellsConfig(num_steps=steps(4000)), out_dir, prefix="sgld_")
    well_rows = "\n".join(
        f"| {label} | {r['final_deep_fraction']:.3f} | {r['time_average_deep_fraction']:.3f} | "
        f"{r['fraction_of_chains_that_visited_deep_well']:.3f} |"
        for label, r in well["runs"].items())

    total = time.perf_counter() - start
    paper = mix["SGLD batch 1 (paper)"]
    return f"""## SGLD: Bayesian inference with stochastic gradients

`python scripts/benchmark.py sgld`{' --quick' if quick else ''} ({total:.0f} s on this machine,
{torch.get_num_threads()} thread(s)). Four worked problems of `diffusion_course.bayes`, each
also runnable alone with `python scripts/sgld.py --config configs/sgld_<name>.yaml`.

### Mixture posterior (Welling & Teh 2011, Sec. 5.1)

{paper['config']['chains']} parallel chains from the prior, step size decaying
{paper['config']['lr_start']} → {paper['config']['lr_end']} (γ = 0.55), burn-in
{paper['config']['burn_in']} steps; total variation of the pooled histogram against the exact
posterior on a {paper['config']['resolution']}² grid over θ1 ∈ [−1.5, 2.5], θ2 ∈ [−3, 3].
Mode A is θ2 > 0. Each setting ran with {SEEDS} seeds (the chains' noise and starts; the
data set is fixed): TVs are the median [min, max] over seeds, times to TV 0.2 the same over the seeds that reached
it (how many did is beside them), the sampling time the median, the mode-A mass seed 0's.

| run | chains | steps | time to TV ≤ 0.2 (s) | final TV | sampling time (s) | mode-A mass (seed 0) |
|---|---|---|---|---|---|---|
{mix_rows}

`sgld_mixture_tv.png`: total variation against wall time (log-log) for the paper's setting,
with the 0.2 target dashed. `sgld_mixture_posterior.png`: the exact grid posterior (left)
beside the SGLD histogram on the same cells (right); both modes appear in both. The final TV
is bounded below by the histogram's own sampling noise on {paper['config']['resolution']}²
cells, so it keeps falling with more draws rather than reaching 0. The pooled mode-A mass is
off by more than its noise: chains from the prior split between the basins by where they
start, and mass moves between the modes slowly (about a thousand steps at η = 0.02, far
longer at the decayed steps), so the split left at burn-in persists; the fast test starts
from exact draws and checks that SGLD keeps the masses, the slow one that chains started in
one mode reach them.

### Bayesian linear regression (conjugate prior)

{lin['config']['chains']} chains, batch {lin['config']['batch_size']} of
{lin['config']['num_data']}, {lin['config']['num_steps']} steps. Variance ratio = SGLD's
final-state variance over the exact posterior variance, per coordinate; "predicted" is the
closed-form stationary covariance of the constant-step chain with minibatch noise
(`linreg.predicted_sgld_cov`), "discretisation only" is A⁻¹(I − ηA/4)⁻¹.

| run | measured variance ratio | predicted | discretisation only | final cov. error |
|---|---|---|---|---|
{chr(10).join(lin_rows)}

The inflation grows with η as predicted, and most of it comes from the minibatch gradient
noise, not from the discretisation; the decaying schedule removes it. `sgld_linreg_cov_error.png`:
the relative covariance error of the pooled draws against steps (left) and wall time
(middle), and the standardized mean error against wall time (right), one line per run; the
constant-step runs level off at their bias, the mean error keeps falling (the mean is
unbiased here).

### Bayesian neural network on digits

MLP 64-{bnn_cfg.hidden}-10, prior N(0, {bnn_cfg.prior_std}²), batch {bnn_cfg.batch_size};
SGLD (η = {bnn_cfg.sgld_lr:g}) and SGHMC (η = {bnn_cfg.sghmc_lr:g}, friction
{bnn_cfg.sghmc_friction}) keep every {bnn_cfg.thin}th sample after {bnn_cfg.burn_in} steps and
average probabilities; SGD (lr {bnn_cfg.sgd_lr:g}) trains one network for the samplers' wall
time. Test set: {math.ceil(1797 * bnn_cfg.test_fraction)} of the 1797 images; ECE with
{bnn_cfg.num_bins} bins.

| method | accuracy | NLL | ECE | networks | steps | wall time (s) |
|---|---|---|---|---|---|---|
{bnn_rows}

`sgld_bnn_reliability.png`: reliability diagrams (accuracy per confidence bin against the
diagonal) for the three methods. `sgld_bnn_nll_time.png`: test NLL against wall time — the
ensembles' curves start after burn-in and fall as samples accumulate; the SGD line is its
current iterate. On this small problem the constant-step ensembles are under-confident (bars
above the diagonal), the same constant-step inflation the regression shows in closed form; the
MAP network, given the same time, takes more steps.

### Escaping a local minimum

U(θ) = {well['config']['a']}(θ² − 1)² + {well['config']['b']}θ, {well['config']['chains']}
chains started at θ = {well['config']['start']} (shallow basin), η =
{well['config']['lr']}, the same noisy gradients for both methods. Exact deep-well mass of
exp(−U): {well['exact_deep_mass']:.3f}.

| method | deep-well fraction at the end | time average (2nd half) | chains that visited it |
|---|---|---|---|
{well_rows}

`sgld_wells.png`: left, the loss with the histograms of both methods' positions (second half
of the run) and the normalised exp(−U); middle, the fraction of chains in the deep well against
the step: SGD's stays at zero, SGLD's rises to the Boltzmann mass; right, the error
|occupancy − exact mass| against wall time (log-log): flat for SGD, falling for SGLD until the
chains' Monte Carlo noise (about √(m(1 − m)/chains) = {math.sqrt(well['exact_deep_mass'] * (1 - well['exact_deep_mass']) / well['config']['chains']):.3f}).
"""
