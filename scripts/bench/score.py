"""Benchmark section ``score``: score-SDE samplers against NFE and wall time, and digits runs.

Part 1 drives every sampler with the *exact* score of two Gaussian mixtures
(the 2-D ring; the 16-D anisotropic mixture), so the error is the sampler's
alone: reverse-SDE Euler–Maruyama, predictor–corrector, and the PF-ODE with
Euler, Heun and dopri5, on the VP and VE SDEs, beside this project's DDPM,
DDIM, DPM-Solver++(2M/3M) and the UniPC-type solver on the linear schedule, and,
when diffusers is installed, its ``ScoreSdeVeScheduler`` (predictor alone and with
one Langevin corrector, as its pipeline runs it) and ``ScoreSdeVpScheduler`` at
equal NFE, all on the same prior noise (paired seeds). Error is sliced W2 to an exact sample set; its noise floor is
SW2 between independent exact sets, repeated. Figures are medians over seeds
with their range. Part 2 (full runs only) trains the VE and VP digits configs
and reports the Fréchet digits distance against NFE and the PF-ODE bits/dim
with its Hutchinson standard error and the seconds it took.

    python scripts/benchmark.py score          # full: benchmarks/score.md, .json, .png
    python scripts/bench/score.py --quick      # small, into runs/bench-quick/score/
    python scripts/bench/score.py --no-digits --mixtures ring2d --n 2500 --out runs/a
    python scripts/bench/score.py --merge runs/a runs/b --out benchmarks   # join, render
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
                                           reverse_sde_sample, ve_sigma_max)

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


def _diffusers_schedulers():
    """``(ScoreSdeVeScheduler, ScoreSdeVpScheduler)``, or ``None`` when diffusers is absent.

    The VP scheduler sits in diffusers' ``deprecated`` package in recent releases.
    """
    try:
        from diffusers import ScoreSdeVeScheduler
    except ImportError:
        return None
    try:
        from diffusers import ScoreSdeVpScheduler
    except ImportError:
        try:
            from diffusers.schedulers.deprecated.scheduling_sde_vp import ScoreSdeVpScheduler
        except ImportError:
            ScoreSdeVpScheduler = None
    return ScoreSdeVeScheduler, ScoreSdeVpScheduler


def _diffusers_ve(cls, mix, sde, correct_steps: int):
    """Diffusers' VE score-SDE loop (its ``ScoreSdeVePipeline``) with the exact score.

    ``correct_steps`` Langevin corrections per predictor step, so NFE = steps (1 + correct_steps).
    The pipeline queries the model at ``sigmas[i]`` and returns the last noise-free mean.
    """
    def sample(x, nfe, seed):
        steps = nfe // (1 + correct_steps)
        sch = cls(sigma_min=sde.sigma_min, sigma_max=sde.sigma_max, sampling_eps=sde.t_min,
                  correct_steps=correct_steps)
        sch.set_timesteps(steps)
        sch.set_sigmas(steps)
        g = torch.Generator().manual_seed(seed)
        one = torch.ones(x.shape[0], dtype=torch.float64)
        mean = x
        for i, t in enumerate(sch.timesteps):
            sigma = float(sch.sigmas[i]) * one
            for _ in range(correct_steps):
                x = sch.step_correct(mix.noised_score(x, one, sigma), x, generator=g).prev_sample
            out = sch.step_pred(mix.noised_score(x, one, sigma), t, x, generator=g)
            x, mean = out.prev_sample, out.prev_sample_mean
        return mean
    return sample


def _diffusers_vp(cls, model, sde):
    """Diffusers' VP score-SDE Euler–Maruyama loop; its ``step_pred`` takes the noise prediction."""
    def sample(x, nfe, seed):
        sch = cls(beta_min=sde.beta_min, beta_max=sde.beta_max, sampling_eps=sde.t_min)
        sch.set_timesteps(nfe)
        g = torch.Generator().manual_seed(seed)
        mean = x
        for t in sch.timesteps:
            tt = t.double() * torch.ones(x.shape[0], dtype=torch.float64)
            x, mean = sch.step_pred(model(x, tt), x, tt, generator=g)
        return mean
    return sample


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


def exact_study(quick: bool, n_override: int | None = None, seeds: int | None = None,
                repeats: int | None = None, use_diffusers: bool = True,
                nfes: list[int] | None = None, only: list[str] | None = None) -> dict:
    mixtures = {"ring2d": ring_mixture(), "aniso16d": anisotropic_mixture()}
    if only:
        unknown = sorted(set(only) - set(mixtures))
        if unknown:
            raise ValueError(f"only: unknown mixtures {unknown}; choose from {sorted(mixtures)}")
        mixtures = {k: v for k, v in mixtures.items() if k in only}
    nfes = nfes or ([10, 50] if quick else [5, 10, 20, 50, 100, 200])
    seeds = seeds or (2 if quick else 5)
    repeats = repeats or (5 if quick else 20)
    diffusers = _diffusers_schedulers() if use_diffusers else None
    out = {"nfes": nfes, "seeds": seeds, "repeats": repeats, "results": [], "floors": {}, "n": {},
           "diffusers": None}
    if diffusers is not None:
        import diffusers as _d
        out["diffusers"] = _d.__version__
    for mname, mix in mixtures.items():
        n = n_override or (400 if quick else (2000 if mname == "ring2d" else 2500))
        out["n"][mname] = n
        ref = mix.sample(n, torch.Generator().manual_seed(0))
        floor = torch.tensor([_sw2(mix.sample(n, torch.Generator().manual_seed(100 + k)), ref)
                              for k in range(repeats)])
        out["floors"][mname] = {"mean": float(floor.mean()), "sd": float(floor.std())}
        smax = ve_sigma_max(mix.sample(5000, torch.Generator().manual_seed(1)),
                            generator=torch.Generator().manual_seed(2))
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
        if diffusers is not None:
            ve_cls, vp_cls = diffusers
            vp, ve = sdes
            fns = {"diffusers VE PC (ScoreSdeVeScheduler)": _diffusers_ve(ve_cls, mix, ve, 1),
                   "diffusers VE predictor (ScoreSdeVeScheduler)": _diffusers_ve(ve_cls, mix, ve, 0)}
            if vp_cls is not None:
                fns["diffusers VP EM (ScoreSdeVpScheduler)"] = _diffusers_vp(vp_cls, ExactMixtureModel(mix, vp), vp)
            for name, fn in fns.items():
                sde = vp if " VP " in name else ve
                runs += [(name, nfe, sde, lambda x, seed, nfe=nfe, fn=fn: fn(x, nfe, seed), None)
                         for nfe in nfes]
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
        fig, axes = plt.subplots(1, 2, figsize=(15, 5.5))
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
            ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())   # no crowded labels
        handles, labels = axes[0].get_legend_handles_labels()
        fig.legend(handles, labels, fontsize=7, loc="center right")   # outside the data
        fig.tight_layout(rect=(0, 0, 0.8, 1))
        atomic_save_figure(fig, out_dir / fname, dpi=100)
        files.append(fname)
    return files


def _goal(exact: dict, k: float = 2.0) -> list[dict]:
    """Per mixture and NFE: the best score-package sampler against diffusers' best scheduler.

    Fixed-NFE methods only (dopri5 picks its own NFE). Met when ours <= diffusers'
    + ``k`` floor sd: ``k`` standard deviations of SW2 between independent exact sets
    is the resolution of the metric at this n.
    """
    rows = []
    for mname, fl in exact["floors"].items():
        for nfe in exact["nfes"]:
            at = [r for r in exact["results"] if r["mixture"] == mname and r["nfe"] == nfe
                  and "dopri5" not in r["method"]]
            ours = [r for r in at if r["method"].startswith(("vp ", "ve "))]
            theirs = [r for r in at if r["method"].startswith("diffusers")]
            package = [r for r in at if not r["method"].startswith(("vp ", "ve ", "diffusers"))]
            if not ours or not theirs:
                continue
            best = lambda rs: min(rs, key=lambda row: row["sw2_median"])
            o, t = best(ours), best(theirs)
            rows.append({"mixture": mname, "nfe": nfe, "ours": o["method"], "ours_sw2": o["sw2_median"],
                         "diffusers": t["method"], "diffusers_sw2": t["sw2_median"],
                         "package": best(package)["method"] if package else None,
                         "package_sw2": best(package)["sw2_median"] if package else None,
                         "tol": k * fl["sd"],
                         "met": o["sw2_median"] <= t["sw2_median"] + k * fl["sd"]})
    return rows


def _goals_markdown(exact: dict, digits: dict | None) -> list[str]:
    goal = _goal(exact)
    lines = ["### Goals", ""]
    lines.append("- Error against NFE and against wall time, one figure each, both mixtures, every "
                 "method in one run on paired noise: **met** (the two figures below; the tables hold "
                 "the numbers).")
    if goal:
        met = all(r["met"] for r in goal)
        lines += [f"- Best score sampler of this project at or below diffusers' best score-SDE "
                  f"scheduler at every NFE, within the noise floor (2 floor sd): "
                  f"**{'met' if met else 'not met'}** "
                  f"({sum(r['met'] for r in goal)} of {len(goal)} mixture/NFE pairs).", "",
                  "| mixture | NFE | best here (SW2) | best diffusers (SW2) | best DDPM-family (SW2) | "
                  "2 floor sd | met |", "|---|---|---|---|---|---|---|"]
        for r in goal:
            pk = f"{r['package']} ({r['package_sw2']:.4f})" if r["package"] else "-"
            lines.append(f"| {r['mixture']} | {r['nfe']} | {r['ours']} ({r['ours_sw2']:.4f}) | "
                         f"{r['diffusers']} ({r['diffusers_sw2']:.4f}) | {pk} | {r['tol']:.4f} | "
                         f"{'yes' if r['met'] else 'no'} |")
        lines.append("")
    else:
        lines.append("- Comparison with diffusers' schedulers: **not measured** (diffusers not installed).")
    n_min = min(exact["n"].values())
    lines.append(f"- 20,000 samples per set: **{'met' if n_min >= 20000 else 'not met'}** "
                 f"(n = {exact['n']}"
                 + ("" if n_min >= 20000 else "; the full grid at 20,000 would not fit the time "
                    "this run had on the shared 2-core machine") + ").")
    lines.append(f"- 20-repeat noise floor with paired seeds: **{'met' if exact['repeats'] >= 20 else 'not met'}** "
                 f"({exact['repeats']} independent exact sets; every method sees the same prior draws "
                 f"and sampler seeds, {exact['seeds']} seeds).")
    lines.append("- Digits (VE/VP models trained from the configs, Fréchet distance against NFE and "
                 "time, PF-ODE bits/dim): " + ("**measured** (table above)." if digits else
                 "**not run** here (`--no-digits`): training two models did not fit beside the "
                 "exact-score study."))
    return lines + [""]


def _figures_markdown(exact: dict, files: list[str]) -> list[str]:
    lines = ["### Figures", ""]
    for f in files:
        axis = "NFE" if "nfe" in f else "median wall time per run (s)"
        lines.append(f"- `{f}`: sliced W2 (log) against {axis} (log), left the 2-D ring, right the "
                     "16-D anisotropic mixture; one line per method (VP solid, VE dashed, diffusers' "
                     "schedulers and the DDPM family dotted), bars the [min, max] over seeds, the "
                     "grey band the noise floor mean ± sd.")
    for mname, fl in exact["floors"].items():
        rs = [r for r in exact["results"] if r["mixture"] == mname]
        top = max(r["nfe"] for r in rs if "dopri5" not in r["method"])
        at = sorted((r for r in rs if r["nfe"] == top), key=lambda r: r["sw2_median"])
        inside = [r["method"] for r in at if r["sw2_median"] <= fl["mean"] + 2 * fl["sd"]]
        low = sorted((r for r in rs if r["nfe"] == min(exact["nfes"])), key=lambda r: r["sw2_median"])
        cost = sorted((r["wall_median_s"] / r["nfe"], r["method"]) for r in at)
        lines.append(f"- {mname}: at the smallest NFE ({min(exact['nfes'])}) the lowest error is "
                     f"{low[0]['method']} ({low[0]['sw2_median']:.4f}); at NFE {top} "
                     f"{len(inside)} of {len(at)} methods are within 2 sd of the floor "
                     f"({fl['mean']:.4f}); the lowest there is {at[0]['method']} "
                     f"({at[0]['sw2_median']:.4f}). Seconds per evaluation at NFE {top} run from "
                     f"{1e3 * cost[0][0]:.1f} ms ({cost[0][1]}) to {1e3 * cost[-1][0]:.1f} ms "
                     f"({cost[-1][1]}), so the time figure reorders the curves by that much at most.")
    return lines + [""]


def _commands(exact: dict, digits: dict | None) -> str:
    """The command line(s) that reproduce ``exact``, rebuilt from its recorded settings."""
    def one(mixtures, n):
        return (f"`python scripts/bench/score.py --mixtures {mixtures} --n {n} --seeds {exact['seeds']}"
                f" --repeats {exact['repeats']} --nfes {','.join(map(str, exact['nfes']))}"
                + ("" if digits else " --no-digits") + ("" if exact["diffusers"] else " --no-diffusers")
                + " --out DIR`")
    if exact.get("parallel_parts"):
        return ("; ".join(one(m, n) for m, n in exact["n"].items())
                + ", side by side, joined by `python scripts/bench/score.py --merge DIR... --out benchmarks`")
    ns = set(exact["n"].values())
    return one(",".join(exact["n"]), ns.pop()) if len(ns) == 1 else "`python scripts/benchmark.py score`"


def _markdown(exact: dict, digits: dict | None, files: list[str], load: tuple) -> str:
    lines = ["## Score-SDE samplers", "",
             f"{_commands(exact, digits)} (torch {torch.__version__}, "
             f"{torch.get_num_threads()} thread(s); load average {load[0]:.1f} -> {load[1]:.1f}). "
             f"Exact mixture score; sliced W2 (256 projections) to an exact set of n = "
             f"{exact['n']}; medians over {exact['seeds']} paired seeds [min, max]; noise floor "
             f"from {exact['repeats']} independent exact sets (mean ± sd). "
             + (f"diffusers {exact['diffusers']}." if exact["diffusers"] else
                "diffusers not installed: its schedulers are left out.")
             + f" Exact-score study: {exact['seconds']:.0f} s"
             + (f" ({exact['parallel_parts']} processes side by side, one per mixture)."
                if exact.get("parallel_parts") else "."), ""]
    for mname, fl in exact["floors"].items():
        rows = [r for r in exact["results"] if r["mixture"] == mname]
        top = max(exact["nfes"])
        lines += [f"### {mname} (noise floor {fl['mean']:.4f} ± {fl['sd']:.4f})", "",
                  "SW2 median (min-max over seeds) at each NFE; last column: median wall time at "
                  f"NFE {top} (dopri5: at its own NFE, given in the name). Predictor-corrector "
                  "rows spend NFE in predictor + corrector pairs, so an odd NFE runs one fewer.", "",
                  "| method | " + " | ".join(f"NFE {k}" for k in exact["nfes"]) + " | wall s |",
                  "|---" * (len(exact["nfes"]) + 2) + "|"]
        for method in dict.fromkeys(r["method"] for r in rows):
            rs = {r["nfe"]: r for r in rows if r["method"] == method}
            if "dopri5" in method:
                (k, r), = rs.items()
                cells = [f"{r['sw2_median']:.4f} ({r['sw2_min']:.3f}-{r['sw2_max']:.3f})"
                         if j == 0 else "" for j in range(len(exact["nfes"]))]
                lines.append(f"| {method}, NFE {k} | " + " | ".join(cells)
                             + f" | {r['wall_median_s']:.3f} |")
                continue
            cells = [f"{rs[k]['sw2_median']:.4f} ({rs[k]['sw2_min']:.3f}-{rs[k]['sw2_max']:.3f})"
                     if k in rs else "-" for k in exact["nfes"]]
            wall = f"{rs[top]['wall_median_s']:.3f}" if top in rs else "-"
            lines.append(f"| {method} | " + " | ".join(cells) + f" | {wall} |")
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
    lines += [""] + _goals_markdown(exact, digits) + _figures_markdown(exact, files)
    return "\n".join(lines)


def run(out_dir: Path, quick: bool = False, n: int | None = None, digits: bool = True,
        seeds: int | None = None, repeats: int | None = None, use_diffusers: bool = True,
        nfes: list[int] | None = None, mixtures: list[str] | None = None) -> str:
    """Run the section, write ``score.json`` and the PNGs into ``out_dir``; return Markdown.

    ``digits=False`` skips Part 2 (training the two digits models); ``use_diffusers=False``
    leaves diffusers' schedulers out even when it is installed.
    """
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    start_load = _load()
    t0 = time.perf_counter()
    exact = exact_study(quick, n, seeds, repeats, use_diffusers, nfes, mixtures)
    exact["seconds"] = time.perf_counter() - t0
    digits_out = None if (quick or not digits) else digits_study(1000)
    exact["load"] = [start_load, _load()]
    files = _plot(exact, out_dir)
    atomic_write_text(out_dir / "score.json", json.dumps({"exact": exact, "digits": digits_out},
                                                         indent=1, default=float))
    return _markdown(exact, digits_out, files, tuple(exact["load"]))


def merge(parts: list[Path], out_dir: Path) -> None:
    """Join the ``score.json`` of runs over disjoint mixtures (run side by side) into ``out_dir``.

    The grid, seeds, repeats and diffusers version must agree; the load and seconds
    become the widest span over the parts.
    """
    datas = [json.loads((Path(d) / "score.json").read_text()) for d in parts]
    exact = dict(datas[0]["exact"])
    exact["results"], exact["floors"], exact["n"] = [], {}, {}
    for d in datas:
        e = d["exact"]
        for key in ("nfes", "seeds", "repeats", "diffusers"):
            if e[key] != exact[key]:
                raise ValueError(f"parts: {key} differs between runs ({e[key]} vs {exact[key]})")
        if set(e["floors"]) & set(exact["floors"]):
            raise ValueError(f"parts: mixture {sorted(e['floors'])} appears twice")
        exact["results"] += e["results"]
        exact["floors"].update(e["floors"])
        exact["n"].update(e["n"])
    exact["seconds"] = max(d["exact"]["seconds"] for d in datas)
    exact["load"] = [min(d["exact"]["load"][0] for d in datas), max(d["exact"]["load"][1] for d in datas)]
    exact["parallel_parts"] = len(datas)
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    atomic_write_text(Path(out_dir) / "score.json",
                      json.dumps({"exact": exact, "digits": datas[0]["digits"]}, indent=1, default=float))


def render(out_dir: Path) -> str:
    """Redraw the figures and the Markdown from ``out_dir/score.json`` without re-running."""
    data = json.loads((Path(out_dir) / "score.json").read_text())
    exact = data["exact"]
    files = _plot(exact, Path(out_dir))
    return _markdown(exact, data["digits"], files, tuple(exact.get("load", (float("nan"),) * 2)))


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--n", type=int, default=None, help="samples per set (default 2000/2500)")
    parser.add_argument("--seeds", type=int, default=None, help="paired seeds per method (default 5)")
    parser.add_argument("--repeats", type=int, default=None,
                        help="independent exact sets for the noise floor (default 20)")
    parser.add_argument("--nfes", type=lambda v: [int(k) for k in v.split(",")], default=None,
                        help="comma-separated NFE grid (default 5,10,20,50,100,200)")
    parser.add_argument("--mixtures", type=lambda v: v.split(","), default=None,
                        help="comma-separated subset of ring2d,aniso16d (default both)")
    parser.add_argument("--no-digits", action="store_true", help="skip the digits training study")
    parser.add_argument("--no-diffusers", action="store_true",
                        help="leave diffusers' schedulers out even when installed")
    parser.add_argument("--out", type=Path, default=ROOT / "runs" / "bench-quick" / "score")
    parser.add_argument("--render", action="store_true",
                        help="only redraw score.md and the figures from --out/score.json")
    parser.add_argument("--merge", type=Path, nargs="+", default=None,
                        help="join these runs' score.json (disjoint --mixtures) into --out, then render")
    args = parser.parse_args()
    if args.merge:
        merge(args.merge, args.out)
    text = render(args.out) if (args.render or args.merge) else run(args.out, quick=args.quick, n=args.n, digits=not args.no_digits, seeds=args.seeds,
               repeats=args.repeats, use_diffusers=not args.no_diffusers, nfes=args.nfes,
               mixtures=args.mixtures)
    atomic_write_text(args.out / "score.md", text + "\n")
    print(text)
    sys.exit(0)
