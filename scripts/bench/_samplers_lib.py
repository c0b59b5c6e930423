"""Helpers of the samplers benchmark: timers, the HMC trajectory rule, error curves.

Kept apart from ``samplers.py`` (which only lays out the study and writes its
report) so that each helper with logic can be tested on its own
(``tests/test_bench_samplers.py``). Nothing here samples by itself except
``run_kernel``, which is a thin wrapper over ``diffusion_course.samplers.sample``.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from diffusion_course.atomic import atomic_write_text
from diffusion_course.metrics import cov_error, error_curve, mean_error
from diffusion_course.samplers import HMC, Adaptation, sample, trajectory
from diffusion_course.samplers.diagnostics import ess, rhat
from diffusion_course.samplers.targets import log_prob_and_score

# ---------------------------------------------------------------------------
# Output


def _plain(value):
    """JSON-safe copy: tensors and arrays to lists, non-finite floats to strings."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, (torch.Tensor, np.ndarray)):
        return _plain(value.tolist())
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return value


def write_json(path: Path, payload) -> None:
    """Write ``payload`` as JSON atomically (temporary file, then ``os.replace``)."""
    atomic_write_text(path, json.dumps(_plain(payload), indent=1))


# ---------------------------------------------------------------------------
# Timing


def time_per_call(fn, repeats: int = 50, blocks: int = 5, warmup: int = 3,
                  clock=time.perf_counter) -> float:
    """Median over ``blocks`` of the mean wall time of ``repeats`` calls of ``fn()``, in seconds.

    The median of block means resists the bursts of a shared machine better
    than one long mean, without favouring the lucky minimum. ``clock`` is
    injectable so that the arithmetic can be tested exactly.
    """
    if repeats < 1 or blocks < 1:
        raise ValueError(f"repeats and blocks must be >= 1; got {repeats}, {blocks}")
    for _ in range(warmup):
        fn()
    means = []
    for _ in range(blocks):
        start = clock()
        for _ in range(repeats):
            fn()
        means.append((clock() - start) / repeats)
    return float(np.median(means))


def bare_times(target, x: torch.Tensor, repeats: int = 50, blocks: int = 5) -> dict:
    """Bare batched costs on ``x: (chains, dim)``: ``log_prob``, ``log_prob`` + gradient, gradient alone.

    The gradient is timed through ``targets.log_prob_and_score``, the very call
    the kernels make, so the ratio to the sampler's time per evaluation is the
    sampler's own bookkeeping. Returns seconds per call.
    """
    with torch.no_grad():
        lp = time_per_call(lambda: target.log_prob(x), repeats, blocks)
    grad = time_per_call(lambda: log_prob_and_score(target, x), repeats, blocks)
    score = time_per_call(lambda: log_prob_and_score(target, x, need_log_prob=False), repeats, blocks)
    return {"log_prob": lp, "log_prob_and_grad": grad, "grad": score}


def overhead_ratio(wall_time: float, batched_evals: int, bare_time: float) -> float:
    """``(wall_time / batched_evals) / bare_time``: 1 means no cost beyond the target."""
    if batched_evals <= 0 or bare_time <= 0:
        return math.nan
    return wall_time / batched_evals / bare_time


def _block(fn, min_seconds: float, clock) -> tuple[int, float]:
    """Call ``fn`` until ``min_seconds`` have passed; return ``(calls, seconds)``."""
    calls, start = 0, clock()
    while True:
        fn()
        calls += 1
        elapsed = clock() - start
        if elapsed >= min_seconds:
            return calls, elapsed


def paired_overhead(kernel, state, target, blocks: int = 7, min_seconds: float = 0.03,
                    clock=time.perf_counter) -> dict:
    """Sampler time per target evaluation over the bare evaluation, timed in alternating blocks.

    Each block times ``kernel.step`` (continuing the chains from ``state``),
    then the bare batched call the kernel makes per evaluation
    (``log_prob_and_score``, or ``log_prob`` for a gradient-free kernel) on
    the same positions, then (gradient kernels) the score alone; the ratios of
    the per-evaluation times are taken per block and their medians reported.
    Pairing neighbouring blocks cancels most of the slow drifts in load of a
    shared machine.

    Returns ``{"ratio", "ratio_score", "step_time_per_eval_s", "bare_time_s",
    "score_time_s"}`` (``ratio`` is against log p + gradient, the issue's
    yardstick; ``ratio_score`` against the score alone, the stricter one, equal
    to ``ratio`` for gradient-free kernels); ``clock`` is injectable for exact tests.
    """
    box = {"state": state}
    evals = []
    generator = torch.Generator(device=state.x.device).manual_seed(0)

    def step():
        box["state"], info = kernel.step(box["state"], target, generator)
        evals.append(max(info.grad_evals, 1))

    x = state.x
    uses_grad = state.score is not None
    bare = (lambda: log_prob_and_score(target, x)) if uses_grad else (lambda: target.log_prob(x))
    score = (lambda: log_prob_and_score(target, x, need_log_prob=False)) if uses_grad else bare
    step()
    bare()
    score()
    ratios, ratios_score, per_step, per_bare, per_score = [], [], [], [], []
    with torch.no_grad():
        for _ in range(blocks):
            evals.clear()
            _, t = _block(step, min_seconds, clock)
            ts = t / sum(evals)
            nb, tb = _block(bare, min_seconds, clock)
            ns, tsc = _block(score, min_seconds, clock) if uses_grad else (nb, tb)
            ratios.append(ts / (tb / nb))
            ratios_score.append(ts / (tsc / ns))
            per_step.append(ts)
            per_bare.append(tb / nb)
            per_score.append(tsc / ns)
    return {"ratio": float(np.median(ratios)), "ratio_score": float(np.median(ratios_score)),
            "step_time_per_eval_s": float(np.median(per_step)),
            "bare_time_s": float(np.median(per_bare)), "score_time_s": float(np.median(per_score))}


# ---------------------------------------------------------------------------
# HMC trajectory length, chosen from warm-up information only


def scalar_step(step_size) -> float:
    """One number for a step size that may be a float or a tensor (per chain or per dim): its median."""
    return trajectory.scalar_step(step_size)


def metric_scale(draws: torch.Tensor, inverse_mass) -> float:
    """Largest variance of the target in the units of the metric (``trajectory.whitened_scale``).

    ``draws: (n, dim)``; ``inverse_mass``: ``None``, ``(dim,)`` or ``(dim, dim)``;
    1 when the metric matches a Gaussian target exactly.
    """
    return trajectory.whitened_scale(draws, inverse_mass)


def choose_num_leapfrog(step_size: float, scale: float, max_steps: int = 100) -> int:
    """Leapfrog steps for a quarter period of the widest direction (``trajectory.quarter_period_steps``).

    T = (pi / 2) sqrt(scale); steps = ceil(T / h), clipped to ``[1, max_steps]``.
    The library's ``HMC()`` applies this rule itself at the end of warm-up.
    """
    return trajectory.quarter_period_steps(step_size, scale, max_steps)


# ---------------------------------------------------------------------------
# Error against time


def moment_errors(draws, mean, cov) -> tuple[float, float]:
    """``(metrics.mean_error, metrics.cov_error)`` of pooled ``draws: (..., dim)``; inf if non-finite.

    mean error: max over dims of |xbar_d - mu_d| / sigma_d; cov error:
    ||S - Sigma||_F / ||Sigma||_F. A chain that left the finite numbers has
    failed, which ``inf`` says without raising.
    """
    x = torch.as_tensor(draws).detach().to(torch.float64)
    if not torch.isfinite(x).all():
        return math.inf, math.inf
    mean, cov = torch.as_tensor(mean, dtype=torch.float64), torch.as_tensor(cov, dtype=torch.float64)
    return mean_error(x, mean, cov), cov_error(x, cov)


def curves(draws, timestamps, mean, cov, num_points: int = 16) -> dict:
    """Mean and covariance error of growing prefixes against wall time (``metrics.error_curve``).

    ``draws: (num_samples, chains, dim)``; returns lists ``draws``, ``time``,
    ``mean_error``, ``cov_error`` (prefix length per chain, seconds).
    """
    m = error_curve(draws, timestamps, lambda d: moment_errors(d, mean, cov)[0], num_points)
    c = error_curve(draws, timestamps, lambda d: moment_errors(d, mean, cov)[1], num_points)
    return {"draws": m.num_samples.tolist(), "time": m.time.tolist(),
            "mean_error": m.error.tolist(), "cov_error": c.error.tolist()}


# ---------------------------------------------------------------------------
# Running a kernel


@dataclass
class Run:
    """One kernel on one target: the sampling result plus what was chosen for it.

    ``warmup_own_grad_evals``: NUTS only, the chains' own leapfrog steps in
    warm-up (``warmup_grad_evals`` counts the batched work, masked chains included).
    """

    result: object
    kernel: object
    warmup_time: float
    warmup_grad_evals: int
    warmup_divergences: int
    note: str = ""
    warmup_own_grad_evals: int | None = None


def run_kernel(kernel, target, x0, num_samples: int, warmup: int, adapt, seed: int) -> Run:
    """``sample`` with warm-up, returning a ``Run``; counts NUTS's own warm-up steps on the way."""
    own = [None]

    def count(record):  # the loop's callback: NUTS reports each chain's own steps per iteration
        extra = record["info"].extra
        if record["phase"] == "warmup" and extra and "num_steps" in extra:
            own[0] = (own[0] or 0) + int(extra["num_steps"].sum())

    res = sample(kernel, target, x0, num_samples, warmup=warmup, adapt=adapt, seed=seed,
                 callback=count)
    return Run(res, res.kernel, res.warmup_time, res.warmup_grad_evals, res.warmup_divergences,
               warmup_own_grad_evals=own[0])


def run_fixed_length(run: Run, target, num_samples: int, num_leapfrog: int, seed: int):
    """The sampling phase alone of ``run``'s adapted HMC with ``num_leapfrog`` steps instead.

    Step size, metric and jitter as adapted by ``run``'s warm-up; starts where
    its chains ended; no warm-up (hand tuning with the warm-up paid already).
    """
    kernel = run.result.kernel.with_num_leapfrog(num_leapfrog)
    return sample(kernel, target, run.result.final_state.x, num_samples, warmup=0, adapt=None,
                  seed=seed, diagnose_run=False)


def hand_tuned(run: Run, spec: dict, cfg: dict, seed: int) -> dict:
    """Hand-tuned HMC: ``run``'s adapted kernel with L times ``cfg["tuned_factors"]`` (and L).

    Sampling phase only (``run_fixed_length``); ``spec``: the benchmark's target record
    (target, mean, cov, space). Returns every length's rates and the best by ESS per gradient.
    """
    base = run.result.num_leapfrog
    lengths = sorted({base} | {min(max(round(base * f), 1), cfg["max_leapfrog"])
                               for f in cfg["tuned_factors"]})
    rows = []
    for steps in lengths:
        res = run.result if steps == base else run_fixed_length(run, spec["target"],
                                                                    cfg["samples"], steps, seed)
        draws = res.samples
        finite = bool(torch.isfinite(draws).all())
        e = float(torch.nan_to_num(ess(draws, "bulk"), nan=0.0).min()) if finite else 0.0
        per_grad, per_s = (1000.0 * e / res.grad_evals, e / float(res.timestamps[-1]))
        rows.append({"num_leapfrog": steps, "ess_bulk_min": e,
                     "ess_tail_min": float(torch.nan_to_num(ess(draws, "tail"), nan=0.0).min())
                     if finite else 0.0,
                     "ess_per_1000_grads": per_grad, "ess_per_s": per_s,
                     "rhat_max": float(rhat(draws).max()) if finite else math.inf,
                     "mean_error": moment_errors(spec["space"].constrain(draws), spec["mean"],
                                                     spec["cov"])[0]})
    best = max(rows, key=lambda r: r["ess_per_1000_grads"] or 0.0)
    return {"rows": rows, "best": best, "adapted_num_leapfrog": base}


def run_hmc(target, x0, num_samples: int, warmup: int, mass: str, seed: int,
            max_steps: int = 100) -> Run:
    """The plain ``sample(HMC(), ...)`` call a user makes, with ``mass`` adapted.

    ``HMC()``'s defaults (jitter 0.5, the quarter-period number of steps set at
    the end of warm-up from the last warm-up draws) choose the trajectory;
    ``max_steps`` caps it (NUTS's maximum tree depth plays that part there).
    """
    res = sample(HMC(max_leapfrog=max_steps), target, x0, num_samples, warmup=warmup,
                 adapt=Adaptation(mass=mass), seed=seed)
    rec = res.extra.get("trajectory", {})
    note = (f"L={res.num_leapfrog} (whitened scale {rec.get('whitened_scale', math.nan):.3g}, "
            f"h={scalar_step(res.kernel.step_size):.3g})")
    return Run(res, res.kernel, res.warmup_time, res.warmup_grad_evals, res.warmup_divergences, note)


__all__ = ["write_json", "time_per_call", "bare_times", "overhead_ratio", "paired_overhead", "scalar_step", "metric_scale", "choose_num_leapfrog",
           "moment_errors", "curves", "Run", "run_kernel", "run_fixed_length", "hand_tuned", "run_hmc"]
