"""What went wrong in a run, said the way Stan says it: warnings and a one-line summary.

``sample`` calls ``diagnose(result)`` after the sampling phase (it never runs
while stepping) and issues each problem as a ``SamplerWarning`` through
Python's ``warnings``; the same sentences are kept on ``result.problems`` and
condensed in ``result.summary_line``. The checks:

* divergences: energy errors above the threshold or non-finite (rejections
  at a support boundary, where log p = -inf, are counted apart and are no
  problem);
* tree-depth saturation (NUTS): transitions that hit ``max_tree_depth``;
* low E-BFMI: per chain, sum (E_n - E_{n-1})^2 / sum (E_n - E_bar)^2 < 0.3
  over the Hamiltonian energies of the draws (Betancourt 2016), the sign
  that momentum resampling cannot move the energy fast enough (heavy tails,
  a funnel);
* R-hat > 1.01 and tail ESS < 400 (Vehtari et al. 2021's thresholds),
  computed from the stored draws (skipped with ``store=False`` or when there
  are too many draws to rank cheaply);
* ULA: a step beyond the stability limit 2 / L, with L the largest secant
  estimate ||s(y) - s(x)|| / ||y - x|| seen over the run (on a Gaussian with
  precision lambda the scheme is stable iff h < 2 / lambda); the steps taken
  with h L >= 2 are counted (``result.extra["unstable_steps"]``).

Errors that stop a run before it starts (non-finite start, unsupported
dtype, dense-metric size and precision) are exceptions, raised where the
input is checked.
"""

from __future__ import annotations

import warnings

import torch

from .diagnostics import ess, rhat

RHAT_LIMIT = 1.01
TAIL_ESS_LIMIT = 400
EBFMI_LIMIT = 0.3
# Ranking draws costs O(n log n) per dimension; above this many numbers the
# R-hat / ESS checks are skipped (and the summary says so).
_MAX_DIAGNOSED = 20_000_000


class SamplerWarning(UserWarning):
    """A problem with a finished run (divergences, saturation, E-BFMI, R-hat, ESS, instability)."""


def ebfmi(energy: torch.Tensor) -> torch.Tensor:
    """Energy Bayesian fraction of missing information per chain.

    energy: ``(num_samples, chains)``. Returns ``(chains,)``.
    """
    e = energy.to(torch.float64)
    num = (e[1:] - e[:-1]).pow(2).sum(0)
    den = (e - e.mean(0)).pow(2).sum(0)
    return num / den.clamp_min(torch.finfo(torch.float64).tiny)


def diagnose(result, kernel) -> tuple[list[str], dict]:
    """The problems of a finished ``SampleResult`` and the numbers behind them.

    Returns ``(problems, stats)``: a list of sentences (empty when all is
    well) and a dict of the statistics computed (``max_rhat``,
    ``min_tail_ess``, ``min_ebfmi``, ``saturated``, ...).
    """
    problems, stats = [], {}
    steps = result.divergent.numel()
    extra = result.extra
    if result.divergences:
        problems.append(f"{result.divergences} of {steps} transitions diverged (energy error "
                        f"above {getattr(kernel, 'divergence_threshold', 1000.0):g} or non-finite): "
                        "the posterior may be biased; raise target_accept or reparameterize")
    if "outside_support" in extra:
        stats["outside_support"] = int(extra["outside_support"].sum())
    if "tree_depth" in extra:
        sat = int((extra["tree_depth"] >= kernel.max_tree_depth).sum())
        stats["saturated"] = sat
        if sat:
            problems.append(f"{sat} of {steps} transitions hit the maximum tree depth "
                            f"{kernel.max_tree_depth}: trajectories were cut short (raise "
                            "max_tree_depth, or adapt a dense metric)")
    if "energy" in extra and extra["energy"].shape[0] >= 3:
        e = ebfmi(extra["energy"])
        stats["min_ebfmi"] = float(e.min())
        low = (e < EBFMI_LIMIT).nonzero().flatten().tolist()
        if low:
            problems.append(f"E-BFMI below {EBFMI_LIMIT} in {len(low)} chains (min "
                            f"{stats['min_ebfmi']:.3g}; chains {low[:5]}): the energy explores "
                            "slowly, typical of heavy tails or a funnel; reparameterize")
    if "lipschitz" in extra:
        h = float(torch.as_tensor(kernel.step_size, dtype=torch.float64).max())
        lip = max(float(extra["lipschitz"].max()), float(extra.get("warmup_lipschitz", 0.0)))
        unstable = int((extra["lipschitz"] * h >= 2.0).sum()) + int(extra.get("warmup_unstable", 0))
        stats["lipschitz"], stats["unstable_steps"] = lip, unstable
        extra["unstable_steps"] = unstable
        if h * lip >= 2.0:
            problems.append(f"ULA step {h:.3g} is beyond the stability limit 2/L = {2.0 / lip:.3g} "
                            f"(L = {lip:.3g}, estimated from score differences); {unstable} "
                            "steps were taken beyond it: lower the step size")
    draws = result.samples
    if draws is not None and draws.shape[0] >= 4 and draws.numel() <= _MAX_DIAGNOSED:
        r = rhat(draws)
        # NaN (a non-finite draw, or chains that never moved: 0/0) counts as infinite; no
        # nan_to_num here, which would turn inf into the largest float (1.8e308).
        r = torch.where(torch.isnan(r), torch.inf, r)
        stats["max_rhat"] = float(r.max())
        if stats["max_rhat"] == float("inf"):
            problems.append(_undefined_rhat(draws, r))
        elif stats["max_rhat"] > RHAT_LIMIT:
            problems.append(f"max R-hat {stats['max_rhat']:.3g} > {RHAT_LIMIT}: the chains have "
                            "not mixed; run longer or check for multiple modes")
        t = ess(draws, "tail")
        stats["min_tail_ess"] = float(torch.nan_to_num(t, nan=0.0).min())
        if stats["min_tail_ess"] < TAIL_ESS_LIMIT:
            problems.append(f"min tail ESS {stats['min_tail_ess']:.0f} < {TAIL_ESS_LIMIT}: "
                            "quantiles and intervals are unreliable; run longer")
    return problems, stats


def _undefined_rhat(draws: torch.Tensor, r: torch.Tensor) -> str:
    """Why R-hat is infinite or undefined in some dims of ``draws`` ``(n, chains, dim)``:
    non-finite draws, or chains that repeat one value (zero within-chain variance)."""
    dims = r.numel()
    nonfinite = ~torch.isfinite(draws).flatten(0, 1).all(0)
    frozen = (draws.amax(0) == draws.amin(0)) & ~nonfinite[None]
    stuck = int(frozen.any(0).sum())
    parts = []
    if int(nonfinite.sum()):
        parts.append(f"{int(nonfinite.sum())} of {dims} dims have non-finite draws (the chains "
                     "diverged)")
    if stuck:
        parts.append(f"in {stuck} of {dims} dims {int(frozen.any(1).sum())} of "
                     f"{draws.shape[1]} chains did not move (every draw the same)")
    why = "; ".join(parts) or "a chain has no within-chain variance"
    return (f"R-hat undefined: {why}. The chains did not converge; lower the step size "
            "or check the start")


def summary_line(result, kernel, stats: dict) -> str:
    """One line: kernel, size, acceptance, divergences and the checks' numbers."""
    n, chains = result.accept_prob.shape
    parts = [f"{type(kernel).__name__}: {n} draws x {chains} chains",
             f"accept {result.accept_rate:.2f}", f"{result.divergences} divergences"]
    if stats.get("outside_support"):
        parts.append(f"{stats['outside_support']} support rejections")
    if "saturated" in stats:
        parts.append(f"{stats['saturated']} at max tree depth")
    if "min_ebfmi" in stats:
        parts.append(f"min E-BFMI {stats['min_ebfmi']:.2f}")
    if "max_rhat" in stats:
        parts.append(f"max R-hat {stats['max_rhat']:.3f}" if stats["max_rhat"] < float("inf")
                     else "R-hat undefined (chains did not move or diverged)")
        parts.append(f"min tail ESS {stats['min_tail_ess']:.0f}")
    else:
        parts.append("R-hat/ESS not computed")
    if "unstable_steps" in stats:
        parts.append(f"{stats['unstable_steps']} unstable steps")
    return "; ".join(parts)


def warn(problems: list[str]) -> None:
    """Issue each problem as a ``SamplerWarning``."""
    for p in problems:
        warnings.warn(p, SamplerWarning, stacklevel=3)


__all__ = ["SamplerWarning", "diagnose", "summary_line", "warn", "ebfmi", "RHAT_LIMIT",
           "TAIL_ESS_LIMIT", "EBFMI_LIMIT"]
