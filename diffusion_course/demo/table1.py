"""The course's Table 1, measured: MH, MALA and HMC side by side on shared targets, one run.

The course compares the three kernels in words (efficiency, autocorrelation,
cost per step, convergence, multimodality, tuning). ``measure(cfg)`` turns each
row into numbers; ``table1_report`` draws them and writes the table. The same
code serves the report (a small ``Table1Config``) and ``make bench``
(``scripts/bench/table1.py``, a large one).

Protocol, stated once:

* every kernel adapts its step size by dual averaging during the same warm-up
  (MH toward 0.234, MALA 0.574, HMC 0.8; Roberts & Rosenthal's optimal rates);
  no mass matrix, so the ill-conditioned target stays ill-conditioned for all;
* HMC integrates for a fixed time T = ``hmc_time`` times the target's largest
  standard deviation, L = ceil(T / h) leapfrog steps, with the step jittered by
  ±30 % (so that no trajectory length resonates with the target's period);
  with T fixed, the optimal-scaling theory predicts min-ESS per gradient
  ∝ d^(-1/4) (Beskos et al. 2013), MALA's ∝ d^(-1/3) (Roberts & Rosenthal 1998),
  random-walk MH's ∝ d^(-1) per density evaluation (Roberts, Gelman & Gilks 1997);
* efficiency is min over coordinates of the bulk ESS (Vehtari et al. 2021) of
  the sampling phase, per gradient (per log-density evaluation for MH, which
  takes no gradient) and per second of sampling wall time.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import torch

from ..samplers import HMC, MALA, RandomWalkMH, sample
from ..samplers.diagnostics import ess, rhat
from ..samplers.targets import Gaussian, GaussianMixture, IllConditionedGaussian

__all__ = ["Table1Config", "measure", "KERNELS", "THEORY_EXPONENT", "autocorrelation"]

KERNELS = ("MH", "MALA", "HMC")
THEORY_EXPONENT = {"MH": -1.0, "MALA": -1.0 / 3.0, "HMC": -0.25}


@dataclass
class Table1Config:
    """Sizes of every row's runs. ``dims``: the efficiency sweep; ``condition_number``: of the
    ill-conditioned Gaussian; ``separations``: of the two-mode mixture's modes (in sd);
    ``far_tol``: the convergence row's error level, above the noise floor of an ensemble
    mean of ``far_chains`` chains (max over ``acf_dim`` coordinates of |N(0, 1/far_chains)|,
    about 2.5 / sqrt(256) = 0.16 for the defaults)."""

    dims: list[int] = field(default_factory=lambda: [2, 8, 32, 128])
    condition_number: float = 100.0
    chains: int = 8
    warmup: int = 300
    draws: int = 500
    hmc_time: float = 1.5
    acf_dim: int = 32
    acf_lags: int = 40
    far_start: float = 8.0
    far_steps: int = 300
    far_chains: int = 256
    far_tol: float = 0.3
    ring_steps: int = 1000
    separations: list[float] = field(default_factory=lambda: [2.0, 4.0, 6.0])
    mix_steps: int = 800
    step_factors: list[float] = field(default_factory=lambda: [0.25, 0.5, 1.0, 2.0, 4.0])
    seed: int = 0


def _kernel(name: str):
    return {"MH": RandomWalkMH(0.5), "MALA": MALA(0.1), "HMC": HMC(0.2, 8, jitter=0.3)}[name]


def _with_step(kernel, h: float, L: int | None = None):
    if isinstance(kernel, RandomWalkMH):
        return RandomWalkMH(h)
    if isinstance(kernel, MALA):
        return MALA(h)
    return HMC(h, L or kernel.num_leapfrog, jitter=kernel.jitter)


def _scalar(h) -> float:
    return float(torch.as_tensor(h, dtype=torch.float64).mean())


def _x0(dim: int, chains: int, seed: int, scale: float = 1.0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return scale * torch.randn(chains, dim, generator=g, dtype=torch.float64)


def _evals(name: str, res) -> int:
    """Gradients of the sampling phase; for MH, log-density evaluations (one per step and chain)."""
    return res.grad_evals if name != "MH" else res.accept_prob.numel()


def tune(name: str, target, dim: int, cfg: Table1Config, sd_max: float = 1.0, seed: int = 0):
    """The kernel ``name`` adapted on ``target`` (HMC: L set from T = hmc_time * sd_max);
    returns ``(kernel, warm-up seconds, start positions for sampling)``."""
    start = time.perf_counter()
    res = sample(_kernel(name), target, _x0(dim, cfg.chains, seed), 1, warmup=cfg.warmup,
                 adapt={"step_size": True, "mass": None}, seed=seed)
    kernel = res.kernel
    if name == "HMC":
        h = _scalar(kernel.step_size)
        L = max(1, math.ceil(cfg.hmc_time * sd_max / h))
        # Re-adapt the step at the final L: acceptance depends on it a little.
        res = sample(_with_step(kernel, h, L), target, res.final_state.x, 1,
                     warmup=max(cfg.warmup // 2, 20),
                     adapt={"step_size": True, "mass": None}, seed=seed + 1)
        kernel = res.kernel
    return kernel, time.perf_counter() - start, res.final_state.x


def _efficiency(name, target, dim, cfg, sd_max, seed):
    kernel, warm_s, x = tune(name, target, dim, cfg, sd_max, seed)
    res = sample(kernel, target, x, cfg.draws, adapt=None, seed=seed + 2)
    secs = float(res.timestamps[-1])
    min_ess = float(ess(res.samples).min())
    evals = _evals(name, res)
    return {"dim": dim, "step_size": _scalar(kernel.step_size),
            "num_leapfrog": getattr(kernel, "num_leapfrog", 1), "accept": res.accept_rate,
            "min_ess": min_ess, "ess_per_eval": min_ess / evals, "ess_per_s": min_ess / secs,
            "seconds": secs, "warmup_seconds": warm_s, "evals": evals,
            "s_per_iter": secs / cfg.draws, "evals_per_iter": evals / (cfg.draws * cfg.chains),
            # NaN R-hat (non-finite or frozen chains) counts as infinite, so the report flags it.
            "max_rhat": float(torch.nan_to_num(rhat(res.samples), nan=math.inf,
                                               posinf=math.inf).max())}, res, kernel


def _fit(xs, ys) -> float:
    pts = [(math.log(a), math.log(b)) for a, b in zip(xs, ys) if a > 0 and b > 0 and math.isfinite(b)]
    if len(pts) < 2:
        return float("nan")
    mx = sum(p[0] for p in pts) / len(pts)
    my = sum(p[1] for p in pts) / len(pts)
    sxx = sum((p[0] - mx) ** 2 for p in pts)
    return sum((p[0] - mx) * (p[1] - my) for p in pts) / sxx


def autocorrelation(draws: torch.Tensor, lags: int) -> list[float]:
    """Autocorrelation of coordinate 0 at lags 0..lags, averaged over chains; draws
    ``(num_samples, chains, dim)``."""
    x = draws[:, :, 0] - draws[:, :, 0].mean(0)
    var = (x * x).mean(0)
    out = []
    for k in range(lags + 1):
        c = (x[: x.shape[0] - k] * x[k:]).mean(0) if k < x.shape[0] else torch.zeros_like(var)
        out.append(float((c / var.clamp_min(1e-300)).mean()))
    return out


def _labels(x: torch.Tensor, centres: torch.Tensor, radius: float) -> torch.Tensor:
    """Mode index of each point within ``radius`` of a centre, else -1; ``(steps, chains)``."""
    d = torch.cdist(x.reshape(-1, x.shape[-1]), centres.to(x.dtype)).reshape(*x.shape[:2], -1)
    dist, idx = d.min(-1)
    return torch.where(dist < radius, idx, torch.full_like(idx, -1))


def hop_rate(x: torch.Tensor, centres: torch.Tensor, radius: float) -> float:
    """Mode switches per 1000 iterations and chain: a switch is a visit to a mode other
    than the last one visited (points between modes do not count)."""
    lab = _labels(x, centres, radius)
    last = lab[0].clone()
    switches = torch.zeros_like(last)
    for t in range(1, lab.shape[0]):
        cur = lab[t]
        hit = (cur >= 0) & (last >= 0) & (cur != last)
        switches += hit.long()
        last = torch.where(cur >= 0, cur, last)
    return float(switches.double().mean()) * 1000.0 / lab.shape[0]


def _two_modes(separation: float) -> GaussianMixture:
    means = torch.tensor([[-separation / 2, 0.0], [separation / 2, 0.0]], dtype=torch.float64)
    covs = torch.eye(2, dtype=torch.float64).expand(2, 2, 2).clone()
    return GaussianMixture(means, covs, torch.tensor([0.5, 0.5], dtype=torch.float64))


def measure(cfg: Table1Config, log=print) -> dict:
    """Every row of Table 1 in one run; a JSON-able dict (see ``table1_report``)."""
    out = {"config": asdict(cfg), "efficiency": {}, "acf": {}, "cost": {}, "far_start": {},
           "ring": {}, "mixture": {}, "tuning": {}}
    start = time.perf_counter()
    # Efficiency against dimension, on both Gaussians; the cost row and the ACF reuse these runs.
    for tname in ("isotropic", "ill-conditioned"):
        out["efficiency"][tname] = {k: [] for k in KERNELS}
        for dim in cfg.dims:
            if tname == "isotropic":
                target = Gaussian(torch.zeros(dim, dtype=torch.float64),
                                  torch.eye(dim, dtype=torch.float64))
            else:
                target = IllConditionedGaussian(dim, cfg.condition_number, seed=cfg.seed)
            for k, name in enumerate(KERNELS):
                row, res, _ = _efficiency(name, target, dim, cfg, 1.0, cfg.seed + 10 * k)
                out["efficiency"][tname][name].append(row)
                if tname == "isotropic" and dim == cfg.acf_dim:
                    out["acf"][name] = autocorrelation(res.samples, cfg.acf_lags)
                    out["cost"][name] = {kk: row[kk] for kk in ("s_per_iter", "evals_per_iter",
                                                                "step_size", "num_leapfrog")}
        log(f"[table1] efficiency, {tname}: {time.perf_counter() - start:.1f} s")
    if not all(name in out["acf"] for name in KERNELS):
        # The sweep skipped d = acf_dim (the full budget sweeps 2, 10, 100, 1000): run the same
        # isotropic rows, same seeds, at that d for the autocorrelation and cost rows.
        dim = cfg.acf_dim
        target = Gaussian(torch.zeros(dim, dtype=torch.float64), torch.eye(dim, dtype=torch.float64))
        for k, name in enumerate(KERNELS):
            row, res, _ = _efficiency(name, target, dim, cfg, 1.0, cfg.seed + 10 * k)
            out["acf"][name] = autocorrelation(res.samples, cfg.acf_lags)
            out["cost"][name] = {kk: row[kk] for kk in ("s_per_iter", "evals_per_iter",
                                                        "step_size", "num_leapfrog")}
        log(f"[table1] autocorrelation and cost at d = {dim}: {time.perf_counter() - start:.1f} s")
    out["exponents"] = {t: {k: _fit([r["dim"] for r in rows], [r["ess_per_eval"] for r in rows])
                            for k, rows in v.items()} for t, v in out["efficiency"].items()}
    # Convergence from a far start: ensemble-mean error against wall time, tuned kernels.
    dim = cfg.acf_dim
    target = Gaussian(torch.zeros(dim, dtype=torch.float64), torch.eye(dim, dtype=torch.float64))
    for k, name in enumerate(KERNELS):
        kernel, _, _ = tune(name, target, dim, cfg, 1.0, cfg.seed + 10 * k)
        x0 = torch.full((cfg.far_chains, dim), cfg.far_start, dtype=torch.float64)
        res = sample(kernel, target, x0, cfg.far_steps, adapt=None, seed=cfg.seed + 3)
        err = res.samples.mean(1).abs().amax(1)              # max |ensemble mean| / sd, per step
        out["far_start"][name] = {"time": res.timestamps.tolist(), "error": err.tolist(),
                                  "evals": (res.grad_evals_at if name != "MH" else
                                            (torch.arange(1, cfg.far_steps + 1) * x0.shape[0]).numpy()
                                            ).tolist()}
    log(f"[table1] far start: {time.perf_counter() - start:.1f} s")
    # Multimodality: the 8-mode ring, and two modes at growing separation.
    ring = GaussianMixture.ring()
    for k, name in enumerate(KERNELS):
        kernel, _, _ = tune(name, ring, 2, cfg, 0.5, cfg.seed + 10 * k)
        x0 = ring.sample(cfg.chains, torch.Generator().manual_seed(cfg.seed)).double()
        res = sample(kernel, ring, x0, cfg.ring_steps, adapt=None, seed=cfg.seed + 4)
        seen = (_labels(res.samples, ring.means, 1.0)[..., None] ==
                torch.arange(8)).any(0).any(0).sum()
        out["ring"][name] = {"hops_per_1000": hop_rate(res.samples, ring.means, 1.0),
                             "modes_visited": int(seen), "seconds": float(res.timestamps[-1])}
        out["mixture"][name] = []
        for sep in cfg.separations:
            mix = _two_modes(sep)
            kern, _, _ = tune(name, mix, 2, cfg, 1.0, cfg.seed + 10 * k)
            x0 = mix.means[:1].expand(cfg.chains, 2).clone()
            r = sample(kern, mix, x0, cfg.mix_steps, adapt=None, seed=cfg.seed + 5)
            out["mixture"][name].append({"separation": sep,
                                         "hops_per_1000": hop_rate(r.samples, mix.means, sep / 2)})
    log(f"[table1] multimodality: {time.perf_counter() - start:.1f} s")
    # Tuning: ESS per evaluation against step size around the adapted value (and L for HMC).
    for k, name in enumerate(KERNELS):
        kernel, _, x = tune(name, target, dim, cfg, 1.0, cfg.seed + 10 * k)
        h = _scalar(kernel.step_size)
        rows = []
        for f in cfg.step_factors:
            L = getattr(kernel, "num_leapfrog", None)
            kern = _with_step(kernel, h * f, max(1, round(L / f)) if L else None)
            res = sample(kern, target, x, cfg.draws, adapt=None, seed=cfg.seed + 6)
            rows.append({"factor": f, "step_size": h * f, "accept": res.accept_rate,
                         "ess_per_eval": float(ess(res.samples).min()) / _evals(name, res)})
        out["tuning"][name] = rows
        if name == "HMC":
            lrows = []
            for f in cfg.step_factors:
                L = max(1, round(kernel.num_leapfrog * f))
                res = sample(_with_step(kernel, h, L), target, x, cfg.draws, adapt=None,
                             seed=cfg.seed + 7)
                lrows.append({"factor": f, "num_leapfrog": L,
                              "ess_per_eval": float(ess(res.samples).min()) / _evals(name, res)})
            out["tuning_length"] = lrows
    out["seconds"] = time.perf_counter() - start
    log(f"[table1] tuning: {out['seconds']:.1f} s")
    return out
