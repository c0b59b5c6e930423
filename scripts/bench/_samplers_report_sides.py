"""Report of the samplers benchmark, second half: the like-for-like comparison with NumPyro and
BlackJAX and its goals, replica exchange on the ring, chains across processes, compiled steps.

Reads only the JSON-ready payload (``samplers.json`` plus ``payload["sides"]``,
the side parts' JSON), like ``_samplers_report.py``.
"""

from __future__ import annotations

import math

PER_SECOND_GOAL = 5.0   # our NUTS per second, warm-up counted, over NumPyro's
TUNED_GOAL = 0.5        # untuned NUTS over the best hand-tuned HMC, per gradient
COMPILE_GOAL = 1.5      # compiled MALA/ULA/MH step over the bare gradient


def _f(value, fmt: str = ".3g") -> str:
    if value is None:
        return "-"
    if isinstance(value, str):
        return value
    if not math.isfinite(value):
        return str(value)
    return format(value, fmt)


def _yes(flag: bool) -> str:
    return "yes" if flag else "no"


def _theirs_per_grad(run: dict, phase: str, batched: bool) -> float:
    grads = run[f"{phase}_batched_grads"] if batched else run[phase]["grad_evals"]
    return 1000.0 * run[phase]["ess_bulk_min"] / grads


# ---------------------------------------------------------------------------
# Goals


def compare_goals(payload: dict) -> list[dict]:
    """The three goals of the like-for-like comparison, per target and metric."""
    out = []
    for name, row in payload["compare"].get("runs", {}).items():
        ks = payload["targets"][name]["kernels"]
        for key, theirs in row.items():
            if not key.startswith("numpyro") or "error" in theirs:
                continue
            mass = theirs["mass"]
            if f"NUTS {mass}" not in ks:
                continue
            ours = ks[f"NUTS {mass}"]
            r = {(phase, batched): (ours["ess_per_1000_grads" + suffix] if batched
                                    else ours["ess_per_1000_own_grads" + suffix])
                 / _theirs_per_grad(theirs, phase, batched)
                 for phase, suffix in (("sampling", ""), ("whole", "_whole")) for batched in (False, True)}
            out.append({
                "goal": f"NUTS {mass} >= NumPyro NUTS {mass}, min-ESS per 1000 gradients: {name}",
                "measured": "ours / NumPyro: sampling " + ", ".join(
                    f"{'batched' if b else 'own'} {r[('sampling', b)]:.2f}" for b in (False, True))
                + "; whole run " + ", ".join(
                    f"{'batched' if b else 'own'} {r[('whole', b)]:.2f}" for b in (False, True)),
                "met": " / ".join(f"{p} {'batched' if b else 'own'} {_yes(r[(p, b)] >= 1.0)}"
                                  for p in ("sampling", "whole") for b in (False, True))})
            whole = ours["ess_per_s_whole"] / theirs["whole"]["ess_per_s"]
            sampling = ours["ess_per_s"] / theirs["sampling"]["ess_per_s"]
            out.append({
                "goal": f"NUTS {mass} min-ESS/s incl. warm-up >= {PER_SECOND_GOAL:.0f}x NumPyro NUTS "
                        f"{mass}: {name}",
                "measured": f"whole run {whole:.1f}x (sampling phase {sampling:.1f}x)",
                "met": bool(whole >= PER_SECOND_GOAL)})
        for mass, tuned in payload["targets"][name].get("hand_tuned_hmc", {}).items():
            if f"NUTS {mass}" not in ks:
                continue
            best, ours = tuned["best"], ks[f"NUTS {mass}"]
            per_grad = ours["ess_per_1000_grads"] / best["ess_per_1000_grads"]
            per_s = ours["ess_per_s"] / best["ess_per_s"]
            out.append({
                "goal": f"sample(NUTS()) {mass} within 2x of the best hand-tuned HMC {mass}, "
                        f"min-ESS per 1000 gradients (sampling): {name}",
                "measured": f"NUTS / HMC L={best['num_leapfrog']}: {per_grad:.2f} per gradient "
                            f"(batched), {per_s:.2f} per second",
                "met": bool(per_grad >= TUNED_GOAL)})
    comp = payload.get("sides", {}).get("compile")
    if comp and comp.get("available"):
        for name, row in comp["targets"].items():
            ratios = {k: v["compiled_ratio"] for k, v in row["kernels"].items()}
            out.append({"goal": f"compiled step <= {COMPILE_GOAL}x bare gradient: {name}",
                        "measured": ", ".join(f"{k} {v:.2f}" for k, v in ratios.items()),
                        "met": " / ".join(f"{k} {_yes(v <= COMPILE_GOAL)}" for k, v in ratios.items())})
    return out


# ---------------------------------------------------------------------------
# The like-for-like table


def _row(label, mass, e_bulk, e_tail, g_s, g_w, s_s, s_w, rhat, warm, samp) -> str:
    return (f"| {label} | {mass} | {_f(e_bulk, '.0f')} | {_f(e_tail, '.0f')} | {g_s} | {g_w} | "
            f"{_f(s_s)} | {_f(s_w)} | {_f(rhat, '.4f')} | {_f(warm)} | {_f(samp)} |")


def compare_table(payload: dict) -> list[str]:
    comp = payload["compare"]
    if not comp.get("runs"):
        return ["No comparison ran (NumPyro / BlackJAX not installed, or not asked for)."]
    lines = ["| target / sampler | metric | min bulk ESS | min tail ESS | ESS/1000 grads, sampling "
             "| ESS/1000 grads, whole run | ESS/s, sampling | ESS/s, whole run | max R-hat "
             "| warm-up s | sampling s |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, row in comp["runs"].items():
        target = payload["targets"][name]
        lines.append(f"| **{name}** | | | | | | | | | | |")
        masses = sorted({r["mass"] for r in row.values() if "mass" in r} | set(target["hand_tuned_hmc"]))
        for family in ("HMC", "hand-tuned HMC", "NUTS", "ChEES"):
            for mass in ("diag", "dense"):
                if mass not in masses:
                    continue
                if family == "hand-tuned HMC":
                    t = target["hand_tuned_hmc"].get(mass)
                    if t:
                        b = t["best"]
                        lines.append(_row(f"ours HMC, best L = {b['num_leapfrog']} of "
                                          f"{[r['num_leapfrog'] for r in t['rows']]}", mass,
                                          b["ess_bulk_min"], b["ess_tail_min"],
                                          _f(b["ess_per_1000_grads"]), "-", b["ess_per_s"], None,
                                          b["rhat_max"], None, None))
                    continue
                k = target["kernels"][f"{family} {mass}"]
                per_grad, per_grad_whole = _f(k["ess_per_1000_grads"]), _f(k["ess_per_1000_grads_whole"])
                if family == "NUTS":  # own steps / batched work
                    per_grad = f"{_f(k['ess_per_1000_own_grads'])} / {per_grad}"
                    per_grad_whole = f"{_f(k['ess_per_1000_own_grads_whole'])} / {per_grad_whole}"
                label = f"ours sample({family}{'HMC' if family == 'ChEES' else ''}())"
                lines.append(_row(label, mass, k["ess_bulk_min"], k["ess_tail_min"], per_grad,
                                  per_grad_whole, k["ess_per_s"], k["ess_per_s_whole"], k["rhat_max"],
                                  k["warmup_time_s"], k["sampling_time_s"]))
        for key, r in row.items():
            if "error" in r:
                lines.append(f"| {key} | | failed: {r['error'][:120]} | | | | | | | | |")
                continue
            s, w = r["sampling"], r["whole"]
            own_batched = lambda phase, r=r: (f"{_f(_theirs_per_grad(r, phase, False))} / "
                                              f"{_f(_theirs_per_grad(r, phase, True))}")
            lines.append(_row(f"{r['library']} {r['version']} {r['algorithm']}", r["mass"],
                              s["ess_bulk_min"], s["ess_tail_min"], own_batched("sampling"),
                              own_batched("whole"), s["ess_per_s"], w["ess_per_s"], s["rhat_max"],
                              r["warmup_time_s"], s["time_s"]))
    lines += [
        "", "Every row is 64 chains, float64, one thread, the same warm-up length and number of draws "
        "(the configuration above). 'Sampling' counts the sampling phase's draws, gradients and "
        "time; 'whole run' adds the warm-up's gradients and time (and, for NumPyro and BlackJAX, "
        "the compilation of both loops: their whole-run time is the warm-up call plus the "
        "sampling call). NumPyro's sampling time is that one call, its compilation included "
        "(its compile time alone, from a one-iteration probe, is listed below the table); "
        "BlackJAX's sampling columns come from a second, identical call free of compilation. "
        "NUTS cells 'own / batched': ESS per 1000 of the "
        "chains' own leapfrog steps (Stan's and NumPyro's `num_steps`), and per 1000 batched "
        "steps times chains — the work really done when every chain waits for the deepest tree "
        "(ours counts it, NumPyro's vectorized chains do the same work: its deepest chain per "
        "iteration times the chains). The hand-tuned HMC row is the best of HMC() with the "
        "warm-up's adapted step, metric and jitter and the listed numbers of leapfrog steps "
        "(the adapted quarter-period length and multiples of it), each run for the sampling phase "
        "only from where the warm-up ended: tuning by hand with the warm-up already paid, so it "
        "has no whole-run column. NumPyro and BlackJAX get the exact same potentials written in "
        "JAX (`scripts/bench/_samplers_compare.py`); BlackJAX's ChEES adapts a diagonal metric "
        "(`mass_matrix_estimation=\"diagonal\"`) with Adam at our rate 0.025."]
    probes = [f"{name} {r['mass']} {r['compile_time_s']:.1f} s" for name, row in comp["runs"].items()
              for r in row.values() if r.get("compile_time_s") is not None]
    if probes:
        lines += ["", "NumPyro compile probe (one warm-up iteration and one draw, an upper bound on "
                  "compiling one loop): " + "; ".join(probes) + "."]
    return lines


def nuts_breakdown(payload: dict) -> list[str]:
    """Where NUTS's gradients and time go: masks, warm-up, cost per batched step."""
    lines = ["| target | metric | mean tree depth | at max depth | own steps per draw | batched steps "
             "per draw | masked share | warm-up share of gradients (batched) | warm-up share of time "
             "| time per batched step / bare log p + grad |", "|---|---|---|---|---|---|---|---|---|---|"]
    chains = payload["config"]["chains"]
    for name, row in payload["targets"].items():
        for mass in ("diag", "dense"):
            k = row["kernels"].get(f"NUTS {mass}")
            if not k or "own_grad_evals" not in k:
                continue
            draws = payload["config"]["samples"] * chains
            per_step = k["sampling_time_s"] / (k["grad_evals"] / chains)
            lines.append(
                f"| {name} | {mass} | {_f(k['mean_tree_depth'], '.2f')} | "
                f"{100 * k['max_tree_depth_share']:.1f}% | {k['own_grad_evals'] / draws:.1f} | "
                f"{k['grad_evals'] / draws:.1f} | {100 * (1 - k['own_grad_evals'] / k['grad_evals']):.0f}% | "
                f"{100 * k['warmup_grad_evals'] / (k['warmup_grad_evals'] + k['grad_evals']):.0f}% | "
                f"{100 * k['warmup_time_s'] / (k['warmup_time_s'] + k['sampling_time_s']):.0f}% | "
                f"{per_step / row['bare_time_s']['log_prob_and_grad']:.2f} |")
    lines += ["", "'Masked share': the batched steps in which a chain's tree had already stopped and it "
              "rode along (1 - own / batched). The last column is the sampling phase's wall time per "
              "batched leapfrog step over the bare batched log p + gradient: every leaf needs log p "
              "(for its multinomial weight and the divergence check) and the U-turn checks and "
              "selection add the rest; HMC's interior steps need the score alone, which on the "
              "logistic regression costs about half of log p + gradient."]
    return lines


# ---------------------------------------------------------------------------
# Side parts


def _load(side: dict) -> str:
    loads = side.get("load_average") or []
    return " -> ".join(f"{v:.1f}" for v in loads) or "not recorded"


def ring_section(side: dict) -> list[str]:
    cfg = side["config"]
    lines = ["### Replica exchange on the 8-mode ring", "",
             f"{cfg['chains']} chains, {cfg['warmup']} warm-up iterations, {cfg['samples']} draws "
             f"per chain for replica exchange and {cfg['plain_factor']}x as many for plain HMC and "
             f"MALA (so that all cover a similar wall time), {cfg['seeds']} seeds; ladder of "
             f"{cfg['ladder'][0]} temperatures up to T = {cfg['ladder'][1]:g}, adapted toward equal "
             f"swap rates in warm-up (total {side['total_time_s']:.0f} s, load {_load(side)}).", "",
             "| kernel | draws per chain | final max mode-weight error, median (min-max) | "
             "median max R-hat | median wall s | mean swap probability per pair (seed 0) |",
             "|---|---|---|---|---|---|"]
    for name, k in side["kernels"].items():
        lo, hi = k["final_error_range"]
        swap = k["runs"][0].get("swap_prob")
        lines.append(f"| {name} | {k['samples']} | {k['final_error_median']:.4f} ({lo:.4f}-{hi:.4f}) | "
                     f"{k['rhat_median']:.3f} | {k['wall_median_s']:.1f} | "
                     f"{', '.join(f'{p:.2f}' for p in swap) if swap else '-'} |")
    lines += ["", f"`samplers_ring_mode_error.png`: the largest error of the eight mode weights "
              "(each draw assigned to its nearest mode; exact weight 1/8) of the pooled draws so far "
              "against wall time since the start of warm-up, log-log, median over seeds with a "
              "min-max band. The dotted line is the standard deviation of one weight from as many "
              f"independent exact draws as replica exchange keeps ({side['exact_draws_error']:.4f}): "
              "an exact sampler's curve ends near it. A chain that mixes between the modes falls "
              "along a slope of -1/2; a flat curve keeps the wrong weights however long it runs."]
    return lines


def distributed_section(side: dict) -> list[str]:
    cfg = side["config"]
    lines = ["### Chains across processes", "",
             f"{cfg['chains']} chains, the plain call in one process against `distributed=True` "
             f"under `torchrun --nproc_per_node 2` (gloo), one thread per process, {cfg['repeats']} "
             f"alternating repeats (total {side['total_time_s']:.0f} s, load {_load(side)}). Time: "
             "rank 0's wall time around `sample` (warm-up, sampling, gathering the run onto rank 0).", "",
             "| case | warm-up + draws | 1 process, s (median) | 2 processes, s (median) | "
             "speed-up, median (min-max) |", "|---|---|---|---|---|"]
    for name, c in side["cases"].items():
        one = sorted(c["one_process_s"])[len(c["one_process_s"]) // 2]
        two = sorted(c["two_processes_s"])[len(c["two_processes_s"]) // 2]
        lo, hi = c["speedup_range"]
        lines.append(f"| {name} | {c['warmup']} + {c['samples']} | {one:.1f} | {two:.1f} | "
                     f"{c['speedup_median']:.2f} ({lo:.2f}-{hi:.2f}) |")
    lines += ["", "Two processes can at best halve the time on two cores; every other job on the "
              "machine takes from that (see the load), and each warm-up iteration pools the "
              "step-size statistics across ranks (one all-gather), which a cheap gradient does not "
              "hide."]
    loads = side.get("load_average") or [0.0]
    if max(loads) > 4.0:
        lines += ["", f"Caution: this run met a load average of {min(loads):.0f}-{max(loads):.0f} on "
                  "2 cores, that is many runnable processes per core. The scheduler then shares the "
                  "CPU per process, so two processes receive up to twice the share of one whatever "
                  "the hardware: speed-ups above 2 (and the wide min-max ranges) are that contention, "
                  "not parallel efficiency. Only a run on a quiet machine measures the speed-up "
                  "itself."]
    return lines


def compile_section(side: dict) -> list[str]:
    if not side.get("available"):
        return ["### Compiled steps", "", f"Not measured: {side.get('reason', 'torch.compile unavailable')}."]
    lines = ["### Compiled steps (`compile=True`)", "", side["description"] + f" Total "
             f"{side['total_time_s']:.0f} s, load {_load(side)}.", "",
             "| target | kernel | bare call in the paired blocks, µs | eager step, µs | compiled step, µs "
             "| eager / bare | compiled / bare | compile s | steps to repay the compile "
             "| run of warm-up + draws, eager / compiled incl. compile, s |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for name, row in side["targets"].items():
        for kname, k in row["kernels"].items():
            bare = k["eager_step_s"] / k["eager_ratio"]
            lines.append(f"| {name} | {kname} | {1e6 * bare:.0f} | {1e6 * k['eager_step_s']:.0f} | "
                         f"{1e6 * k['compiled_step_s']:.0f} | {k['eager_ratio']:.2f} | "
                         f"{k['compiled_ratio']:.2f} | {k['compile_s']:.1f} | "
                         f"{_f(k['break_even_steps'], '.0f')} | {k['run_eager_s']:.1f} / "
                         f"{k['run_compiled_s']:.1f} |")
    lines += ["", side["conclusion"]]
    return lines


__all__ = ["compare_goals", "compare_table", "nuts_breakdown", "ring_section", "distributed_section", "compile_section"]
