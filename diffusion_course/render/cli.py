"""``dcourse render`` / ``scripts/render.py``: render a scene file to HDR + PNG (+ error curve).

    dcourse render --scene configs/scenes/cornell_box.yaml --integrator path_mis --spp 64
    dcourse render --scene ... --time 30 --reference benchmarks/render_ref_cornell_box.pfm
    dcourse render --scene ... --spp 64 --threads 2      # two waves at a time (two cores)
    dcourse render --scene ... --integrator bdpt --option heuristic=balance --spp 16
    dcourse render --scene ... --integrator mlt --option chains=1024 p_lens=0.3 --time 60
    dcourse render --scene ... --integrator pssmlt --time 30 --option p_large=0.5 --option chains=4096

``--option KEY=VALUE`` sets the chosen integrator's settings over the scene file's
``render.options.<integrator>`` (``options.py``; ``--mcmc`` and ``--mlt`` are other
spellings of it). Unknown keys are errors with the nearest known key.

Writes ``<out>/<scene>_<integrator>.pfm`` (float32 HDR), ``.png`` (tonemapped)
and, with ``--reference``, ``_error.json`` and ``_error.png`` (relative MSE
against wall-clock time, log-log).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from diffusion_course.atomic import atomic_save_figure

from .film import INTEGRATORS, get_integrator

from .imageio import atomic_write_bytes, read_pfm, write_pfm, write_png
from .loader import load_scene
from .options import parse_items, resolve_options
from .render import render

__all__ = ["main", "plot_error_curves"]


def plot_error_curves(path, curves: dict, title: str = "") -> None:
    """Log-log relative MSE against seconds for ``{label: curve}``, with a slope -1 guide.

    Monte Carlo error falls as 1/N, so relMSE against time is a line of slope -1.
    """

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(5, 4))
    for label, curve in curves.items():
        pts = [(c["seconds"], c["rel_mse"]) for c in curve if c["rel_mse"] > 0]
        if not pts:
            continue
        t, e = zip(*pts)
        line, = ax.loglog(t, e, "o-", ms=3, label=label)
        ax.loglog([t[0], t[-1]], [e[0], e[0] * t[0] / t[-1]], "--", color=line.get_color(),
                  alpha=0.5, lw=1)
    ax.set_xlabel("wall-clock time (s)")
    ax.set_ylabel("relative MSE")
    ax.set_title(title + "  (dashed: slope -1)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    atomic_save_figure(fig, path, dpi=110)


def main(argv: list[str] | None = None) -> int:
    """Parse arguments, render, write the files; returns the exit status."""
    ap = argparse.ArgumentParser(prog="dcourse render", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", required=True, type=Path)
    ap.add_argument("--integrator", default="path_mis", choices=sorted(INTEGRATORS))
    ap.add_argument("--option", "--mcmc", "--mlt", dest="option", action="extend", nargs="+",
                    default=[], metavar="KEY=VALUE",
                    help="a setting of the integrator, over the scene's render.options.<integrator>: "
                         "bdpt: heuristic; pssmlt, mala_pss, hmc_pss: chains, bootstrap, p_large, "
                         "mutation, s1, s2, sigma, step_size, num_leapfrog, gradient_steps, "
                         "stuck_iterations, max_iterations, large_step_mis; mmlt: those of pssmlt "
                         "and heuristic; mlt: chains, bootstrap, p_bidirectional, p_lens, p_caustic, "
                         "p_multichain, max_delete, lens_sigma, theta_min, theta_max")
    budget = ap.add_mutually_exclusive_group(required=True)
    budget.add_argument("--spp", type=int, help="samples (paths) per pixel")
    budget.add_argument("--time", type=float, help="wall-clock budget in seconds")
    ap.add_argument("--reference", type=Path, help="PFM reference for the relative MSE")
    ap.add_argument("--interval", type=float, default=1.0, help="seconds between error samples")
    ap.add_argument("--out", type=Path, default=Path("runs/render"))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-depth", type=int, help="path segments (default: the scene's)")
    ap.add_argument("--resolution", type=int, nargs=2, metavar=("W", "H"))
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--compile", action="store_true",
                    help="compile the dense ray searches with torch.compile (Geometry.compile)")
    ap.add_argument("--threads", type=int,
                    help="workers rendering waves at a time (default: torch's thread count)")
    args = ap.parse_args(argv)
    if args.spp is not None and args.spp < 1:
        ap.error("--spp: expected a positive integer")
    if args.time is not None and not args.time > 0:
        ap.error("--time: expected a positive number of seconds")
    if args.threads is not None and args.threads < 1:
        ap.error("--threads: expected a positive integer")
    scene = load_scene(args.scene, device=torch.device(args.device))
    if args.compile:
        scene.geometry.compile()
    if args.max_depth is not None:
        if args.max_depth < 1:
            ap.error("--max-depth: expected a positive integer")
        scene.max_depth = args.max_depth
    if args.resolution:
        cam = scene.camera
        from .camera import PinholeCamera
        scene.camera = PinholeCamera(cam.position.tolist(), (cam.position + cam.forward).tolist(),
                                     cam.up.tolist(), 2 * torch.rad2deg(torch.atan(
                                         torch.tensor(cam.tan_x))).item(), args.resolution,
                                     device=scene.device)
    integ = get_integrator(args.integrator)
    try:
        options = resolve_options(integ, parse_items(args.option), scene)
    except ValueError as err:
        ap.error(f"--option: {err}")
    ref = read_pfm(args.reference) if args.reference else None
    res = render(scene, integ, spp=args.spp, seconds=args.time, seed=args.seed,
                 reference=ref, interval=args.interval, progress=True, workers=args.threads,
                 options=options)
    stem = args.out / f"{scene.name}_{args.integrator}"
    write_pfm(stem.with_suffix(".pfm"), res.image)
    write_png(stem.with_suffix(".png"), res.image)
    print(f"{scene.name}/{args.integrator}: {res.spp} spp, {res.paths} paths in {res.seconds:.2f} s "
          f"({res.paths_per_second:.3g} paths/s, {res.workers} workers)")
    if getattr(res, "bootstrap", None) is not None:      # a Markov-chain integrator
        print(f"b = {res.bootstrap.b:.6g} +- {res.bootstrap.b_se:.2g} from {res.bootstrap.paths} "
              "bootstrap paths")
        print(res.message or res.stats.summary())
    print(f"wrote {stem.with_suffix('.pfm')}, {stem.with_suffix('.png')}")
    if isinstance(res.stats, dict) and res.stats:
        print("stats: " + json.dumps(res.stats))
    if ref is not None:
        data = {"scene": scene.name, "integrator": args.integrator, "spp": res.spp,
                "paths": res.paths, "seconds": res.seconds, "curve": res.curve}
        atomic_write_bytes(f"{stem}_error.json", json.dumps(data, indent=1).encode())
        plot_error_curves(f"{stem}_error.png", {args.integrator: res.curve}, scene.name)
        print(f"relative MSE {res.curve[-1]['rel_mse']:.4g}; wrote {stem}_error.json, {stem}_error.png")
    return 0
