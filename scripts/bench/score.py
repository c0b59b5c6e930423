"""Benchmark section ``score``: score-SDE samplers against NFE and wall time, and digits runs.

Part 1 drives every sampler with the *exact* score of two Gaussian mixtures
(the 2-D ring; the 16-D anisotropic mixture), so the error is the sampler's
alone: reverse-SDE Euler–Maruyama, predictor–corrector, and the PF-ODE with
Euler, Heun and dopri5, on the VP and VE SDEs, beside this project's DDPM,
DDIM, DPM-Solver++(2M/3M) and the UniPC-type solver on the linear schedule, all on the same prior noise
(paired seeds). Error is sliced W2 to an exact sample set; its noise floor is
SW2 between independent exact sets, repeated. Figures are medians over seeds
with their range. Part 2 (full runs only) trains the VE and VP digits configs
and reports the Fréchet digits distance against NFE and the PF-ODE bits/dim
with its Hutchinson standard error and the seconds it took.

    python scripts/benchmark.py score          # full: benchmarks/score.md, .json, .png
    python scripts/bench/score.py --quick      # small, into runs/bench-quick/score/
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import torch

from diffusion_course.atomic import atomic_save_figure, atomic_write_text
from diffusion_course.metrics import sliced_wasserstein2
from diffusion_course.models.diffusion import (ExactMixtureModel, anisotropic_mixture,
                                               ddim_sample, ddpm_sample, dpmpp_2m_sample,
                                               linear_schedule, ring_mixture)
from diffusion_course.models.diffusion.sampling import dpmpp_3m_sample, unipc_sample
from diffusion_course.models.score import (VESDE, VPSDE, pc_sample, pf_ode_sample,
                                           reverse_sde_sample, sigma_max_from_data)

ROOT = Path(__file__).resolve().parents[2]


def _score_methods(sde):
    g = lambda seed: torch.Generator().manual_seed(seed)
    return {
        f"{sde.name} reverse SDE (EM)": lambda m, x, n, s: reverse_sde_sample(m, sde, x, n, generator=g(s)),
        f"{sde.name} PC (RD + Langevin)": lambda m, x, n, s: pc_sample(m, sde, x, 2 * (n // 2), generator=g(s)),
        f"{sde.name} PF-ODE Euler (ddim coords)": lambda m, x, n, s: pf_ode_sample(m, sde, x, n, method="euler",
                                                                                 coordinates="ddim"),
        f"{sde.name} PF-ODE Heun (ddim coords)": lambda m, x, n, s: pf_ode_sample(m, sde, x, n, method="heun",
                                                                                coordinates="ddim"),
        f"{sde.name} PF-ODE Heun (t)": lambda m, x, n, s: pf_ode_sample(m, sde, x, n, method="heun"),
    }


DIFFUSION = {
    "ddpm (beta var)": lambda m, s, x, n, g: ddpm_sample(m, s, x, n, variance="beta", generator=g),
    "ddim (eta=0)": lambda m, s, x, n, g: ddim_sample(m, s, x, n),
    "dpm++2m (trailing)": lambda m, s, x, n, g: dpmpp_2m_sample(m, s, x, n, spacing="trailing"),
    "dpm++3m (trailing)": lambda m, s, x, n, g: dpmpp_3m_sample(m, s, x, n),
    "unipc-type PC (trailing)": lambda m, s, x, n, g: unipc_sample(m, s, x, n),
}


def _sw2(x, ref):
    if not bool(torch.isfinite(x).all()):
        return float("nan")
    return sliced_wasserstein2(x.double(), ref, 256, torch.Generator().manual_seed(123))


def _load():
    try:
        return os.getloadavg()[0]
    except OSError:
        return float("nan")


# ---------------------------------------------------------------------------
# Part 1


def exact_study(quick: bool, n_override: int | None = None) -> dict:
    mixtures = {"ring2d": ring_mixture(), "aniso16d": anisotropic_mixture()}
    nfes = [10, 50] if quick else [5, 10, 20, 50, 100, 200]
    seeds = 2 if quick else 5
    repeats = 5 if quick else 20
    out = {"nfes": nfes, "seeds": seeds, "results": [], "floors": {}, "n": {}}
    for mname, mix in mixtures.items():
        n = n_override or (400 if quick else (2000 if mname == "ring2d" else 2500))
        out["n"][mname] = n
        ref = mix.sample(n, torch.Generator().manual_seed(0))
        floor = torch.tensor([_sw2(mix.sample(n, torch.Generator().manual_seed(100 + k)), ref)
                              for k in range(repeats)])
        out["floors"][mname] = {"mean": float(floor.mean()), "sd": float(floor.std())}
        smax = sigma_max_from_data(mix.sample(5000, torch.Generator().manual_seed(1)))
        sdes = [VPSDE(), VESDE(0.01, smax)]
        runs = []   # (name, nfe, sde, run(x_T, seed) -> x, evaluation counter or None)
        for sde in sdes:
            model = ExactMixtureModel(mix, sde)
            for name, fn in _score_methods(sde).items():
                runs += [(name, nfe, sde, lambda x, seed, nfe=nfe, fn=fn, model=model: fn(model, x, nfe, seed),
                          None) for nfe in nfes]
            counter: list = []
            runs.append((f"{sde.name} PF-ODE dopri5 (1e-5)", None, sde,
                         lambda x, seed, model=model, sde=sde, c=counter: pf_ode_sample(
                             model, sde, x, method="rk45", callback=c.append), counter))
        sched = linear_schedule()
        dmodel = ExactMixtureModel(mix, sched)
        for name, fn in DIFFUSION.items():
            runs += [(name, nfe, None, lambda x, seed, nfe=nfe, fn=fn, m=dmodel, sc=sched: fn(
                m, sc, x, nfe, torch.Generator().manual_seed(seed)),
                      None) for nfe in nfes]
        for name, nfe, sde, run, counter in runs:
            errs, walls, used = [], [], []
            for seed in range(seeds):
                g = torch.Generator().manual_seed(1000 + seed)    # paired: same noise per seed
                shape = (n, mix.dim)
                x_T = (sde.prior_sample(shape, g, dtype=torch.float64) if sde is not None
                       else torch.randn(shape, generator=g, dtype=torch.float64))
                t0 = time.perf_counter()
                x = run(x_T, 2000 + seed)         # the sampler's own noise, paired too
                walls.append(time.perf_counter() - t0)
                errs.append(_sw2(x, ref))
                if counter is not None:
                    used.append(counter[-1]["nfe"])
                    counter.clear()
            row = {"mixture": mname, "method": name,
                   "nfe": nfe if counter is None else round(statistics.median(used)),
                   "sw2_median": statistics.median(errs), "sw2_min": min(errs),
                   "sw2_max": max(errs), "wall_median_s": statistics.median(walls)}
            out["results"].append(row)
            print(f"  {mname} {name} nfe={row['nfe']} sw2={row['sw2_median']:.4f}", flush=True)
    return out


# ---------------------------------------------------------------------------
# Part 2 (full runs)


def digits_study(steps: int) -> dict:
    from diffusion_course.data import DataConfig, load_dataset
    from diffusion_course.fid import frechet_digits_distance
    from diffusion_course.train.config import load_config
    from diffusion_course.train.loop import train

    _, test = load_dataset(DataConfig(name="digits", pixel_range="signed"))
    unit_test = (test + 1) / 2
    out = {"steps": steps, "models": {}}
    for name in ("score_digits_ve", "score_digits_vp"):
        cfg = load_config(ROOT / "configs" / f"{name}.yaml",
                          [f"train.steps={steps}", "train.fid_samples=0", "train.progress=false",
                           f"out_dir={ROOT / 'runs' / 'bench' / name}"])
        model = train(cfg, resume=True).model.eval()
        rows = []
        for sampler, nfes in (("pc", [20, 100, 400]), ("ode_heun", [11, 21, 51]),
                              ("euler_maruyama", [50, 200])):
            for nfe in nfes:
                t0 = time.perf_counter()
                x = model.sample(500, torch.Generator().manual_seed(5), nfe=nfe, sampler=sampler)
                wall = time.perf_counter() - t0
                rows.append({"sampler": sampler, "nfe": nfe, "wall_s": wall,
                             "fd": frechet_digits_distance(((x + 1) / 2).clamp(0, 1), unit_test)})
        bpd = model.bits_per_dim(test[:200], probes=1, generator=torch.Generator().manual_seed(6))
        out["models"][name] = {"sampling": rows, "bpd": bpd["bpd"], "bpd_se": bpd["bpd_se"],
                               "bpd_seconds": bpd["seconds"], "bpd_nfe": bpd["nfe"]}
    return out


# ---------------------------------------------------------------------------
# Report


def _plot(exact: dict, out_dir: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    for axis, key, fname in (("NFE", "nfe", "score_error_vs_nfe.png"),
                             ("wall time (s)", "wall_median_s", "score_error_vs_time.png")):
        fig, axes = plt.subplots(1, 2, figsize=(13, 5))
        for ax, mname in zip(axes, exact["floors"]):
            rows = [r for r in exact["results"] if r["mixture"] == mname]
            methods = list(dict.fromkeys(r["method"] for r in rows))
            colors = plt.cm.tab20(torch.linspace(0, 1, len(methods)).numpy())
            for color, method in zip(colors, methods):
                rs = [r for r in rows if r["method"] == method]
                xs = [r[key] for r in rs]
                # VP solid, VE dashed, the diffusion package's samplers dotted.
                style = "-" if method.startswith("vp ") else "--" if method.startswith("ve ") else ":"
                ax.errorbar(xs, [r["sw2_median"] for r in rs],
                            yerr=[[r["sw2_median"] - r["sw2_min"] for r in rs],
                                  [r["sw2_max"] - r["sw2_median"] for r in rs]],
                            marker="o", ms=3, lw=1, ls=style, color=color, label=method)
            fl = exact["floors"][mname]
            ax.axhspan(fl["mean"] - fl["sd"], fl["mean"] + fl["sd"], color="grey", alpha=0.3)
            ax.set(xscale="log", yscale="log", xlabel=axis, ylabel="sliced W2", title=mname)
        axes[-1].legend(fontsize=6)
        fig.tight_layout()
        atomic_save_figure(fig, out_dir / fname, dpi=100)
        files.append(fname)
    return files


def _markdown(exact: dict, digits: dict | None, files: list[str], load: tuple) -> str:
    lines = ["## Score-SDE samplers", "",
             f"`python scripts/benchmark.py score` (torch {torch.__version__}, "
             f"{torch.get_num_threads()} thread(s); load average {load[0]:.1f} -> {load[1]:.1f}). "
             f"Exact mixture score; sliced W2 (256 projections) to an exact set of n = "
             f"{exact['n']}; medians over {exact['seeds']} paired seeds [min, max]; noise floor "
             f"from {20 if exact['seeds'] > 2 else 5} independent exact sets.", ""]
    for mname, fl in exact["floors"].items():
        lines += [f"### {mname} (floor {fl['mean']:.4f} ± {fl['sd']:.4f})", "",
                  "| method | NFE | SW2 median [min, max] | wall s |", "|---|---|---|---|"]
        for r in exact["results"]:
            if r["mixture"] == mname:
                lines.append(f"| {r['method']} | {r['nfe']} | {r['sw2_median']:.4f} "
                             f"[{r['sw2_min']:.4f}, {r['sw2_max']:.4f}] | {r['wall_median_s']:.3f} |")
        lines.append("")
    if digits:
        lines += [f"### Digits ({digits['steps']} training steps)", "",
                  "| model | sampler | NFE | Fréchet | wall s |", "|---|---|---|---|---|"]
        for name, d in digits["models"].items():
            for r in d["sampling"]:
                lines.append(f"| {name} | {r['sampler']} | {r['nfe']} | {r['fd']:.2f} | {r['wall_s']:.2f} |")
        for name, d in digits["models"].items():
            lines.append(f"\n{name}: PF-ODE bits/dim {d['bpd']:.3f} ± {d['bpd_se']:.3f} (Hutchinson, "
                         f"one probe, 200 test digits, {d['bpd_seconds']:.0f} s, {d['bpd_nfe']} NFE).")
    lines += ["", "Figures: " + ", ".join(f"`{f}`" for f in files) + "."]
    return "\n".join(lines)


def run(out_dir: Path, quick: bool = False, n: int | None = None) -> str:
    """Run the section, write ``score.json`` and the PNGs into ``out_dir``; return Markdown."""
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    start_load = _load()
    exact = exact_study(quick, n)
    digits = None if quick else digits_study(1000)
    files = _plot(exact, out_dir)
    atomic_write_text(out_dir / "score.json", json.dumps({"exact": exact, "digits": digits},
                                                         indent=1, default=float))
    return _markdown(exact, digits, files, (start_load, _load()))


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--n", type=int, default=None, help="samples per set (default 2000/2500)")
    parser.add_argument("--out", type=Path, default=ROOT / "runs" / "bench-quick" / "score")
    args = parser.parse_args()
    text = run(args.out, quick=args.quick, n=args.n)
    atomic_write_text(args.out / "score.md", text + "\n")
    print(text)
    sys.exit(0)
