"""Replica exchange on the 8-mode ring: the error of the mode weights against wall time.

Each kernel is the plain ``sample(...)`` call with its own warm-up; 64
chains start from one N(0, I) draw per seed. A draw belongs to the nearest
of the eight modes; the error of a prefix of the run is the largest
|w_k - 1/8| over the modes of the pooled draws (0 when every mode holds its
share). Curves are taken at 16 prefixes of the sampling phase against wall
time since the start of warm-up, and the median over seeds is reported
with its min-max range. Plain HMC and MALA get ``PLAIN_FACTOR`` times the
draws of the replica-exchange runs, so that their curves cover a similar
wall time (a replica-exchange iteration steps every temperature).
"""

from __future__ import annotations

import math
import time

import numpy as np
import torch

from diffusion_course.metrics import error_curve
from diffusion_course.samplers import HMC, MALA, sample
from diffusion_course.samplers import targets as T
from diffusion_course.samplers.diagnostics import rhat
from diffusion_course.samplers.tempering import ReplicaExchange

PLAIN_FACTOR = 4
LADDER = (6, 20.0)  # temperatures, the hottest one: T_max = 20 flattens the 6-sd gaps


def mode_weight_error(draws: torch.Tensor, means: torch.Tensor, weights: torch.Tensor) -> float:
    """``draws: (..., dim)`` -> max_k |share of draws nearest mode k - weights[k]|."""
    flat = draws.reshape(-1, draws.shape[-1])
    nearest = torch.cdist(flat, means.to(flat)).argmin(-1)
    share = torch.bincount(nearest, minlength=means.shape[0]).to(torch.float64) / flat.shape[0]
    return float((share - weights).abs().max())


def _kernels():
    return {"MALA": (lambda: MALA(), PLAIN_FACTOR),
            "HMC": (lambda: HMC(), PLAIN_FACTOR),
            "RE(MALA)": (lambda: ReplicaExchange(MALA(0.5), *LADDER), 1),
            "RE(HMC)": (lambda: ReplicaExchange(HMC(step_size=0.2), *LADDER), 1)}


def run(cfg: dict) -> dict:
    """``cfg``: chains, warmup, samples, seeds. Returns the JSON-ready record of the study."""
    ring = T.GaussianMixture.ring()
    out = {"config": dict(cfg, plain_factor=PLAIN_FACTOR, ladder=list(LADDER)), "kernels": {}}
    for name, (make, factor) in _kernels().items():
        runs = []
        for seed in range(cfg["seeds"]):
            g = torch.Generator().manual_seed(500 + seed)
            x0 = torch.randn(cfg["chains"], 2, generator=g, dtype=torch.float64)
            start = time.perf_counter()
            res = sample(make(), ring, x0, cfg["samples"] * factor, warmup=cfg["warmup"], seed=seed,
                         diagnose_run=False)
            total = time.perf_counter() - start
            curve = error_curve(res.samples, res.timestamps + res.warmup_time,
                                lambda d: mode_weight_error(d, ring.means, ring.weights), 16)
            record = {"time": curve.time.tolist(), "error": curve.error.tolist(), "wall_s": total,
                      "final_error": float(curve.error[-1]), "rhat_max": float(rhat(res.samples).max()),
                      "grad_evals": int(res.grad_evals + res.warmup_grad_evals)}
            if "swap_prob" in res.extra:
                record["swap_prob"] = res.extra["swap_prob"].double().mean(0).tolist()
            runs.append(record)
        err = np.array([r["error"] for r in runs])
        tim = np.array([r["time"] for r in runs])
        out["kernels"][name] = {
            "runs": runs, "samples": cfg["samples"] * factor,
            "median_time": np.median(tim, 0).tolist(), "median_error": np.median(err, 0).tolist(),
            "min_error": err.min(0).tolist(), "max_error": err.max(0).tolist(),
            "final_error_median": float(np.median(err[:, -1])),
            "final_error_range": [float(err[:, -1].min()), float(err[:, -1].max())],
            "rhat_median": float(np.median([r["rhat_max"] for r in runs])),
            "wall_median_s": float(np.median([r["wall_s"] for r in runs]))}
    # The Monte Carlo floor: the same error for independent exact draws of the same size.
    n = cfg["chains"] * cfg["samples"]
    out["exact_draws_error"] = math.sqrt((1 / 8) * (7 / 8) / n)
    return out


def plot(payload: dict, path) -> None:
    """Median mode-weight error against wall time, min-max band over seeds, log-log."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from diffusion_course.atomic import atomic_save_figure

    fig, ax = plt.subplots(figsize=(6.0, 4.2))
    for i, (name, k) in enumerate(payload["kernels"].items()):
        t = np.asarray(k["median_time"])
        ax.loglog(t, k["median_error"], marker=".", color=f"C{i}", label=name)
        ax.fill_between(t, k["min_error"], k["max_error"], color=f"C{i}", alpha=0.2)
    ax.axhline(payload["exact_draws_error"], color="k", ls=":", lw=1,
               label="sd of exact draws (RE's sample size)")
    from matplotlib.ticker import NullFormatter

    ax.xaxis.set_minor_formatter(NullFormatter())  # log-axis minor labels collide
    ax.set_xlabel("wall time incl. warm-up [s]")
    ax.set_ylabel("max |mode weight - 1/8|")
    ax.set_title(f"8-mode ring, {payload['config']['chains']} chains: median over "
                 f"{payload['config']['seeds']} seeds (band: min-max)", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    atomic_save_figure(fig, path, dpi=110, bbox_inches="tight")


__all__ = ["run", "plot", "mode_weight_error"]
