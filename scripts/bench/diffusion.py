"""Benchmark section ``diffusion``: sampler error against NFE and wall time, and digits runs.

Part 1 drives every sampler with the *exact* eps-model of two Gaussian
mixtures (a 2-D ring of 8 modes; 16-D, 5 anisotropic modes with condition
number 100 and weights 1:2:3:4:5), so the error is the sampler's alone. When
diffusers is importable, its schedulers run beside ours on the same exact
model. Part 2 trains DDPM and VDM briefly on digits and reports bits/dim and the
shared digits Fréchet distance against sampling NFE, over ``SAMPLE_SEEDS``
sampling seeds of one training run per model.

Part 1 is deterministic (fixed seeds for data, noise and projections), so a
run may take it from an earlier run's JSON instead of recomputing it: set
``DCOURSE_DIFFUSION_EXACT_FROM=benchmarks/diffusion.json``. The Markdown then
says so, and its wall-time columns are that earlier run's.
"""

from __future__ import annotations

import json
import math
import os
import statistics
import sys
import time
from pathlib import Path

import torch

from diffusion_course.atomic import atomic_write_text
from diffusion_course.metrics import sliced_wasserstein2
from diffusion_course.models.diffusion import (
    ExactMixtureModel,
    anisotropic_mixture,
    cosine_schedule,
    ddim_sample,
    ddpm_sample,
    dpmpp_2m_sample,
    heun_sample,
    linear_schedule,
    ring_mixture,
)

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _headline import fmt_spread, over_seeds  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
NFES = [5, 10, 20, 50, 100, 1000]
OURS = {
    "ddpm (posterior var)": lambda m, s, x, n, g: ddpm_sample(m, s, x, n, generator=g),
    "ddpm (beta var)": lambda m, s, x, n, g: ddpm_sample(m, s, x, n, variance="beta", generator=g),
    "ddim (eta=0)": lambda m, s, x, n, g: ddim_sample(m, s, x, n),
    "heun (trailing)": lambda m, s, x, n, g: heun_sample(m, s, x, n),
    "heun (karras)": lambda m, s, x, n, g: heun_sample(m, s, x, n, spacing="karras"),
    "dpm++2m (log-snr)": lambda m, s, x, n, g: dpmpp_2m_sample(m, s, x, n),
    "dpm++2m (trailing)": lambda m, s, x, n, g: dpmpp_2m_sample(m, s, x, n, spacing="trailing"),
}

# ---------------------------------------------------------------------------
# Metrics


def _sw2(x, ref):
    return sliced_wasserstein2(x.double(), ref, 256, torch.Generator().manual_seed(123))


def _errors(mix, x, ref):
    finite = bool(torch.isfinite(x).all())
    if not finite:
        return {"sw2": None, "mode_tv": None, "nan": True}
    return {"sw2": _sw2(x, ref), "mode_tv": mix.mode_weight_error(x), "nan": False}


def _floor(mix, ref, n, pairs=5):
    g = torch.Generator().manual_seed(777)
    vals = torch.tensor([_sw2(mix.sample(n, g), ref) for _ in range(pairs)])
    tv = torch.tensor([mix.mode_weight_error(mix.sample(n, g)) for _ in range(pairs)])
    return {"sw2_mean": float(vals.mean()), "sw2_sd": float(vals.std()),
            "mode_tv_mean": float(tv.mean())}


# ---------------------------------------------------------------------------
# diffusers, driven by the same exact model


def _diffusers_runs():
    try:
        import diffusers
    except ImportError:
        return None
    common = {"num_train_timesteps": 1000}
    return diffusers, {
        "DDPM": (diffusers.DDPMScheduler, {"clip_sample": False, "variance_type": "fixed_small"}),
        "DDIM": (diffusers.DDIMScheduler, {"clip_sample": False, "set_alpha_to_one": True,
                                           "timestep_spacing": "trailing"}),
        "Euler": (diffusers.EulerDiscreteScheduler, {"timestep_spacing": "trailing"}),
        "Heun": (diffusers.HeunDiscreteScheduler, {"timestep_spacing": "trailing"}),
        "DPM-Solver++ 2M": (diffusers.DPMSolverMultistepScheduler,
                            {"algorithm_type": "dpmsolver++", "solver_order": 2}),
        "UniPC": (diffusers.UniPCMultistepScheduler, {}),
    }, common


def _run_theirs(cls, kwargs, beta_schedule, mix, ours_sched, x_T, nfe, g):
    """One diffusers scheduler loop; returns (samples, model calls)."""
    sched = cls(num_train_timesteps=1000, beta_schedule=beta_schedule, **kwargs)
    n_set = (nfe + 1) // 2 if "Heun" in cls.__name__ else nfe
    sched.set_timesteps(n_set)
    exact = ExactMixtureModel(mix, ours_sched)
    x = x_T * sched.init_noise_sigma
    calls = 0
    sigma_based = cls.__name__ in ("EulerDiscreteScheduler", "HeunDiscreteScheduler")
    for t in sched.timesteps:
        inp = sched.scale_model_input(x, t)
        if sigma_based:
            # Their model sees x / sqrt(sigma^2 + 1) at VE sigma: alpha = 1/sqrt(1+s^2).
            s = float(sched.sigmas[sched.step_index])
            a, sg = 1 / math.sqrt(1 + s * s), s / math.sqrt(1 + s * s)
            score = mix.noised_score(inp.double(), torch.tensor(a), torch.tensor(sg))
            eps = (-sg * score).to(x.dtype)
        else:
            eps = exact(inp, torch.full((x.shape[0],), int(t)))
        calls += 1
        kw = {"generator": g} if "DDPM" in cls.__name__ else {}
        x = sched.step(eps, t, x, **kw).prev_sample
    return x, calls


# ---------------------------------------------------------------------------
# Part 1: exact-model study


def exact_study(quick: bool) -> dict:
    sizes = {"ring2d": 500, "aniso16d": 500} if quick else {"ring2d": 2000, "aniso16d": 2500}
    nfes = [5, 20, 100] if quick else NFES
    mixtures = {"ring2d": ring_mixture(), "aniso16d": anisotropic_mixture()}
    schedules = {"linear": (linear_schedule(), "linear"),
                 "cosine": (cosine_schedule(), "squaredcos_cap_v2")}
    theirs = _diffusers_runs()
    out = {"n": sizes, "nfes": nfes, "results": [], "floors": {},
           "diffusers": None if theirs is None else theirs[0].__version__}
    for mname, mix in mixtures.items():
        n = sizes[mname]
        ref = mix.sample(n, torch.Generator().manual_seed(1))
        out["floors"][mname] = _floor(mix, ref, n)
        for sname, (sched, beta_schedule) in schedules.items():
            x_T = torch.randn(n, mix.dim, generator=torch.Generator().manual_seed(2))
            for name, fn in OURS.items():
                for nfe in nfes:
                    model = ExactMixtureModel(mix, sched)
                    start = time.perf_counter()
                    x = fn(model, sched, x_T, nfe, torch.Generator().manual_seed(3))
                    wall = time.perf_counter() - start
                    out["results"].append({"mixture": mname, "schedule": sname, "who": "ours",
                                           "sampler": name, "nfe": model.calls, "wall_s": wall,
                                           **_errors(mix, x, ref)})
                    print(f"  {mname} {sname} ours {name} nfe={nfe} {out['results'][-1]['sw2']}",
                          flush=True)
            if theirs is None:
                continue
            for name, (cls, kwargs) in theirs[1].items():
                for nfe in nfes:
                    start = time.perf_counter()
                    try:
                        x, calls = _run_theirs(cls, kwargs, beta_schedule, mix, sched, x_T, nfe,
                                               torch.Generator().manual_seed(3))
                        res = _errors(mix, x, ref)
                    except Exception as err:            # a failure of theirs is a result
                        calls, res = nfe, {"sw2": None, "mode_tv": None, "nan": True,
                                           "error": f"{type(err).__name__}: {err}"[:200]}
                    out["results"].append({"mixture": mname, "schedule": sname, "who": "diffusers",
                                           "sampler": name, "nfe": calls,
                                           "wall_s": time.perf_counter() - start, **res})
                    print(f"  {mname} {sname} diffusers {name} nfe={nfe} {res['sw2']}", flush=True)
    out["stress"] = stress_cases(theirs, sizes["aniso16d"])
    return out


def stress_cases(theirs, n: int) -> list[dict]:
    """The cases where float32 tables or spacings break samplers: NaN or not, both sides."""
    mix = anisotropic_mixture()
    ref = mix.sample(n, torch.Generator().manual_seed(1))
    x_T = torch.randn(n, mix.dim, generator=torch.Generator().manual_seed(2))
    rows = []
    cos = cosine_schedule()
    cases = [
        ("cosine + karras spacing, 10 NFE", "squaredcos_cap_v2", cos, 10, True),
        ("cosine + karras spacing, 50 NFE", "squaredcos_cap_v2", cos, 50, True),
        ("multistep at 1000 steps, cosine (beta to 0.999)", "squaredcos_cap_v2", cos, 1000, False),
        ("multistep at 1000 steps, linear", "linear", linear_schedule(), 1000, False),
    ]
    for label, beta_schedule, sched, nfe, karras in cases:
        spacing = "karras" if karras else "log_snr"
        x = dpmpp_2m_sample(ExactMixtureModel(mix, sched), sched, x_T, nfe, spacing=spacing)
        rows.append({"case": label, "who": "ours dpm++2m", **_errors(mix, x, ref)})
        x = heun_sample(ExactMixtureModel(mix, sched), sched, x_T, nfe if nfe % 2 else nfe - 1,
                        spacing=spacing)
        rows.append({"case": label, "who": "ours heun", **_errors(mix, x, ref)})
        if theirs is None:
            continue
        d = theirs[0]
        for name, cls, kw in [("DPM-Solver++ 2M", d.DPMSolverMultistepScheduler,
                               {"algorithm_type": "dpmsolver++"}),
                              ("Euler", d.EulerDiscreteScheduler, {}),
                              ("Heun", d.HeunDiscreteScheduler, {})]:
            if karras:
                kw = {**kw, "use_karras_sigmas": True}
            elif name != "DPM-Solver++ 2M":
                continue
            try:
                x, _ = _run_theirs(cls, kw, beta_schedule, mix, sched, x_T, nfe,
                                   torch.Generator().manual_seed(3))
                res = _errors(mix, x, ref)
            except Exception as err:
                res = {"sw2": None, "mode_tv": None, "nan": True,
                       "error": f"{type(err).__name__}: {err}"[:200]}
            rows.append({"case": label, "who": f"diffusers {name}", **res})
    return rows


# ---------------------------------------------------------------------------
# Part 2: digits


SAMPLE_SEEDS = 5  # sampling seeds per row; headline statistics need at least five
# (sampler, NFEs) rows of the digits study; each costs about NFE x 0.13 CPU s per sampling seed,
# so the rows in SEED0_ONLY (more than the rest of a seed's rows together) run once
DIGIT_ROWS = (("dpmpp_2m", [5, 10, 20, 50]), ("ddim", [10, 50, 200]), ("ddpm", [50, 200, 1000]))
SEED0_ONLY = {("ddim", 200), ("ddpm", 200), ("ddpm", 1000)}


def digits_study(quick: bool) -> dict:
    """Train DDPM and VDM on digits once each; FD of 500 samples per row and sampling seed.

    One training run per model (training five seeds of both costs about half an
    hour of a shared core), so a row's spread over ``SAMPLE_SEEDS`` sampling
    seeds covers sampling and the metric's noise, not training. Rows in
    ``SEED0_ONLY`` are sampled once.
    """
    from diffusion_course.data import DataConfig, load_dataset
    from diffusion_course.fid import frechet_digits_distance, frechet_floor
    from diffusion_course.train.config import load_config
    from diffusion_course.train.loop import train

    steps = 100 if quick else 1000
    _, test = load_dataset(DataConfig(name="digits", pixel_range="signed"))
    unit_test = (test + 1) / 2
    out = {"steps": steps, "sample_seeds": SAMPLE_SEEDS, "training_runs": 1,
           "floor_fd": frechet_floor(), "models": {}}
    runs_dir = ROOT / "runs" / ("bench-quick" if quick else "bench")
    for name in ("ddpm_digits", "vdm_digits"):
        cfg = load_config(ROOT / "configs" / f"{name}.yaml",
                          [f"train.steps={steps}", "train.eval_every=250", "train.fid_samples=0",
                           f"out_dir={runs_dir / name}", "train.progress=false"])
        start, cpu = time.perf_counter(), time.process_time()
        result = train(cfg, resume=True)
        train_cpu = time.process_time() - cpu
        model = result.model.eval()
        rows = []
        for sampler, nfes in DIGIT_ROWS:
            for nfe in nfes if not quick else nfes[:1]:
                if name.startswith("vdm") and (sampler, nfe) == ("ddpm", 1000):
                    continue
                fds, walls = [], []
                for seed in range(1 if (sampler, nfe) in SEED0_ONLY else SAMPLE_SEEDS):
                    g = torch.Generator().manual_seed(5 + seed)
                    t0 = time.perf_counter()
                    with torch.no_grad():
                        x = model.sample(500, generator=g, nfe=nfe, sampler=sampler)
                    walls.append(time.perf_counter() - t0)
                    fds.append(frechet_digits_distance(((x + 1) / 2).clamp(0, 1), unit_test))
                rows.append({"sampler": sampler, "nfe": nfe, "fd_per_seed": fds,
                             "fd": over_seeds(fds), "wall_s": statistics.median(walls)})
                print(f"  {name} {sampler} nfe={nfe} FD {fmt_spread(rows[-1]['fd'], 2)}", flush=True)
        bpd = [r["bpd"] for r in result.records if r.get("bpd") is not None]
        out["models"][name] = {"records": result.records, "summary": rows,
                               "final_bpd": bpd[-1] if bpd else None, "train_cpu_s": train_cpu,
                               "train_wall_s": result.records[-1].get("wall_time"),
                               "total_s": time.perf_counter() - start}
    return out


# ---------------------------------------------------------------------------
# Report


def _plot(exact: dict, digits: dict | None, out_dir: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    fig, axes = plt.subplots(2, 2, figsize=(12, 9))
    for ax, (mname, sname) in zip(axes.flat, [(m, s) for m in ("ring2d", "aniso16d")
                                              for s in ("linear", "cosine")]):
        rows = [r for r in exact["results"] if r["mixture"] == mname and r["schedule"] == sname]
        for who, style in (("ours", "-o"), ("diffusers", "--x")):
            for name in dict.fromkeys(r["sampler"] for r in rows if r["who"] == who):
                pts = [(r["nfe"], r["sw2"]) for r in rows
                       if r["who"] == who and r["sampler"] == name and r["sw2"] is not None]
                if pts:
                    ax.loglog(*zip(*pts), style, label=f"{who}: {name}", ms=3)
        f = exact["floors"][mname]
        ax.axhspan(f["sw2_mean"] - f["sw2_sd"], f["sw2_mean"] + f["sw2_sd"], color="gray",
                   alpha=0.3, label="noise floor (exact vs exact)")
        ax.set_title(f"{mname}, {sname} schedule")
        ax.set_xlabel("model evaluations (NFE)")
        ax.set_ylabel("sliced W2 to exact samples")
    axes[0, 0].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(out_dir / "diffusion_exact_nfe.png", dpi=110)
    plt.close(fig)
    files.append("diffusion_exact_nfe.png")
    if digits:
        fig, axes = plt.subplots(1, 3, figsize=(15, 4))
        for color, (name, m) in zip(("C0", "C3"), digits["models"].items()):
            recs = [r for r in m["records"] if r.get("bpd") is not None]
            axes[0].plot([r["wall_time"] for r in recs], [r["bpd"] for r in recs], "-o", ms=3,
                         color=color, label=name)
            trecs = [r for r in m["records"] if r.get("train_loss") is not None]
            axes[1].plot([r["wall_time"] for r in trecs], [r["train_loss"] for r in trecs], "-o",
                         ms=3, color=color, label=name)
            for sampler, style in (("dpmpp_2m", "-o"), ("ddim", "--s"), ("ddpm", ":^")):
                rows = [r for r in m["summary"] if r["sampler"] == sampler]
                if rows:
                    nfe = [r["nfe"] for r in rows]
                    med = [r["fd"]["median"] for r in rows]
                    err = [[r["fd"]["median"] - r["fd"]["min"] for r in rows],
                           [r["fd"]["max"] - r["fd"]["median"] for r in rows]]
                    axes[2].errorbar(nfe, med, yerr=err, fmt=style, color=color, ms=4, capsize=3,
                                     label=f"{name} {sampler}")
        axes[2].set_xscale("log")
        axes[2].set_yscale("log")
        axes[2].axhline(digits["floor_fd"], color="gray", ls=":", label="floor (test vs train)")
        axes[0].set(xlabel="wall time (s)", ylabel="test bits/dim", title="held-out bits/dim")
        axes[1].set(xlabel="wall time (s)", ylabel="training loss", title="training loss")
        axes[2].set(xlabel="NFE", ylabel="digits Fréchet distance",
                    title="FD vs sampling NFE (median, min-max over sampling seeds)")
        for ax in axes:
            ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out_dir / "diffusion_digits.png", dpi=110)
        plt.close(fig)
        files.append("diffusion_digits.png")
    return files


def _fmt(v, nan):
    return "NaN" if nan else ("—" if v is None else f"{v:.3f}")


def _markdown(exact: dict, digits: dict | None, files: list[str]) -> str:
    lines = ["## Diffusion: sampler error against NFE, and digits", ""]
    lines += ["Exact eps-model of two Gaussian mixtures (samples per set: " +
              ", ".join(f"{k} {v}" for k, v in exact["n"].items()) + "; sliced W2 with "
              "256 fixed projections; mode TV = total variation between assigned and true mode "
              "weights). diffusers: " + (exact["diffusers"] or "not installed, its rows absent") + "."
              + (" This part is deterministic (fixed seeds) and was taken from an earlier run's "
                 f"`{Path(exact['reused_from']).name}` rather than recomputed; its wall times are "
                 "that run's." if exact.get("reused_from") else ""),
              "", "Noise floors (two exact sample sets of the same size): " +
              "; ".join(f"{m}: SW2 {f['sw2_mean']:.3f} ± {f['sw2_sd']:.3f}, mode TV "
                        f"{f['mode_tv_mean']:.3f}" for m, f in exact["floors"].items()), ""]
    for mname in ("ring2d", "aniso16d"):
        for sname in ("linear", "cosine"):
            rows = [r for r in exact["results"] if r["mixture"] == mname and r["schedule"] == sname]
            nfes = exact["nfes"]
            lines += [f"**{mname}, {sname} schedule** — SW2 (mode TV) at each requested NFE; "
                      "last column: wall time at the largest NFE", "",
                      "| sampler | " + " | ".join(f"NFE {n}" for n in nfes) + " | time (s) |",
                      "|---" * (len(nfes) + 2) + "|"]
            names = list(dict.fromkeys((r["who"], r["sampler"]) for r in rows))
            for who, name in names:
                rs = [r for r in rows if r["who"] == who and r["sampler"] == name]
                cells = [f"{_fmt(r['sw2'], r['nan'])} ({_fmt(r['mode_tv'], r['nan'])})" for r in rs]
                lines.append(f"| {who}: {name} | " + " | ".join(cells) + f" | {rs[-1]['wall_s']:.2f} |")
            lines.append("")
    # Best of ours vs best of theirs on the 16-D mixture.
    lines += ["**Best sampler per NFE on the 16-D mixture** (lowest SW2 among those run)", "",
              "| schedule | NFE | best of ours | best of diffusers | ours - theirs, in floor sd |",
              "|---|---|---|---|---|"]
    sd = exact["floors"]["aniso16d"]["sw2_sd"]
    for sname in ("linear", "cosine"):
        for i, nfe in enumerate(exact["nfes"]):
            best = {}
            for who in ("ours", "diffusers"):
                rs = [r for r in exact["results"] if r["mixture"] == "aniso16d" and
                      r["schedule"] == sname and r["who"] == who and r["sw2"] is not None]
                by_name = {}
                for r in rs:
                    by_name.setdefault(r["sampler"], []).append(r)
                cands = [v[i] for v in by_name.values() if len(v) > i]
                b = min(cands, key=lambda r: r["sw2"]) if cands else None
                best[who] = b
            cell = {k: f"{b['sampler']} {b['sw2']:.3f}" if b else "—" for k, b in best.items()}
            gap = (f"{(best['ours']['sw2'] - best['diffusers']['sw2']) / sd:+.2f}"
                   if best["ours"] and best["diffusers"] else "—")
            lines.append(f"| {sname} | {nfe} | {cell['ours']} | {cell['diffusers']} | {gap} |")
    lines += ["", "Reading: a gap below +1 floor sd is a tie at this sample size (the two "
              "sides share x_T, so the deterministic samplers agree to many digits where they "
              "are the same method: our DDIM and diffusers' DDIM/Euler rows coincide). Heun with "
              "either side's spacing needs ~20+ evaluations and diverges at 5 on the cosine "
              "schedule (its first interval starts at sigma/alpha ~ 2e4); diffusers' Heun on the "
              "16-D mixture levels off above the floor under this driver (not investigated). "
              "DPM-Solver++ is best with log-SNR spacing on the cosine schedule and with trailing "
              "spacing on the linear one."]
    lines += ["", "**Stress cases** (16-D mixture): finite output or not. Ours keep float64 "
              "log-alpha-bar tables and strictly decreasing integer grids.", "",
              "| case | sampler | SW2 | NaN or error |", "|---|---|---|---|"]
    for r in exact["stress"]:
        note = f" ({r['error']})" if r.get("error") else ""
        lines.append(f"| {r['case']} | {r['who']} | {_fmt(r['sw2'], r['nan'])} | "
                     f"{'yes' if r['nan'] else 'no'}{note} |")
    lines += ["", "`diffusion_exact_nfe.png`: four log-log panels (ring / 16-D × linear / cosine), "
              "sliced W2 against NFE for every sampler (ours solid, diffusers dashed), with the "
              "noise-floor band in gray. Where a curve flattens onto the band the sampler is exact "
              "to the metric's resolution.", ""]
    if digits:
        n = digits["sample_seeds"]
        lines += [f"**Digits** ({digits['steps']} training steps each on CPU, one training run per "
                  "model; the Fréchet floor test-vs-train is "
                  f"{digits['floor_fd']:.2f}, computed with all 1438 train images while each model "
                  "row uses 500 samples against the gray [0, 1] test split, so values near or below "
                  f"the floor are ties). FD: the median [min, max] over {n} sampling seeds of the "
                  "same trained model, so the spread covers sampling and the metric's noise, not "
                  "training (one training run of both models costs minutes of a shared core; five "
                  "were more than this section's budget). Rows marked n = 1 (DDIM at 200 steps, "
                  "DDPM at 200 and 1000) were sampled once, for time. Sampling time: the median "
                  "over the seeds.", "",
                  "| model | final test bpd | training wall time (s) | sampler | NFE | FD | sampling time (s) |",
                  "|---|---|---|---|---|---|---|"]
        for name, m in digits["models"].items():
            bpd = [(r["bpd"], r.get("bpd_se")) for r in m["records"] if r.get("bpd") is not None]
            # The held-out bpd is a one-sample ELBO per image: its standard error is shown
            # beside it (runs recorded before it was kept show "(s.e. not recorded)").
            shown = ("nan" if not bpd else f"{bpd[-1][0]:.3f} ± {bpd[-1][1]:.3f}" if bpd[-1][1] is not None
                     else f"{bpd[-1][0]:.3f} (s.e. not recorded)")
            for r in m["summary"]:
                lines.append(f"| {name} | {shown} | "
                             f"{m['train_wall_s']:.0f} | {r['sampler']} | {r['nfe']} | "
                             f"{_fd_cell(r['fd'])} | {r['wall_s']:.2f} |")
        lines += ["", _digits_reading(digits)]
        vae = ROOT / "benchmarks" / "vae.json"
        if vae.exists():
            info = json.loads(vae.read_text())
            head = info.get("headline")
            lines += ["", f"VAE section rows on the same Fréchet metric (its own protocol: "
                      f"{info.get('fd_samples')} samples against the *binarized* test split, floor "
                      f"{info.get('fd_floor', float('nan')):.2f}; Bernoulli likelihood, so no bits/dim "
                      "comparable with the 17-level bound above"
                      + (f"; {head['what']}" if head else "") + "):", "",
                      "| model | final FD | final test ELBO (nats/image) |", "|---|---|---|"]
            for name, run in info.get("runs", {}).items():
                if head and name in head["models"]:
                    h = head["models"][name]
                    lines.append(f"| {name} | {fmt_spread(h['fd'], 2)} | {fmt_spread(h['elbo'], 2)} |")
                    continue
                recs = [r for r in run.get("records", []) if r.get("fd") is not None]
                if recs:
                    lines.append(f"| {name} | {recs[-1]['fd']:.2f} (one run) | "
                                 f"{recs[-1].get('elbo', float('nan')):.2f} |")
        lines += ["", "`diffusion_digits.png`: left, held-out bits/dim (discretised decoder over "
                  "the 17 levels) against wall time; middle, training loss against wall time; "
                  "right, the digits Fréchet distance against sampling NFE for each sampler "
                  "(median over sampling seeds, bars min to max), with the test-vs-train floor "
                  "dotted.", ""]
    return "\n".join(lines)


def _fd_cell(s: dict) -> str:
    """``median [min, max] (n = k)``, or the single value of a seed-0-only row."""
    return f"{s['median']:.2f} (n = 1)" if s["n"] == 1 else fmt_spread(s, 2)


def _digits_reading(digits: dict) -> str:
    """One sentence per model: its best row by median FD, and how wide the sampling seeds spread."""
    parts = []
    for name, m in digits["models"].items():
        rows = [r for r in m["summary"] if r["fd"]["n"] > 1]
        if not rows:
            continue
        best = min(rows, key=lambda r: r["fd"]["median"])
        widest = max(rows, key=lambda r: r["fd"]["max"] - r["fd"]["min"])
        parts.append(f"{name}: lowest median FD {best['fd']['median']:.2f} "
                     f"[{best['fd']['min']:.2f}, {best['fd']['max']:.2f}] with {best['sampler']} at "
                     f"NFE {best['nfe']}; widest spread over sampling seeds {widest['fd']['min']:.2f} to "
                     f"{widest['fd']['max']:.2f} ({widest['sampler']}, NFE {widest['nfe']})")
    floor = digits["floor_fd"]
    return ("Reading, over the rows with several seeds: " + "; ".join(parts)
            + f". Rows whose range straddles another's are not told apart at this size; the "
            f"floor ({floor:.2f}) is the distance of real train images, so a median near it is "
            "as good as the metric can tell.")


def crosscheck() -> str:
    """Run the diffusers differential test (when diffusers is importable); one summary line."""
    import subprocess
    import sys

    try:
        import diffusers
    except ImportError:
        return "Cross-check against diffusers: not run (diffusers not installed)."
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                           str(ROOT / "tests" / "test_diffusion_compare.py")],
                          capture_output=True, text=True, cwd=ROOT)
    last = (proc.stdout.strip().splitlines() or ["no output"])[-1]
    return (f"Cross-check against diffusers {diffusers.__version__} "
            f"(`tests/test_diffusion_compare.py`: schedule tables, one DDPM and one DDIM step "
            f"for the same model output, to 1e-6): {last}.")


def run(out_dir: Path, quick: bool = False) -> str:
    """Run both parts, write ``diffusion.json`` and the PNGs, return the Markdown section."""
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    reuse = os.environ.get("DCOURSE_DIFFUSION_EXACT_FROM")
    if reuse:
        path = Path(reuse)
        if not path.is_file():
            raise FileNotFoundError(f"DCOURSE_DIFFUSION_EXACT_FROM: no file {path}")
        exact = json.loads(path.read_text())["exact"]
        exact["reused_from"] = exact.get("reused_from") or str(path)
    else:
        exact = exact_study(quick)
    digits = digits_study(quick)
    check = crosscheck()
    files = _plot(exact, digits, out_dir)
    atomic_write_text(out_dir / "diffusion.json",
                      json.dumps({"exact": exact, "digits": digits}, indent=1, default=float))
    return _markdown(exact, digits, files) + "\n" + check + "\n"
