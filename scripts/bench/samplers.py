"""Samplers benchmark: every kernel on every target, efficiency beside error.

For each target (the stiff 100-d Gaussian, the logistic regression, Neal's
funnel, the banana, the 8-mode ring, two posteriordb posteriors) and each
kernel (random-walk MH, MALA, ULA, HMC, NUTS and ChEES-HMC with a diagonal
and with a dense metric — each the plain ``sample(Kernel(), ...)`` call a
user makes, with its own warm-up), 64 chains warm up and sample; we report
min bulk and tail ESS per second and per 1000 gradient evaluations, of the
sampling phase and of the whole run (warm-up counted), the error of the
moments against ground truth, max R-hat, divergences and the sampler's
overhead over the bare batched gradient. On the four targets compared with
other libraries, HMC is also run hand-tuned (the adapted step and metric
with a grid of trajectory lengths), and NumPyro's NUTS (both metrics) and
BlackJAX's ChEES-HMC run in the same process when installed.

Further parts, each with its own JSON: the other libraries (``compare``),
replica exchange on the 8-mode ring (``_samplers_ring.py``), chains across
two processes (``_samplers_distributed.py``) and compiled kernel steps
(``_samplers_compile.py``). ``DCOURSE_SAMPLERS_PARTS`` (comma-separated
``main,compare,ring,distributed,compile``; all by default, in that order)
picks the parts to run, so that ``main`` and ``compare`` can run side by side
in two processes under the same load; the Markdown is built from every
part's JSON found in ``out_dir``.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from pathlib import Path

import torch
from tqdm.auto import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _samplers_compare as compare  # noqa: E402
import _samplers_compile as compile_study  # noqa: E402
import _samplers_distributed as distributed_study  # noqa: E402
import _samplers_lib as lib  # noqa: E402
import _samplers_report as report  # noqa: E402
import _samplers_ring as ring_study  # noqa: E402

from diffusion_course.samplers import MALA, NUTS, ULA, Adaptation, ChEESHMC, RandomWalkMH  # noqa: E402
from diffusion_course.samplers import targets as T  # noqa: E402
from diffusion_course.samplers.diagnostics import ess, rhat  # noqa: E402
from diffusion_course.samplers.posteriordb import load_posterior  # noqa: E402

KERNELS = ["RandomWalkMH", "MALA", "ULA", "HMC diag", "HMC dense", "NUTS diag", "NUTS dense",
           "ChEES diag", "ChEES dense"]
REFERENCE_FILE = "samplers_logreg_reference.json"
STIFF, LOGREG = "stiff Gaussian (100-d, cond 1e6)", "logistic regression (1000 x 25)"
SCHOOLS, KIDIQ = "eight schools (noncentered)", "kidiq (kidscore ~ mom_iq)"
# The like-for-like comparison: per target, the metrics compared (NumPyro NUTS with each; ours
# with the same), and whether BlackJAX's ChEES (diagonal) runs. The stiff Gaussian needs a dense
# metric: a diagonal one saturates every tree (see the main table).
COMPARE = {LOGREG: (("diag", "dense"), True), STIFF: (("dense",), False),
           SCHOOLS: (("diag", "dense"), True), KIDIQ: (("diag", "dense"), True)}
# max_leapfrog caps HMC's and ChEES's trajectories (NUTS's maximum tree depth plays that part there).
# The full run: the four targets compared with other libraries, 200 + 200 iterations (Stan's
# defaults are 1000 + 1000). On the shared 2-core machine, at load averages of 10-20, NumPyro's
# vectorized trees took about a second per iteration on the logistic regression; the other
# three targets (funnel, banana, ring) and longer runs are left to FULL_ALL, for a quiet machine.
FULL = dict(chains=64, warmup=200, samples=200, reference_samples=4000, max_leapfrog=100,
            max_tree_depth=10,
            bare_repeats=(50, 5), overhead_block_s=0.08,
            # hand-tuned HMC: the adapted L times these factors (and L itself), sampling phase only
            tuned_factors=(0.25, 0.5, 2.0, 4.0),
            # other libraries run the same warm-up and draws as ours
            compare=COMPARE,
            targets=[STIFF, LOGREG, SCHOOLS, KIDIQ],
            # Every tree saturates there with a diagonal metric (2^10 - 1 gradients per iteration),
            # and HMC / ChEES run into max_leapfrog: the diagonal metric's failure on the stiff
            # Gaussian is shown by HMC diag in FULL_ALL and the committed earlier runs.
            skip={STIFF: ["NUTS diag", "ChEES diag"]},
            ring=dict(chains=64, warmup=200, samples=300, seeds=5),
            distributed=dict(chains=4096, repeats=3,
                             cases=["HMC L=5, logistic regression", "HMC L=5, eight schools"]))
# DCOURSE_SAMPLERS_ALL=1: every target, Stan's 1000 + 1000
FULL_ALL = dict(FULL, warmup=1000, samples=1000, targets=None, skip={STIFF: ["NUTS diag"]})
QUICK = dict(chains=64, warmup=60, samples=40, reference_samples=100, max_leapfrog=20,
             max_tree_depth=5,
             bare_repeats=(10, 3), overhead_block_s=0.01, tuned_factors=(0.5, 2.0),
             compare={LOGREG: (("diag",), True)}, skip={}, targets=None,
             ring=dict(chains=64, warmup=100, samples=100, seeds=2),
             distributed=dict(chains=512, repeats=1, cases=["HMC L=5, eight schools"]))
PARTS = ("main", "compare", "ring", "distributed", "compile")

# ---------------------------------------------------------------------------
# Targets and their ground truth


class _Identity:
    @staticmethod
    def constrain(x):
        return x


def _exact(target, how: str = "exact (closed form)"):
    return {"target": target, "mean": target.mean, "cov": target.cov, "how": how,
            "ref_draws": math.inf, "space": _Identity}


def _posteriordb(name: str):
    post = load_posterior(name)
    ref = torch.as_tensor(post.reference_array()).reshape(-1, len(post.param_names))
    return {"target": post, "mean": ref.mean(0), "cov": torch.cov(ref.T), "space": post,
            "how": f"posteriordb reference draws ({ref.shape[0]} Stan NUTS draws)",
            "ref_draws": ref.shape[0]}


def _logreg_reference(target, out_dir: Path, cfg: dict, quick: bool) -> dict:
    """Reference moments of the logistic regression from a long dense-HMC run, cached in out_dir."""
    for folder in (out_dir, Path(__file__).resolve().parents[2] / "benchmarks"):
        path = folder / REFERENCE_FILE
        if path.exists():
            ref = json.loads(path.read_text())
            if quick or not ref.get("quick"):
                return ref
    g = torch.Generator().manual_seed(12345)
    x0 = torch.randn(cfg["chains"], target.dim, generator=g, dtype=torch.float64)
    run = lib.run_hmc(target, x0, cfg["reference_samples"], cfg["warmup"], "dense", seed=12345,
                      max_steps=cfg["max_leapfrog"])
    draws = run.result.samples
    flat = draws.reshape(-1, target.dim)
    ref = {"mean": flat.mean(0).tolist(), "cov": torch.cov(flat.T).tolist(),
           "ess_bulk_min": float(ess(draws, "bulk").min()), "rhat_max": float(rhat(draws).max()),
           "draws": int(flat.shape[0]), "chains": cfg["chains"], "seed": 12345, "quick": quick,
           "how": f"dense-metric HMC, {cfg['chains']} chains x {cfg['reference_samples']} draws "
                  f"after {cfg['warmup']} warm-up iterations, {run.note}"}
    lib.write_json(out_dir / REFERENCE_FILE, ref)
    return ref


def build_targets(out_dir: Path, cfg: dict, quick: bool) -> dict:
    """Name -> dict(target, mean, cov, how, ref_draws, space) for every benchmark target."""
    logreg = T.BayesianLogisticRegression.synthetic(1000, 25, seed=0)
    ref = _logreg_reference(logreg, out_dir, cfg, quick)
    return {
        "stiff Gaussian (100-d, cond 1e6)": _exact(T.IllConditionedGaussian(100, 1e6, seed=0)),
        "logistic regression (1000 x 25)": {
            "target": logreg, "mean": torch.tensor(ref["mean"], dtype=torch.float64),
            "cov": torch.tensor(ref["cov"], dtype=torch.float64), "space": _Identity,
            "how": ref["how"] + f" (min bulk ESS {ref['ess_bulk_min']:.0f}, "
                                f"max R-hat {ref['rhat_max']:.4f})",
            "ref_draws": ref["ess_bulk_min"]},
        "Neal's funnel (10-d)": _exact(T.NealsFunnel(10)),
        "banana (Rosenbrock)": _exact(T.Rosenbrock()),
        "8-mode ring": _exact(T.GaussianMixture.ring()),
        "eight schools (noncentered)": _posteriordb("eight_schools-eight_schools_noncentered"),
        "kidiq (kidscore ~ mom_iq)": _posteriordb("kidiq-kidscore_momiq"),
    }


# ---------------------------------------------------------------------------
# One kernel on one target


def _run_one(name: str, spec: dict, x0, cfg: dict, seed: int, mala_step: float | None):
    target = spec["target"]
    if name == "RandomWalkMH":
        return lib.run_kernel(RandomWalkMH(0.1), target, x0, cfg["samples"], cfg["warmup"], "auto", seed)
    if name == "MALA":
        return lib.run_kernel(MALA(0.01), target, x0, cfg["samples"], cfg["warmup"], "auto", seed)
    if name == "ULA":
        # ULA has no acceptance to tune against: it gets MALA's adapted step (stated in the report),
        # and the same number of warm-up iterations to forget x0.
        run = lib.run_kernel(ULA(mala_step), target, x0, cfg["samples"], cfg["warmup"], None, seed)
        run.note = f"h = MALA's adapted {mala_step:.3g}"
        return run
    family, mass = name.split()
    if family == "NUTS":  # the plain call: NUTS(), Stan's windowed warm-up
        run = lib.run_kernel(NUTS(max_tree_depth=cfg["max_tree_depth"]), target, x0, cfg["samples"],
                             cfg["warmup"], Adaptation(mass=mass), seed)
        run.note = f"h={lib.scalar_step(run.result.kernel.step_size):.3g}"
        return run
    if family == "ChEES":
        run = lib.run_kernel(ChEESHMC(max_leapfrog=cfg["max_leapfrog"]), target, x0, cfg["samples"],
                             cfg["warmup"], Adaptation(mass=mass), seed)
        run.note = (f"T={run.result.extra['trajectory']['trajectory_length']:.3g}, "
                    f"h={lib.scalar_step(run.result.kernel.step_size):.3g}")
        return run
    return lib.run_hmc(target, x0, cfg["samples"], cfg["warmup"], mass, seed,
                       max_steps=cfg["max_leapfrog"])


def _rates(e_bulk: float, grads: int, seconds: float) -> tuple:
    return (1000.0 * e_bulk / grads if grads > 0 else None), e_bulk / seconds


def _measure(run, spec: dict, chains: int, bare: dict, paired: dict) -> dict:
    res = run.result
    draws = res.samples
    finite = bool(torch.isfinite(draws).all())
    e_bulk = ess(draws, "bulk") if finite else torch.full((draws.shape[-1],), math.nan)
    e_min = float(torch.nan_to_num(e_bulk, nan=0.0).min())
    wall = float(res.timestamps[-1])
    evals = res.grad_evals // chains
    uses_grad = evals > 0
    if not uses_grad:  # MH: one batched log_prob per iteration
        evals = draws.shape[0]
    constrained = spec["space"].constrain(draws)
    mean_err, cov_err = lib.moment_errors(constrained, spec["mean"], spec["cov"])
    curve = lib.curves(constrained, res.timestamps + run.warmup_time, spec["mean"], spec["cov"])
    out = {
        "ess_bulk_min": e_min,
        "ess_tail_min": float(torch.nan_to_num(ess(draws, "tail"), nan=0.0).min()) if finite else 0.0,
        "ess_per_s": e_min / wall,
        "ess_per_1000_grads": 1000.0 * e_min / res.grad_evals if uses_grad else None,
        "ess_per_1000_evals": 1000.0 * e_min / (evals * chains),
        "grad_evals": int(res.grad_evals), "warmup_grad_evals": int(run.warmup_grad_evals),
        "sampling_time_s": wall, "warmup_time_s": float(run.warmup_time),
        "mean_error": mean_err, "cov_error": cov_err,
        # k = 5 standard errors: |xbar - mu| / sigma has MC error ~ 1/sqrt(ESS) per dimension
        # (plus the reference's own), so 5 of them bound the max over dims of a correct run.
        "mean_error_tolerance": 5.0 * math.sqrt(1.0 / max(e_min, 1.0) + 1.0 / spec["ref_draws"]),
        "rhat_max": float(rhat(draws).max()) if finite else math.inf,
        "divergences": int(res.divergences), "warmup_divergences": int(run.warmup_divergences),
        "accept_rate": float(res.accept_rate), "step_size": lib.scalar_step(res.kernel.step_size),
        "num_leapfrog": res.num_leapfrog, "note": run.note,
        "mean_tree_depth": float(res.extra["tree_depth"].double().mean()) if "tree_depth" in res.extra
        else None,
        "overhead_run": lib.overhead_ratio(wall, evals, bare["log_prob_and_grad" if uses_grad
                                                              else "log_prob"]),
        "overhead": paired["ratio"], "overhead_detail": paired,
        "curve": curve,
    }
    out["moments_correct"] = bool(mean_err <= out["mean_error_tolerance"])
    # The whole run, warm-up counted: what a user waits for and pays.
    if uses_grad:
        out["ess_per_1000_grads_whole"], out["ess_per_s_whole"] = _rates(
            e_min, res.grad_evals + run.warmup_grad_evals, wall + run.warmup_time)
    else:
        out["ess_per_1000_grads_whole"], out["ess_per_s_whole"] = None, e_min / (wall + run.warmup_time)
    if "num_steps" in res.extra:  # NUTS: each chain's own steps beside the batched work
        own = int(res.extra["num_steps"].sum())
        out["own_grad_evals"], out["warmup_own_grad_evals"] = own, run.warmup_own_grad_evals
        out["ess_per_1000_own_grads"] = 1000.0 * e_min / own
        out["ess_per_1000_own_grads_whole"] = 1000.0 * e_min / (own + run.warmup_own_grad_evals)
        out["max_tree_depth_share"] = float((res.extra["tree_depth"] >= res.kernel.max_tree_depth)
                                            .double().mean())
    return out


# ---------------------------------------------------------------------------
# Comparisons


def _compare(specs: dict, cfg: dict, out_dir: Path) -> dict:
    """NumPyro NUTS (each compared metric) and BlackJAX ChEES on the compared targets.

    Saved to ``samplers_compare.json`` after every run, so an interrupted comparison keeps
    what it measured.
    """
    have = compare.available()
    out = {"installed": have, "runs": {}}
    save = lambda: lib.write_json(out_dir / "samplers_compare.json", out)
    for name, (masses, with_blackjax) in cfg["compare"].items():
        spec = specs[name]
        x0 = _x0(spec["target"].dim, cfg["chains"], list(specs).index(name))
        row = out["runs"].setdefault(name, {})
        if have["numpyro"]:
            for mass in masses:
                print(f"[bench] samplers: NumPyro NUTS ({mass}) on {name}", flush=True)
                row[f"numpyro NUTS {mass}"] = compare.run_numpyro(
                    spec["target"], x0, cfg["samples"], cfg["warmup"], mass == "dense")
                save()
        if have["blackjax"] and with_blackjax:
            print(f"[bench] samplers: BlackJAX ChEES on {name}", flush=True)
            try:
                row["blackjax ChEES diag"] = compare.run_blackjax_chees(
                    spec["target"], x0, cfg["samples"], cfg["warmup"])
            except Exception as err:  # an optional peer: its failure is reported, not fatal
                row["blackjax ChEES diag"] = {"error": f"{type(err).__name__}: {err}"}
            save()
    return out


# ---------------------------------------------------------------------------
# Entry point


def _x0(dim: int, chains: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(1000 + seed)
    return torch.randn(chains, dim, generator=g, dtype=torch.float64)


def _load_average() -> float:
    return os.getloadavg()[0] if hasattr(os, "getloadavg") else math.nan


def _main_part(out_dir: Path, cfg: dict, quick: bool) -> dict:
    start, load_start = time.perf_counter(), _load_average()
    specs = build_targets(out_dir, cfg, quick)
    seeds = {name: i for i, name in enumerate(specs)}  # as in _compare: the same x0 for all
    if cfg["targets"] is not None:
        specs = {name: specs[name] for name in cfg["targets"]}
    results: dict = {}
    bar = tqdm(total=len(specs) * len(KERNELS), desc="samplers bench")
    for tname, spec in specs.items():
        t_index = seeds[tname]
        target, dim = spec["target"], spec["target"].dim
        x0 = _x0(dim, cfg["chains"], t_index)
        bare = lib.bare_times(target, x0, *cfg["bare_repeats"])
        mala_step, measured, tuned = None, {}, {}
        for kname in KERNELS:
            if kname in cfg["skip"].get(tname, ()):
                bar.update(1)
                continue
            bar.set_postfix_str(f"{tname[:18]} / {kname}")
            run = _run_one(kname, spec, x0, cfg, seed=t_index, mala_step=mala_step)
            if kname == "MALA":
                mala_step = lib.scalar_step(run.result.kernel.step_size)
            paired = lib.paired_overhead(run.result.kernel, run.result.final_state, target,
                                         min_seconds=cfg["overhead_block_s"])
            measured[kname] = _measure(run, spec, cfg["chains"], bare, paired)
            if kname == "HMC dense":
                # The one product with the dense M^-1 that each gradient brings: algorithm, not
                # bookkeeping, and as costly as a cheap target's whole gradient.
                velocity, p = run.result.kernel.metric.velocity, run.result.final_state.score
                measured[kname]["metric_product_s"] = lib.time_per_call(
                    lambda f=velocity, p=p: f(p), *cfg["bare_repeats"])
            if kname.startswith("HMC") and tname in cfg["compare"] \
                    and kname.split()[1] in cfg["compare"][tname][0]:
                tuned[kname.split()[1]] = lib.hand_tuned(run, spec, cfg, seed=100 + t_index)
            del run
            bar.update(1)
        results[tname] = {"dim": dim, "ground_truth": spec["how"], "bare_time_s": bare,
                          "kernels": measured, "hand_tuned_hmc": tuned}
    bar.close()
    payload = {"config": dict(cfg, quick=quick, torch=torch.__version__,
                              threads=torch.get_num_threads()), "targets": results}
    payload["total_time_s"] = time.perf_counter() - start
    payload["load_average"] = [load_start, _load_average()]
    lib.write_json(out_dir / "samplers.json", payload)
    return payload


def _side_part(name: str, out_dir: Path, cfg: dict, quick: bool) -> None:
    start, load_start = time.perf_counter(), _load_average()
    if name == "compare":  # run beside the main part, under the same load, in its own process
        payload = _compare(build_targets(out_dir, cfg, quick), cfg, out_dir)
    elif name == "ring":
        payload = ring_study.run(cfg["ring"])
        ring_study.plot(payload, out_dir / "samplers_ring_mode_error.png")
    elif name == "distributed":
        payload = distributed_study.run(cfg["distributed"])
    else:
        payload = compile_study.run(quick)
    payload.update(total_time_s=time.perf_counter() - start, load_average=[load_start, _load_average()],
                   quick=quick, torch=torch.__version__)
    lib.write_json(out_dir / f"samplers_{name}.json", payload)


def run(out_dir: Path, quick: bool = False) -> str:
    """Run the study's parts, write their JSON and PNGs into ``out_dir``; return Markdown."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    cfg = QUICK if quick else (FULL_ALL if os.environ.get("DCOURSE_SAMPLERS_ALL") else FULL)
    parts = [p.strip() for p in os.environ.get("DCOURSE_SAMPLERS_PARTS", ",".join(PARTS)).split(",")
             if p.strip()]
    unknown = set(parts) - set(PARTS)
    if unknown:
        raise ValueError(f"DCOURSE_SAMPLERS_PARTS: unknown parts {sorted(unknown)}; known {PARTS}")
    threads = torch.get_num_threads()
    # One thread unless told otherwise: on a shared 2-core machine timings are steadier, and
    # every library in the comparison gets the same.
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
    try:
        if "main" in parts:
            _main_part(out_dir, cfg, quick)
        for name in PARTS[1:]:
            if name in parts:
                print(f"[bench] samplers: part {name}", flush=True)
                _side_part(name, out_dir, cfg, quick)
    finally:
        torch.set_num_threads(threads)
    return rebuild(out_dir)


def rebuild(out_dir: Path) -> str:
    """Redraw the figures and the Markdown from the parts' JSON in ``out_dir`` without sampling."""
    out_dir = Path(out_dir)
    payload = json.loads((out_dir / "samplers.json").read_text())
    payload["sides"] = {name: json.loads((out_dir / f"samplers_{name}.json").read_text())
                        for name in PARTS[1:] if (out_dir / f"samplers_{name}.json").exists()}
    payload["compare"] = payload["sides"].get("compare", {"runs": {}})
    payload["goals"] = report.goals(payload)
    figures = report.plot_errors(payload["targets"], out_dir)
    if "ring" in payload["sides"]:
        ring_study.plot(payload["sides"]["ring"], out_dir / "samplers_ring_mode_error.png")
    return report.markdown(payload, figures)


__all__ = ["run", "rebuild", "build_targets", "KERNELS", "FULL", "QUICK", "PARTS"]
