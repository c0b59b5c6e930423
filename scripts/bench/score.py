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
import math
import os
import statistics
import sys
import time
from pathlib import Path

import torch

from diffusion_course.atomic import atomic_save_figure, atomic_write_text
from diffusion_course.metrics import sliced_wasserstein2
from diffusion_course.models.diffusion import (ExactMixtureModel, anisotropic_mixture,
                                               cosine_schedule, ddim_sample, dpmpp_2m_sample,
                                               heun_sample, linear_schedule, ring_mixture)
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
    }


def _exp_methods(sde):
    """The diffusion package's multistep exponential integrators, run on the VP SDE itself.

    On ``VPSDE`` (a continuous schedule: ``alpha``, ``sigma``, ``log_snr`` of the SDE)
    these are probability-flow ODE solvers of that SDE, with the model queried at SDE times.
    """
    if sde.name != "vp":
        return {}
    return {"vp PF-ODE DPM-Solver++(3M) (trailing)": lambda m, x, n, s: dpmpp_3m_sample(m, sde, x, n),
            "vp PF-ODE UniPC-type (trailing)": lambda m, x, n, s: unipc_sample(m, sde, x, n)}


# Part 1b: the diffusion package's deterministic solvers on two discrete schedules. Rows
# marked ``True`` are the spacing alternatives that pick the defaults; they run at NFE <= 50.
SOLVERS = {
    "ddim (trailing)": (lambda m, s, x, n: ddim_sample(m, s, x, n), False),
    "heun (trailing)": (lambda m, s, x, n: heun_sample(m, s, x, n), False),
    "dpm++2m (trailing)": (lambda m, s, x, n: dpmpp_2m_sample(m, s, x, n, spacing="trailing"), False),
    "dpm++3m (trailing)": (lambda m, s, x, n: dpmpp_3m_sample(m, s, x, n, spacing="trailing"), False),
    "unipc-type (trailing)": (lambda m, s, x, n: unipc_sample(m, s, x, n, spacing="trailing"), False),
    "heun (karras)": (lambda m, s, x, n: heun_sample(m, s, x, n, spacing="karras"), True),
    "dpm++2m (log-snr)": (lambda m, s, x, n: dpmpp_2m_sample(m, s, x, n, spacing="log_snr"), True),
    "dpm++3m (log-snr)": (lambda m, s, x, n: dpmpp_3m_sample(m, s, x, n, spacing="log_snr"), True),
    "unipc-type (log-snr)": (lambda m, s, x, n: unipc_sample(m, s, x, n, spacing="log_snr"), True),
}
SCHEDULES = {"linear": (linear_schedule, "linear"), "cosine": (cosine_schedule, "squaredcos_cap_v2")}
VARIANT_MAX_NFE = 50
# ``--lean``: rows left out to fit a 20,000-sample run on a shared machine. None of them
# was the best row at any NFE in the 2,500-sample run; DDIM rows (ours and diffusers')
# agree to four digits with each other, and spacing alternatives stop at NFE 20.
LEAN_DROP = ("PC (RD + Langevin)", "PF-ODE Heun (ddim coords)", "vp PF-ODE dopri5",
             "diffusers VE PC", "ddim (trailing)", "diffusers DDIM")
LEAN_VARIANT_MAX_NFE = 20


def _theirs_discrete():
    """diffusers' discrete schedulers, as ``{name: (class, kwargs)}``; ``{}`` when absent."""
    try:
        import diffusers as d
    except ImportError:
        return {}
    return {
        "diffusers DDIM (trailing)": (d.DDIMScheduler, {"clip_sample": False, "set_alpha_to_one": True,
                                                        "timestep_spacing": "trailing"}),
        "diffusers Heun (trailing)": (d.HeunDiscreteScheduler, {"timestep_spacing": "trailing"}),
        "diffusers DPM-Solver++ 2M": (d.DPMSolverMultistepScheduler, {"algorithm_type": "dpmsolver++",
                                                                      "solver_order": 2}),
        "diffusers DPM-Solver++ 3M": (d.DPMSolverMultistepScheduler, {"algorithm_type": "dpmsolver++",
                                                                      "solver_order": 3}),
        "diffusers UniPC (order 2)": (d.UniPCMultistepScheduler, {"solver_order": 2}),
        "diffusers UniPC (order 3)": (d.UniPCMultistepScheduler, {"solver_order": 3}),
    }


def _run_diffusers(cls, kwargs, beta_schedule, mix, sched, x_T, nfe):
    """One diffusers scheduler loop on the exact model of ``sched``; Heun gets ``(nfe + 1) // 2`` steps.

    Euler and Heun see ``x / sqrt(sigma^2 + 1)`` at their VE sigma, i.e. ``alpha =
    1 / sqrt(1 + sigma^2)``; the others are queried at their integer timesteps.
    """
    sch = cls(num_train_timesteps=1000, beta_schedule=beta_schedule, **kwargs)
    sch.set_timesteps((nfe + 1) // 2 if "Heun" in cls.__name__ else nfe)
    exact = ExactMixtureModel(mix, sched)
    x = x_T * sch.init_noise_sigma
    sigma_based = cls.__name__ in ("EulerDiscreteScheduler", "HeunDiscreteScheduler")
    for t in sch.timesteps:
        inp = sch.scale_model_input(x, t)
        if sigma_based:
            sg = float(sch.sigmas[sch.step_index])
            a, s = 1 / math.sqrt(1 + sg * sg), sg / math.sqrt(1 + sg * sg)
            eps = (-s * mix.noised_score(inp.double(), torch.tensor(a), torch.tensor(s))).to(x.dtype)
        else:
            eps = exact(inp, torch.full((x.shape[0],), int(t)))
        x = sch.step(eps, t, x).prev_sample
    return x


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


def _measure(runs, mname, mix, ref, n, seeds, prior, schedule=None, into=None, checkpoint=None):
    """Run every ``(name, nfe, sde, run, counter)`` over ``seeds`` paired seeds; one row each.

    Seed ``k`` draws the same ``x_T`` (and sampler seed ``2000 + k``) for every method
    that shares a prior. A raised error or non-finite output is recorded, not hidden.
    Rows are appended to ``into`` as they finish, and ``checkpoint()`` is called after
    each (a partial file).
    """
    rows = [] if into is None else into
    for name, nfe, sde, run, counter in runs:
        errs, walls, cpus, used, failure = [], [], [], [], None
        for seed in range(seeds):
            g = torch.Generator().manual_seed(1000 + seed)    # paired: same noise per seed
            shape = (n, mix.dim)
            x_T = (sde.prior_sample(shape, g, dtype=torch.float64) if sde is not None
                   else prior(shape, g))
            t0, c0 = time.perf_counter(), time.process_time()
            try:
                x = run(x_T, 2000 + seed)         # the sampler's own noise, paired too
            except (ValueError, FloatingPointError, RuntimeError) as err:
                failure = f"{type(err).__name__}: {err}"[:160]
                break
            walls.append(time.perf_counter() - t0)
            cpus.append(time.process_time() - c0)
            errs.append(_sw2(x, ref))
            if counter is not None:
                used.append(counter[-1]["nfe"])
                counter.clear()
        finite = [e for e in errs if math.isfinite(e)]
        row = {"mixture": mname, "method": name,
               "nfe": nfe if counter is None or not used else round(statistics.median(used)),
               "nan_seeds": len(errs) - len(finite), "error": failure}
        if schedule is not None:
            row["schedule"] = schedule
        if failure is None and len(finite) == len(errs):
            row.update(sw2_median=statistics.median(errs), sw2_min=min(errs), sw2_max=max(errs),
                       wall_median_s=statistics.median(walls), cpu_median_s=statistics.median(cpus))
        else:
            row.update(sw2_median=float("nan"), sw2_min=float("nan"), sw2_max=float("nan"),
                       wall_median_s=statistics.median(walls) if walls else float("nan"),
                       cpu_median_s=statistics.median(cpus) if cpus else float("nan"))
        rows.append(row)
        if checkpoint is not None:
            checkpoint()
        print(f"  {mname} {schedule or ''} {name} nfe={row['nfe']} sw2={row['sw2_median']:.4f}"
              + (f" ({failure})" if failure else ""), flush=True)
    return rows


def exact_study(quick: bool, n_override: int | None = None, seeds: int | None = None,
                repeats: int | None = None, use_diffusers: bool = True,
                nfes: list[int] | None = None, only: list[str] | None = None,
                parts: tuple[str, ...] = ("score", "solvers"), schedules: list[str] | None = None,
                checkpoint=None, lean: bool = False) -> dict:
    """Part 1: the score-SDE samplers (``"score"``) and the diffusion solvers on two schedules
    (``"solvers"``), each against diffusers, on the exact score of each mixture."""
    mixtures = {"ring2d": ring_mixture(), "aniso16d": anisotropic_mixture()}
    if only:
        unknown = sorted(set(only) - set(mixtures))
        if unknown:
            raise ValueError(f"only: unknown mixtures {unknown}; choose from {sorted(mixtures)}")
        mixtures = {k: v for k, v in mixtures.items() if k in only}
    bad = sorted(set(parts) - {"score", "solvers"})
    if bad or not parts:
        raise ValueError(f"parts: choose from score, solvers; got {list(parts)}")
    nfes = nfes or ([10, 50] if quick else [5, 10, 20, 50, 100, 200])
    seeds = seeds or (2 if quick else 5)
    repeats = repeats or (5 if quick else 20)
    diffusers = _diffusers_schedulers() if use_diffusers else None
    theirs = _theirs_discrete() if use_diffusers else {}
    out = {"nfes": nfes, "seeds": seeds, "repeats": repeats, "results": [], "solvers": [],
           "floors": {}, "n": {}, "diffusers": None, "parts": list(parts), "sigma_max": {},
           "schedules": list(schedules or SCHEDULES), "lean": lean,
           "variant_max_nfe": LEAN_VARIANT_MAX_NFE if lean else VARIANT_MAX_NFE}
    vmax = out["variant_max_nfe"]
    keep = lambda name: not (lean and any(d in name for d in LEAN_DROP))
    if diffusers is not None:
        import diffusers as _d
        out["diffusers"] = _d.__version__
    randn = lambda shape, g: torch.randn(shape, generator=g, dtype=torch.float64)
    for mname, mix in mixtures.items():
        n = n_override or (400 if quick else 20000)
        out["n"][mname] = n
        ref = mix.sample(n, torch.Generator().manual_seed(0))
        floor = torch.tensor([_sw2(mix.sample(n, torch.Generator().manual_seed(100 + k)), ref)
                              for k in range(repeats)])
        out["floors"][mname] = {"mean": float(floor.mean()), "sd": float(floor.std())}
        smax = ve_sigma_max(mix.sample(5000, torch.Generator().manual_seed(1)),
                            generator=torch.Generator().manual_seed(2))
        out["sigma_max"][mname] = smax
        if "score" in parts:
            sdes = [VPSDE(), VESDE(0.01, smax)]
            runs = []   # (name, nfe, sde, run(x_T, seed) -> x, evaluation counter or None)
            for sde in sdes:
                model = ExactMixtureModel(mix, sde)
                for name, fn in {**_score_methods(sde), **_exp_methods(sde)}.items():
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
            # NFE-major order (dopri5 last): a run stopped early still has whole low-NFE columns.
            runs = sorted((r for r in runs if keep(r[0])), key=lambda r: math.inf if r[1] is None else r[1])
            _measure(runs, mname, mix, ref, n, seeds, randn, into=out["results"],
                     checkpoint=checkpoint and (lambda: checkpoint(out)))
        if "solvers" in parts:
            for sname, (make, beta_schedule) in SCHEDULES.items():
                if schedules and sname not in schedules:
                    continue
                sched = make()
                model = ExactMixtureModel(mix, sched)
                runs = []
                for name, (fn, variant) in SOLVERS.items():
                    runs += [(name, nfe, None, lambda x, seed, nfe=nfe, fn=fn, m=model, sc=sched: fn(m, sc, x, nfe),
                              None) for nfe in nfes if not (variant and nfe > vmax)]
                for name, (cls, kw) in theirs.items():
                    runs += [(name, nfe, None, lambda x, seed, nfe=nfe, cls=cls, kw=kw, bs=beta_schedule,
                              sc=sched, mx=mix: _run_diffusers(cls, kw, bs, mx, sc, x, nfe), None)
                             for nfe in nfes]
                runs = sorted((r for r in runs if keep(r[0])), key=lambda r: r[1])
                _measure(runs, mname, mix, ref, n, seeds, randn, schedule=sname, into=out["solvers"],
                         checkpoint=checkpoint and (lambda: checkpoint(out)))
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
    rows = exact.get("solvers", [])
    if rows:
        panels = [(m, s) for m in exact["floors"] for s in SCHEDULES
                  if any(r["mixture"] == m and r["schedule"] == s for r in rows)]
        fig, axes = plt.subplots(len(panels) // 2 or 1, 2, figsize=(15, 5 * max(1, len(panels) // 2)),
                                 squeeze=False)
        for ax, (mname, sname) in zip(axes.flat, panels):
            rs = [r for r in rows if r["mixture"] == mname and r["schedule"] == sname]
            methods = list(dict.fromkeys(r["method"] for r in rs))
            colors = plt.cm.tab20(torch.linspace(0, 1, len(methods)).numpy())
            for color, method in zip(colors, methods):
                pts = [r for r in rs if r["method"] == method and _finite(r)]
                if not pts:
                    continue
                style = ":" if method.startswith("diffusers") else "-"
                ax.errorbar([r["nfe"] for r in pts], [r["sw2_median"] for r in pts],
                            yerr=[[r["sw2_median"] - r["sw2_min"] for r in pts],
                                  [r["sw2_max"] - r["sw2_median"] for r in pts]],
                            marker="o", ms=3, lw=1, ls=style, color=color, label=method)
            fl = exact["floors"][mname]
            ax.axhspan(fl["mean"] - fl["sd"], fl["mean"] + fl["sd"], color="grey", alpha=0.3)
            ax.set(xscale="log", yscale="log", xlabel="NFE", ylabel="sliced W2",
                   title=f"{mname}, {sname} schedule")
            ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        handles, labels = axes.flat[0].get_legend_handles_labels()
        fig.legend(handles, labels, fontsize=7, loc="center right")
        fig.tight_layout(rect=(0, 0, 0.8, 1))
        atomic_save_figure(fig, out_dir / "score_solvers_vs_nfe.png", dpi=100)
        files.append("score_solvers_vs_nfe.png")
    return files


def _finite(r) -> bool:
    return r.get("error") is None and math.isfinite(r["sw2_median"])


def _complete(rows: list[dict], nfe: int, exact: dict) -> bool:
    """Whether every method run at the smallest NFE (spacing alternatives up to their
    limit) also has its row at ``nfe``: a run stopped early leaves a partial column."""
    if not rows:
        return False
    vmax = exact.get("variant_max_nfe", VARIANT_MAX_NFE)
    variants = {name for name, (_, v) in SOLVERS.items() if v}
    first = min(r["nfe"] for r in rows)
    want = {r["method"] for r in rows if r["nfe"] == first
            and not (r["method"] in variants and nfe > vmax)}
    return want <= {r["method"] for r in rows if r["nfe"] == nfe}


def _solver_goal(exact: dict, k: float = 1.0) -> list[dict]:
    """Per mixture, schedule and NFE: the diffusion package's best solver against diffusers' best.

    Met when ours <= theirs + ``k`` floor sd. A NaN or an error is never the best row.
    """
    rows = []
    for mname, fl in exact["floors"].items():
        for sname in SCHEDULES:
            for nfe in exact["nfes"]:
                cell = [r for r in exact.get("solvers", []) if r["mixture"] == mname
                        and r["schedule"] == sname]
                if not _complete(cell, nfe, exact):
                    continue
                at = [r for r in cell if r["nfe"] == nfe and _finite(r)]
                ours = [r for r in at if not r["method"].startswith("diffusers")]
                theirs = [r for r in at if r["method"].startswith("diffusers")]
                if not ours or not theirs:
                    continue
                o = min(ours, key=lambda r: r["sw2_median"])
                t = min(theirs, key=lambda r: r["sw2_median"])
                rows.append({"mixture": mname, "schedule": sname, "nfe": nfe, "ours": o["method"],
                             "ours_sw2": o["sw2_median"], "diffusers": t["method"],
                             "diffusers_sw2": t["sw2_median"], "tol": k * fl["sd"],
                             "gap_sd": (o["sw2_median"] - t["sw2_median"]) / fl["sd"],
                             "met": o["sw2_median"] <= t["sw2_median"] + k * fl["sd"]})
    return rows


def _goal(exact: dict, k: float = 1.0) -> list[dict]:
    """Per mixture and NFE: the best score-package sampler against diffusers' best scheduler.

    Fixed-NFE methods only (dopri5 picks its own NFE). Met when ours <= diffusers'
    + ``k`` floor sd: ``k`` standard deviations of SW2 between independent exact sets
    is the resolution of the metric at this n.
    """
    rows = []
    for mname, fl in exact["floors"].items():
        for nfe in exact["nfes"]:
            mine = [r for r in exact["results"] if r["mixture"] == mname and "dopri5" not in r["method"]]
            if not _complete(mine, nfe, exact):
                continue
            at = [r for r in mine if r["nfe"] == nfe and _finite(r)]
            ours = [r for r in at if r["method"].startswith(("vp ", "ve "))]
            theirs = [r for r in at if r["method"].startswith("diffusers")]
            package = [r for r in exact.get("solvers", []) if r["mixture"] == mname and r["nfe"] == nfe
                       and r["schedule"] == "linear" and _finite(r)
                       and not r["method"].startswith("diffusers")]
            if not ours or not theirs:
                continue
            best = lambda rs: min(rs, key=lambda row: row["sw2_median"])
            o, t = best(ours), best(theirs)
            rows.append({"mixture": mname, "nfe": nfe, "ours": o["method"], "ours_sw2": o["sw2_median"],
                         "diffusers": t["method"], "diffusers_sw2": t["sw2_median"],
                         "package": best(package)["method"] if package else None,
                         "package_sw2": best(package)["sw2_median"] if package else None,
                         "tol": k * fl["sd"], "gap_sd": (o["sw2_median"] - t["sw2_median"]) / fl["sd"],
                         "met": o["sw2_median"] <= t["sw2_median"] + k * fl["sd"]})
    return rows


def _goals_markdown(exact: dict, digits: dict | None) -> list[str]:
    goal = _goal(exact)
    lines = ["### Goals", ""]
    lines.append("- Error against NFE and against wall time, one figure each, both mixtures, every "
                 "method in one run on paired noise: **met** (the figures below; the tables hold "
                 "the numbers).")
    if goal:
        met = all(r["met"] for r in goal)
        lines += [f"- Best score-SDE sampler of this project at or below diffusers' best score-SDE "
                  f"scheduler at every NFE, within one floor sd: "
                  f"**{'met' if met else 'not met'}** "
                  f"({sum(r['met'] for r in goal)} of {len(goal)} mixture/NFE pairs; NFE measured: "
                  f"{', '.join(str(k) for k in sorted({r['nfe'] for r in goal}))}).", "",
                  "| mixture | NFE | best here (SW2) | best diffusers (SW2) | best DDPM-family, linear (SW2) | "
                  "gap / floor sd | met |", "|---|---|---|---|---|---|---|"]
        for r in goal:
            pk = f"{r['package']} ({r['package_sw2']:.4f})" if r["package"] else "-"
            lines.append(f"| {r['mixture']} | {r['nfe']} | {r['ours']} ({r['ours_sw2']:.4f}) | "
                         f"{r['diffusers']} ({r['diffusers_sw2']:.4f}) | {pk} | {r['gap_sd']:+.2f} | "
                         f"{'yes' if r['met'] else 'no'} |")
        lines.append("")
    sgoal = _solver_goal(exact)
    if sgoal:
        met = all(r["met"] for r in sgoal)
        lines += [f"- Diffusion solvers: our best at or below diffusers' best at every NFE, both "
                  f"mixtures and both schedules, within one floor sd: **{'met' if met else 'not met'}** "
                  f"({sum(r['met'] for r in sgoal)} of {len(sgoal)} mixture/schedule/NFE cells; NFE "
                  f"measured: {', '.join(str(k) for k in sorted({r['nfe'] for r in sgoal}))}).", "",
                  "| mixture | schedule | NFE | best of ours (SW2) | best of diffusers (SW2) | "
                  "gap / floor sd | met |", "|---|---|---|---|---|---|---|"]
        for r in sgoal:
            lines.append(f"| {r['mixture']} | {r['schedule']} | {r['nfe']} | {r['ours']} "
                         f"({r['ours_sw2']:.4f}) | {r['diffusers']} ({r['diffusers_sw2']:.4f}) | "
                         f"{r['gap_sd']:+.2f} | {'yes' if r['met'] else 'no'} |")
        lines.append("")
    if not goal and not sgoal:
        lines.append("- Comparison with diffusers' schedulers: **not measured** (diffusers not installed).")
    rows = exact["results"] + exact.get("solvers", [])
    silent = [r for r in rows if r["nan_seeds"] and not r.get("error")]
    named = [r for r in rows if r.get("error")]
    ours_silent = [r for r in silent if not r["method"].startswith("diffusers")]
    lines.append(f"- Never a silent NaN (ours): **{'met' if not ours_silent else 'not met'}** "
                 f"({len(ours_silent)} of our rows returned non-finite samples without an error; "
                 f"{len([r for r in named if not r['method'].startswith('diffusers')])} of ours stopped "
                 f"with a named error; diffusers: {len(silent) - len(ours_silent)} silent non-finite rows).")
    n_min = min(exact["n"].values())
    lines.append(f"- 20,000 samples per set: **{'met' if n_min >= 20000 else 'not met'}** "
                 f"(n = {exact['n']}).")
    lines.append(f"- 20-repeat noise floor with paired seeds: **{'met' if exact['repeats'] >= 20 else 'not met'}** "
                 f"({exact['repeats']} independent exact sets; every method sees the same prior draws "
                 f"and sampler seeds, {exact['seeds']} seeds).")
    lines.append("- Digits (VE/VP models trained from the configs, Fréchet distance against NFE and "
                 "time, PF-ODE bits/dim): " + ("**measured** (table above)." if digits else
                 "**not run** here (`--no-digits`)."))
    return lines + [""]


def _solvers_markdown(exact: dict) -> list[str]:
    """One table per mixture and schedule for the diffusion solvers, then the spacing verdicts."""
    rows = exact.get("solvers", [])
    if not rows:
        return []
    nfes = exact["nfes"]
    lines = ["### Diffusion solvers on two schedules, beside diffusers", "",
             "The same exact model as a discrete 1000-step eps-model (linear betas 1e-4..0.02; "
             "cosine, `squaredcos_cap_v2`), prior draws N(0, I) shared by every row. SW2 median "
             "(min-max over seeds); `NaN` marks a row with non-finite samples, `err` one that "
             f"stopped with a named error; spacing alternatives run at NFE <= "
             f"{exact.get('variant_max_nfe', VARIANT_MAX_NFE)}. "
             "Last column: median CPU seconds at the largest NFE run.", ""]
    for mname, fl in exact["floors"].items():
        for sname in SCHEDULES:
            rs = [r for r in rows if r["mixture"] == mname and r["schedule"] == sname]
            if not rs:
                continue
            lines += [f"**{mname}, {sname}** (floor {fl['mean']:.4f} ± {fl['sd']:.4f})", "",
                      "| method | " + " | ".join(f"NFE {k}" for k in nfes) + " | CPU s |",
                      "|---" * (len(nfes) + 2) + "|"]
            for method in dict.fromkeys(r["method"] for r in rs):
                by = {r["nfe"]: r for r in rs if r["method"] == method}
                cells = []
                for k in nfes:
                    r = by.get(k)
                    if r is None:
                        cells.append("-")
                    elif r.get("error"):
                        cells.append("err")
                    elif r["nan_seeds"]:
                        cells.append("NaN")
                    else:
                        cells.append(f"{r['sw2_median']:.4f} ({r['sw2_min']:.3f}-{r['sw2_max']:.3f})")
                top = max(by)
                lines.append(f"| {method} | " + " | ".join(cells) + f" | {by[top]['cpu_median_s']:.2f} |")
            lines.append("")
    errors = sorted({(r["method"], r["schedule"], r["error"]) for r in rows if r.get("error")})
    if errors:
        lines += ["Named errors:", ""] + [f"- {m} ({s}): `{e}`" for m, s, e in errors] + [""]
    # Spacing verdicts: for each solver with two spacings, which wins at each NFE <= 50.
    vmax = exact.get("variant_max_nfe", VARIANT_MAX_NFE)
    lines += ["Spacing (the samplers' defaults): per solver, the spacing with the lower median "
              f"SW2 at each NFE up to {vmax}, over both mixtures and schedules.", "",
              "| solver | schedule | mixture | " + " | ".join(f"NFE {k}" for k in nfes if k <= vmax)
              + " |", "|---" * (3 + len([k for k in nfes if k <= vmax])) + "|"]
    for base, alt in (("dpm++2m (trailing)", "dpm++2m (log-snr)"), ("dpm++3m (trailing)", "dpm++3m (log-snr)"),
                      ("unipc-type (trailing)", "unipc-type (log-snr)"), ("heun (trailing)", "heun (karras)")):
        for sname in SCHEDULES:
            for mname in exact["floors"]:
                cells = []
                for k in nfes:
                    if k > vmax:
                        continue
                    a = [r for r in rows if r["method"] == base and r["schedule"] == sname
                         and r["mixture"] == mname and r["nfe"] == k]
                    b = [r for r in rows if r["method"] == alt and r["schedule"] == sname
                         and r["mixture"] == mname and r["nfe"] == k]
                    if not a or not b:
                        cells.append("-")
                        continue
                    va = a[0]["sw2_median"] if _finite(a[0]) else math.inf
                    vb = b[0]["sw2_median"] if _finite(b[0]) else math.inf
                    win = base.split("(")[1][:-1] if va <= vb else alt.split("(")[1][:-1]
                    cells.append(f"{win} ({min(va, vb):.3f} vs {max(va, vb):.3g})")
                lines.append(f"| {base.split(' (')[0]} | {sname} | {mname} | " + " | ".join(cells) + " |")
    return lines + [""]


def _figures_markdown(exact: dict, files: list[str]) -> list[str]:
    lines = ["### Figures", ""]
    for f in files:
        if f == "score_solvers_vs_nfe.png":
            lines.append(f"- `{f}`: sliced W2 (log) against NFE (log) for the diffusion solvers, one "
                         "panel per mixture and schedule (rows: mixtures; columns: linear, cosine); "
                         "ours solid, diffusers' dotted, bars the [min, max] over seeds, the grey "
                         "band the noise floor mean ± sd; rows with NaN or an error are left out.")
            continue
        axis = "NFE" if "nfe" in f else "median wall time per run (s)"
        lines.append(f"- `{f}`: sliced W2 (log) against {axis} (log), left the 2-D ring, right the "
                     "16-D anisotropic mixture; one line per method (VP solid, VE dashed, diffusers' "
                     "schedulers and the DDPM family dotted), bars the [min, max] over seeds, the "
                     "grey band the noise floor mean ± sd.")
    for mname, fl in exact["floors"].items():
        rs = [r for r in exact["results"] if r["mixture"] == mname and _finite(r)]
        if not rs:
            continue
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
    def one(mixtures, n, parts=None):
        return (f"`python scripts/bench/score.py --mixtures {mixtures} --n {n} --seeds {exact['seeds']}"
                f" --repeats {exact['repeats']} --nfes {','.join(map(str, exact['nfes']))}"
                + (f" --parts {parts}" if parts else "") + (" --lean" if exact.get("lean") else "")
                + ("" if digits else " --no-digits") + ("" if exact["diffusers"] else " --no-diffusers")
                + " --out DIR`")
    if exact.get("parallel_parts"):
        pieces = exact.get("pieces") or [(m, None) for m in exact["n"]]
        return ("; ".join(one(m, exact["n"][m], p) for m, p in pieces)
                + ", side by side, joined by `python scripts/bench/score.py --merge DIR... --out benchmarks`")
    ns = set(exact["n"].values())
    return one(",".join(exact["n"]), ns.pop()) if len(ns) == 1 else "`python scripts/benchmark.py score`"


def _markdown(exact: dict, digits: dict | None, files: list[str], load: tuple) -> str:
    lines = ["## Score-SDE samplers", "",
             f"{_commands(exact, digits)} (torch {torch.__version__}, "
             f"{exact.get('threads', torch.get_num_threads())} thread(s) per process; load average {load[0]:.1f} -> {load[1]:.1f}). "
             f"Exact mixture score; sliced W2 (256 projections) to an exact set of n = "
             f"{exact['n']}; medians over {exact['seeds']} paired seeds [min, max]; noise floor "
             f"from {exact['repeats']} independent exact sets (mean ± sd). "
             + (f"diffusers {exact['diffusers']}." if exact["diffusers"] else
                "diffusers not installed: its schedulers are left out.")
             + f" Exact-score study: {exact['seconds']:.0f} s"
             + (f" ({exact['parallel_parts']} processes side by side)."
                if exact.get("parallel_parts") else "."), ""]
    if exact.get("stopped_early"):
        lines += [f"**Stopped before the end of its grid** (mixtures {sorted(set(exact['stopped_early']))}): "
                  "the rows run NFE by NFE, all methods at the smallest NFE first, so every column "
                  "but the last one reached is complete; a '-' cell was not reached. Rows left out by `--lean`: "
                  + ", ".join(f"`{d}`" for d in LEAN_DROP) + "." if exact.get("lean") else
                  f"**Stopped before the end of its grid** (mixtures {sorted(set(exact['stopped_early']))}).", ""]
    elif exact.get("lean"):
        lines += ["Rows left out by `--lean`: " + ", ".join(f"`{d}`" for d in LEAN_DROP) + ".", ""]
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
    lines += [""] + _solvers_markdown(exact) + _goals_markdown(exact, digits) + _figures_markdown(exact, files)
    return "\n".join(lines)


def run(out_dir: Path, quick: bool = False, n: int | None = None, digits: bool = True,
        seeds: int | None = None, repeats: int | None = None, use_diffusers: bool = True,
        nfes: list[int] | None = None, mixtures: list[str] | None = None,
        parts: tuple[str, ...] = ("score", "solvers"), schedules: list[str] | None = None,
        lean: bool = False) -> str:
    """Run the section, write ``score.json`` and the PNGs into ``out_dir``; return Markdown.

    ``digits=False`` skips Part 2 (training the two digits models); ``use_diffusers=False``
    leaves diffusers' schedulers out even when it is installed.
    """
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    start_load = _load()
    t0 = time.perf_counter()
    partial = out_dir / "score.partial.json"
    exact = exact_study(quick, n, seeds, repeats, use_diffusers, nfes, mixtures, tuple(parts), schedules,
                        checkpoint=lambda e: atomic_write_text(partial, json.dumps(
                            {**e, "seconds": time.perf_counter() - t0, "load": [start_load, _load()],
                             "threads": torch.get_num_threads()}, default=float)),
                        lean=lean)
    exact["seconds"] = time.perf_counter() - t0
    digits_out = None if (quick or not digits) else digits_study(1000)
    exact["load"] = [start_load, _load()]
    exact["threads"] = torch.get_num_threads()
    files = _plot(exact, out_dir)
    atomic_write_text(out_dir / "score.json", json.dumps({"exact": exact, "digits": digits_out},
                                                         indent=1, default=float))
    return _markdown(exact, digits_out, files, tuple(exact["load"]))


def merge(parts: list[Path], out_dir: Path) -> None:
    """Join the ``score.json`` of runs over disjoint (mixture, part) pieces, run side by side.

    The grid, seeds, repeats and diffusers version must agree, and so must the floor of
    a mixture that two pieces share (same seeds: same sets); the load and seconds
    become the widest span over the pieces.
    """
    def read(d):
        full = Path(d) / "score.json"
        if full.exists():
            return json.loads(full.read_text())
        # A run stopped before its end: its checkpoint holds the rows finished so far.
        part = json.loads((Path(d) / "score.partial.json").read_text())
        part.setdefault("seconds", float("nan"))
        part.setdefault("load", [float("nan"), float("nan")])
        part["stopped_early"] = True
        return {"exact": part, "digits": None}

    datas = [read(d) for d in parts]
    exact = dict(datas[0]["exact"])
    exact["results"], exact["solvers"], exact["floors"], exact["n"], exact["pieces"] = [], [], {}, {}, []
    exact["sigma_max"] = {}
    seen = set()
    for d in datas:
        e = d["exact"]
        for key in ("nfes", "seeds", "repeats", "diffusers"):
            if e[key] != exact[key]:
                raise ValueError(f"parts: {key} differs between runs ({e[key]} vs {exact[key]})")
        scheds = e.get("schedules", list(SCHEDULES))
        for m in e["floors"]:
            for p in e.get("parts", ["score"]):
                for key in ([(m, p)] if p == "score" else [(m, p, sc) for sc in scheds]):
                    if key in seen:
                        raise ValueError(f"parts: {key} appears twice")
                    seen.add(key)
            if m in exact["floors"] and exact["floors"][m] != e["floors"][m]:
                raise ValueError(f"parts: the floor of {m} differs between runs")
            label = ",".join(e.get("parts", ["score"]))
            if "solvers" in label and len(scheds) < len(SCHEDULES):
                label += f" --schedules {','.join(scheds)}"
            exact["pieces"].append((m, label))
        exact["results"] += e["results"]
        exact["solvers"] += e.get("solvers", [])
        exact["floors"].update(e["floors"])
        exact["n"].update(e["n"])
        exact["sigma_max"].update(e.get("sigma_max", {}))
    exact["seconds"] = max(d["exact"]["seconds"] for d in datas)
    exact["load"] = [min(d["exact"]["load"][0] for d in datas), max(d["exact"]["load"][1] for d in datas)]
    exact["parallel_parts"] = len(datas)
    exact["stopped_early"] = [m for d in datas if d["exact"].get("stopped_early")
                              for m in d["exact"]["floors"]]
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
    parser.add_argument("--parts", type=lambda v: tuple(v.split(",")), default=("score", "solvers"),
                        help="comma-separated subset of score,solvers (default both)")
    parser.add_argument("--schedules", type=lambda v: v.split(","), default=None,
                        help="with the solvers part: comma-separated subset of linear,cosine")
    parser.add_argument("--lean", action="store_true",
                        help="leave out the rows in LEAN_DROP and run spacing alternatives to NFE 20")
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
               mixtures=args.mixtures, parts=args.parts, schedules=args.schedules, lean=args.lean)
    atomic_write_text(args.out / "score.md", text + "\n")
    print(text)
    sys.exit(0)
