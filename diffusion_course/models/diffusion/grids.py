"""Time grids for the samplers: which times the model is evaluated at.

A grid is a strictly decreasing tensor of ``num`` times in the schedule's unit,
starting at the noisiest time; the samplers append the data (``sigma = 0``) as
the final point. Spacings are defined on a fraction ``u in (0, 1]`` that maps to
``t = u T - 1`` on a discrete schedule of ``T`` steps (so ``u = 1`` is
``t = T - 1``) and to ``t = u`` on a continuous one:

* ``"trailing"``: ``u_i = 1 - i / num``. Always contains the final step
  ``t = T - 1`` and spaces the rest evenly towards the data (diffusers'
  "trailing"; Lin et al. 2024 show "leading" spacings skip ``t = T - 1``);
* ``"linspace"``: evenly from ``t_max`` to ``t_min`` (both included);
* ``"quadratic"``: ``u`` quadratic in the index (Song et al. 2021, DDIM), both ends;
* ``"log_snr"``: uniform in ``lambda = log SNR`` between the ends (Lu et al. 2022);
* ``"karras"``: ``sigma/alpha`` spaced with ``rho = 7`` (Karras et al. 2022, Eq. 5).

On a discrete schedule the times are rounded and then made strictly
decreasing (``t_i <= t_{i-1} - 1``, ``t_i >= num - 1 - i``), so ``num <= T``
always yields ``num`` distinct steps — never a repeated time, which would make a
multistep solver divide by a zero log-SNR step.
"""

from __future__ import annotations

import torch

SPACINGS = ("trailing", "linspace", "quadratic", "log_snr", "karras")

# ---------------------------------------------------------------------------
# Helpers


def _u_to_t(schedule, u: torch.Tensor) -> torch.Tensor:
    return u * schedule.T - 1 if schedule.discrete else u


def _t_to_u(schedule, t: float) -> float:
    return (t + 1) / schedule.T if schedule.discrete else float(t)


def _make_discrete(t: torch.Tensor, T: int) -> torch.Tensor:
    """Round to integers in ``[0, T-1]`` and enforce a strictly decreasing sequence."""
    num = t.numel()
    idx = torch.arange(num, dtype=torch.float64)
    t = torch.round(t).clamp(0, T - 1)
    # t_i + i must be non-increasing for t_i <= t_{i-1} - 1: a running minimum.
    t = torch.cummin(t + idx, 0).values - idx
    return torch.maximum(t, (num - 1) - idx).long()


# ---------------------------------------------------------------------------
# Public


def time_grid(schedule, num: int, spacing: str = "trailing", rho: float = 7.0) -> torch.Tensor:
    """``num`` strictly decreasing model-evaluation times in the schedule's unit.

    Returns:
        ``(num,)``: long for a discrete schedule, float64 for a continuous one.
    """
    if spacing not in SPACINGS:
        raise ValueError(f"spacing: must be one of {SPACINGS}, got {spacing!r}")
    num = int(num)
    limit = schedule.T if schedule.discrete else None
    if num < 1 or (limit is not None and num > limit):
        raise ValueError(f"num: need 1 <= num <= {limit or 'inf'} model evaluations, got {num}")
    u_max, u_min = 1.0, _t_to_u(schedule, schedule.t_min)
    frac = torch.linspace(0, 1, num, dtype=torch.float64) if num > 1 else torch.zeros(1, dtype=torch.float64)
    if spacing == "trailing":
        t = _u_to_t(schedule, 1 - torch.arange(num, dtype=torch.float64) / num)
    elif spacing == "linspace":
        t = _u_to_t(schedule, u_max + (u_min - u_max) * frac)
    elif spacing == "quadratic":
        t = _u_to_t(schedule, u_min + (u_max - u_min) * (1 - frac) ** 2)
    else:
        ends = torch.tensor([schedule.t_max, schedule.t_min])
        with torch.no_grad():
            lam_max_t, lam_min_t = schedule.log_snr(ends if schedule.discrete else ends.double()
                                                    ).double().tolist()
        if spacing == "log_snr":
            lam = lam_max_t + (lam_min_t - lam_max_t) * frac
        else:
            # sigma/alpha = exp(-lambda/2); interpolate its 1/rho-th power.
            s_max, s_min = torch.exp(torch.tensor([-lam_max_t / 2, -lam_min_t / 2],
                                                  dtype=torch.float64))
            s = (s_max ** (1 / rho) + frac * (s_min ** (1 / rho) - s_max ** (1 / rho))) ** rho
            lam = -2 * torch.log(s)
        t = schedule.t_from_log_snr(lam)
    if schedule.discrete:
        return _make_discrete(t, schedule.T)
    # Continuous: keep strictly inside [0, 1] and decreasing (bisection may tie at the ends).
    return t.clamp(0.0, 1.0)


__all__ = ["SPACINGS", "time_grid"]
