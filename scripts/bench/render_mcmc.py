"""Benchmark section ``render_mcmc``: Markov chains in primary sample space against path tracing.

On the Cornell box, relative MSE against the committed reference
(``benchmarks/render_ref_cornell_box.pfm``: 1024 spp of ``path_mis``, its
relMSE about 2.6e-4, the floor of every curve here) at regular wall-clock
intervals, for ``path_mis`` and the Markov-chain integrators ``pssmlt``,
``mala_pss`` and ``hmc_pss``, all in the same run, several seeds each, one
thread. Reported: the median final relMSE over seeds with its range, its
ratio to ``path_mis``'s at equal time, and the chains' diagnostics (b and its
error, acceptance, stuck chains, start-up z).

    python scripts/benchmark.py render_mcmc                 # the committed section
    python scripts/bench/render_mcmc.py --quick --out runs/bench-quick   # a smoke run

``--seconds``, ``--seeds`` and ``--chains`` change the budget per run, the
seeds and the chain count (a scratch run: write it with ``--out``);
``--compare-mis`` adds ``pssmlt`` without the large-step MIS splats
(``large_step_mis=False``) as the row ``pssmlt_ev``.

The quick run renders at 32 x 32 against the reference averaged over 4 x 4
pixel blocks (a box-filtered pixel is the mean over its film area), a few
seconds per run, into a scratch folder.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import torch

from diffusion_course.render.camera import PinholeCamera
from diffusion_course.render.cli import plot_error_curves
from diffusion_course.render.imageio import atomic_write_bytes, read_pfm
from diffusion_course.render.loader import load_scene
from diffusion_course.render.pss_kernels import MCMCOptions
from diffusion_course.render.render import render

ROOT = Path(__file__).resolve().parents[2]
INTEGRATORS = ["path_mis", "pssmlt", "mala_pss", "hmc_pss"]
STUCK = MCMCOptions().stuck_iterations


def _median(xs):
    xs = sorted(xs)
    return 0.5 * (xs[(len(xs) - 1) // 2] + xs[len(xs) // 2])


def _scene_and_reference(res: int):
    scene = load_scene(ROOT / "configs/scenes/cornell_box.yaml")
    ref = read_pfm(ROOT / "benchmarks/render_ref_cornell_box.pfm")
    cam = scene.camera
    if res != cam.width:
        f = cam.width // res
        ref = ref.reshape(res, f, res, f, 3).mean((1, 3))
        scene.camera = PinholeCamera(cam.position.tolist(), (cam.position + cam.forward).tolist(),
                                     cam.up.tolist(), 2 * torch.rad2deg(torch.atan(
                                         torch.tensor(cam.tan_x))).item(), [res, res])
    return scene, ref


def run(out_dir: Path, quick: bool = False, seconds: float | None = None, seeds: int | None = None,
        chains: int | None = None, compare_mis: bool = False) -> str:
    """Render every integrator for every seed; write ``render_mcmc.json`` / ``.png``; return Markdown."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)
    res, sec0, seeds0 = (32, 4.0, 2) if quick else (128, 30.0, 5)
    seconds, seeds = seconds or sec0, seeds or seeds0
    scene, ref = _scene_and_reference(res)
    base = MCMCOptions() if chains is None else MCMCOptions(chains=chains)
    variants = {name: (name, None if chains is None else base) for name in INTEGRATORS}
    if compare_mis:
        variants["pssmlt_ev"] = ("pssmlt", base.replace(large_step_mis=False))
    load_before = os.getloadavg()[0]
    runs = {name: [] for name in variants}
    curves = {}
    for seed in range(seeds):               # integrators in turns: load bursts hit all alike
        for name, (integ, opts) in variants.items():
            r = render(scene, integ, seconds=seconds, seed=seed, reference=ref,
                       interval=seconds / 8, workers=1, options=opts)
            entry = {"seed": seed, "seconds": r.seconds, "rel_mse": r.curve[-1]["rel_mse"],
                     "curve": r.curve}
            if getattr(r, "bootstrap", None) is not None and r.stats is not None:
                entry.update(b=r.bootstrap.b, b_se=r.bootstrap.b_se,
                             acceptance=float(r.stats.acceptance.mean()),
                             stuck_fraction=r.stats.stuck_fraction, startup_z=r.stats.startup_z,
                             chain_steps=r.evaluations)
            runs[name].append(entry)
            if seed == 0:
                curves[name] = r.curve
            print(f"[render_mcmc] {name} seed {seed}: relMSE {entry['rel_mse']:.4g}", flush=True)
    load_after = os.getloadavg()[0]
    results = {"resolution": res, "seconds": seconds, "seeds": seeds, "threads": 1,
               "chains": base.chains, "large_step_mis": base.large_step_mis,
               "load_average": [load_before, load_after], "runs": runs, "quick": quick}
    atomic_write_bytes(out_dir / "render_mcmc.json", json.dumps(results, indent=1).encode())
    plot_error_curves(out_dir / "render_mcmc_cornell_box.png", curves,
                      f"cornell_box {res}x{res}, seed 0")
    return markdown(results)


def markdown(results: dict) -> str:
    """The section's Markdown from its ``render_mcmc.json`` results."""
    res, seconds, seeds = results["resolution"], results["seconds"], results["seeds"]
    load_before, load_after = results["load_average"]
    runs = results["runs"]
    npix = res * res
    summary = {}
    for name, rs in runs.items():
        e = [x["rel_mse"] for x in rs]
        # Paths (path_mis) or chain steps (the others) per second: the curve's last spp * pixels.
        rate = [x["curve"][-1]["spp"] * npix / x["seconds"] for x in rs]
        summary[name] = {"median_rel_mse": _median(e), "min": min(e), "max": max(e),
                         "rate": _median(rate)}
    base = summary["path_mis"]
    md = ["## Rendering: Markov chains in primary sample space", "",
          f"Cornell box at {res} x {res}, depth 8, {seconds:g} s per run on 1 thread, {seeds} seeds, "
          f"integrators in turns, default settings ({results.get('chains', 8192)} chains, large-step "
          f"MIS {'on' if results.get('large_step_mis', False) else 'off'}"
          f"{'; `pssmlt_ev`: without it' if 'pssmlt_ev' in runs else ''}); relMSE against the committed 1024-spp "
          "`path_mis` reference (its own relMSE about 2.6e-4). Load average "
          f"{load_before:.1f} before, {load_after:.1f} after, on this {os.cpu_count()}-CPU machine "
          "(this benchmark counts 1): absolute rates are depressed, the ratios of runs taken in "
          "turns less so." + (" A quick run: small, few seeds, not a result." if results.get("quick")
                              else ""), "",
          "| integrator | median relMSE (range) | vs `path_mis` | paths or chain steps / s "
          "| acceptance | stuck | start-up z |", "|---|---|---|---|---|---|---|"]
    for name, s in summary.items():
        rs = runs[name]
        diag = ["—", "—", "—"]
        if "acceptance" in rs[0]:
            diag = [f"{_median([x['acceptance'] for x in rs]):.2f}",
                    f"{100 * _median([x['stuck_fraction'] for x in rs]):.1f} %",
                    f"{_median([x['startup_z'] for x in rs]):.2f}"]
        md.append(f"| `{name}` | {s['median_rel_mse']:.3g} ({s['min']:.3g}-{s['max']:.3g}) | "
                  f"{s['median_rel_mse'] / base['median_rel_mse']:.2f}x | {s['rate']:.3g} | "
                  + " | ".join(diag) + " |")
    chain_runs = [x for name in runs if name != "path_mis" for x in runs[name]]
    stuck = [x["stuck_fraction"] for x in chain_runs]
    zs = [abs(x["startup_z"]) for x in chain_runs]
    md += ["", "On the Cornell box the chains lose to path tracing at equal time. A chain step "
           f"costs {base['rate'] / summary['pssmlt']['rate']:.1f}x an independent path here "
           "(the rate column: a batch of chains is smaller than a wave of paths, and each step "
           "splats twice), and by design the chains visit pixels in proportion to their "
           "luminance, while relMSE weighs every pixel's relative error, so the dim corners "
           "are the last to converge; on a scene this easy for path tracing nothing is gained "
           "in exchange. Gradient steps "
           "pay for autograd through the path tracer (MALA: one backward pass; HMC: four "
           "leapfrog gradients per step). Over all Markov-chain runs, at most "
           f"{100 * max(stuck):.1f} % of the chains stayed put {STUCK} iterations, and the "
           f"start-up z-scores stay within {max(zs):.2f} of 0.", "",
           "![relMSE against time](render_mcmc_cornell_box.png)", ""]
    if "pssmlt_ev" in summary:
        md[-3:-3] = ["", "Large-step MIS (Kelemen et al. 2002, Sec. 5: every large step's proposal "
                     "also splatted as an independent path, the two estimators combined by the "
                     "balance heuristic) against expected values alone: `pssmlt_ev` / `pssmlt` = "
                     f"{summary['pssmlt_ev']['median_rel_mse'] / summary['pssmlt']['median_rel_mse']:.2f}x "
                     "in median relMSE at equal time."]
    return "\n".join(md)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--seconds", type=float, default=None, help="budget per run (scratch runs)")
    ap.add_argument("--seeds", type=int, default=None)
    ap.add_argument("--chains", type=int, default=None, help="chains of the Markov-chain runs")
    ap.add_argument("--compare-mis", action="store_true",
                    help="add pssmlt with large_step_mis=False (row pssmlt_ev)")
    ap.add_argument("--out", type=Path, default=ROOT / "runs/bench-quick")
    ap.add_argument("--markdown-only", action="store_true",
                    help="rewrite render_mcmc.md from the render_mcmc.json already in --out")
    args = ap.parse_args()
    if args.markdown_only:
        text = markdown(json.loads((args.out / "render_mcmc.json").read_text()))
    else:
        text = run(args.out, quick=args.quick, seconds=args.seconds, seeds=args.seeds,
                   chains=args.chains, compare_mis=args.compare_mis)
    (args.out / "render_mcmc.md").write_text(text + "\n")
    print(text)
    sys.exit(0)
