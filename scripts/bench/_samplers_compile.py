"""Compiled kernel steps (``compile=True``): per-step cost against the bare gradient, and compile time.

On the targets whose batched gradient (64 chains) costs 20–100 µs, MALA, ULA
and random-walk MH run eagerly and compiled. Per step: the paired timing of
``_samplers_lib.paired_overhead`` (kernel step and bare call in alternating
blocks on the same chains), the bare call being the eager batched
``log_prob_and_score`` (``log_prob`` for MH). Compile time: the first
compiled step's wall time minus an eager step's, with inductor's on-disk
caches off and TorchDynamo reset before each target, so it is what a first
run pays. Then a whole ``sample`` run (warm-up and draws) both ways, the
compiled one's time counted with its compile time added: whether
``compile=True`` pays for a run of that length. Break-even: compile time over the time saved per step.
"""

from __future__ import annotations

import math
import time

import torch

import _samplers_lib as lib

from diffusion_course.samplers import MALA, ULA, RandomWalkMH, sample
from diffusion_course.samplers import targets as T
from diffusion_course.samplers.compiled import compile_supported
from diffusion_course.samplers.posteriordb import load_posterior

KERNELS = {"MALA": lambda c: MALA(0.01, compile=c), "ULA": lambda c: ULA(0.005, compile=c),
           "RandomWalkMH": lambda c: RandomWalkMH(0.1, compile=c)}


def _targets():
    # the two ends of the 20-100 us range (32 and 104 us on an idle machine)
    return {"banana (Rosenbrock)": T.Rosenbrock(),
            "eight schools (noncentered)": load_posterior("eight_schools-eight_schools_noncentered")}


def _fresh():
    import torch._dynamo
    import torch._inductor.config as inductor

    inductor.fx_graph_cache = False
    if hasattr(inductor, "autotune_local_cache"):
        inductor.autotune_local_cache = False
    torch._dynamo.reset()


def run(quick: bool = False) -> dict:
    """Returns the JSON-ready record; ``available: False`` (with the reason) without torch.compile."""
    if not compile_supported():
        return {"available": False, "reason": "torch.compile is not supported by this Python / torch"}
    chains, warmup, samples = 64, (50 if quick else 500), (50 if quick else 500)
    block = 0.01 if quick else 0.05
    targets = _targets()
    if quick:
        targets = dict(list(targets.items())[:1])
    out = {"available": True, "chains": chains, "warmup": warmup, "samples": samples, "targets": {}}
    for tname, target in targets.items():
        g = torch.Generator().manual_seed(7)
        x = 0.5 * torch.randn(chains, target.dim, generator=g, dtype=torch.float64)
        bare = lib.bare_times(target, x, 20, 5)
        _fresh()
        row = {"bare_s": bare["log_prob_and_grad"], "bare_log_prob_s": bare["log_prob"], "kernels": {}}
        for kname, make in KERNELS.items():
            eager, fast = make(False), make(True)
            state = eager.init(x, target)
            gen = torch.Generator().manual_seed(1)
            start = time.perf_counter()
            eager.step(state, target, gen)
            eager_first = time.perf_counter() - start
            start = time.perf_counter()
            fast.step(state, target, gen)  # compiles
            compile_s = time.perf_counter() - start - eager_first
            e = lib.paired_overhead(eager, state, target, min_seconds=block)
            c = lib.paired_overhead(fast, state, target, min_seconds=block)
            saved = e["step_time_per_eval_s"] - c["step_time_per_eval_s"]
            runs = {}
            for label, kernel in (("eager", eager), ("compiled", fast)):
                # compiled already: its run time plus compile_s is what a first run pays
                start = time.perf_counter()
                sample(kernel, target, x, samples, warmup=warmup, seed=2, diagnose_run=False)
                runs[label] = time.perf_counter() - start
            row["kernels"][kname] = {
                "eager_ratio": e["ratio"], "compiled_ratio": c["ratio"],
                "eager_ratio_score": e["ratio_score"], "compiled_ratio_score": c["ratio_score"],
                "eager_step_s": e["step_time_per_eval_s"], "compiled_step_s": c["step_time_per_eval_s"],
                "compile_s": compile_s,
                "break_even_steps": compile_s / saved if saved > 0 else math.inf,
                "run_eager_s": runs["eager"], "run_compiled_s": runs["compiled"] + compile_s}
            print(f"[bench] compile: {tname} / {kname}: {row['kernels'][kname]}", flush=True)
        out["targets"][tname] = row
    out["description"] = (
        f"{chains} chains, float64, one thread. 'eager / bare' and 'compiled / bare': wall time per "
        "step over the bare eager batched log p + gradient (log p for random-walk MH), paired "
        "timing (median of alternating blocks on the same chains). The compiled step draws its "
        "noise eagerly (the same numbers as an eager step) and fuses the rest, target included. "
        "'compile s': the first compiled step's extra wall time, caches off (a first run's cost). "
        f"'steps to repay': compile time over the time saved per step. A whole run of {warmup} + "
        f"{samples} iterations is also timed both ways, the compiled one with its compile time "
        "added (JSON: run_eager_s, run_compiled_s).")
    out["conclusion"] = _conclusion(out)
    return out


def _conclusion(out: dict) -> str:
    rows = [(t, k, v) for t, r in out["targets"].items() for k, v in r["kernels"].items()]
    met = [f"{k} on {t}" for t, k, v in rows if v["compiled_ratio"] <= 1.5]
    worst = max(rows, key=lambda r: r[2]["compiled_ratio"])
    be = sorted(v["break_even_steps"] for _, _, v in rows)
    runs = [(v["run_compiled_s"], v["run_eager_s"]) for _, _, v in rows]
    pays = sum(c < e for c, e in runs)
    return (f"Compiled steps within 1.5x of the bare gradient: {len(met)} of {len(rows)} "
            f"({', '.join(met) or 'none'}); the worst, {worst[1]} on {worst[0]}, at "
            f"{worst[2]['compiled_ratio']:.2f}x. Compilation repays itself after a median of "
            f"{be[len(be) // 2]:.3g} steps (range {be[0]:.3g}-{be[-1]:.3g}); in whole runs of "
            f"{out['warmup']} + {out['samples']} iterations the compiled run, compilation included, "
            f"was faster in {pays} of {len(runs)} cases.")


__all__ = ["run", "KERNELS"]
