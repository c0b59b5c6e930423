"""MCMC convergence diagnostics: effective sample size, split R-hat, MCSE.

Rank-normalized bulk and tail effective sample size and rank-normalized split
R-hat follow Vehtari, Gelman, Simpson, Carpenter & Bürkner (2021),
"Rank-normalization, folding, and localization: an improved R-hat for
assessing convergence of MCMC", Bayesian Analysis 16(2) — the definitions
used by Stan and ArviZ, and checked against ``arviz==0.23.4`` in the tests.

Every function takes draws of shape ``(num_samples, chains, dim)`` (a torch
tensor or a numpy array) and returns one value per dimension, ``(dim,)``, of
the same kind as its input (numpy in, numpy out; tensor in, float64 tensor on
the input's device out). The work is batched over dimensions: the only
Python loop left is none — Geyer's initial monotone sequence is written as a
first-crossing search plus a cumulative minimum.

This file is about diagnosing a run that has finished; the sampling loop and
the kernels live elsewhere and never call into it while stepping.
"""

from __future__ import annotations

import math

import numpy as np
import torch

__all__ = ["ess", "rhat", "mcse_mean", "acceptance_rate", "divergence_count", "summary"]

# Blom's (1958) offset for the normal scores of ranks, Eq. (14) of Vehtari et al.
_BLOM_C = 3.0 / 8.0
# Tail ESS is the smaller ESS of the indicators I(x <= q) at these quantiles (Sec. 4.3).
_TAIL_PROBS = (0.05, 0.95)

# ---------------------------------------------------------------------------
# Input handling


def _as_draws(draws, name: str = "draws") -> tuple[torch.Tensor, bool]:
    """Validate draws and return them as a float64 tensor laid out ``(dim, chains, n)``.

    Returns the tensor and whether the input was a numpy array.
    """
    is_numpy = not isinstance(draws, torch.Tensor)
    x = torch.as_tensor(np.asarray(draws) if is_numpy else draws)
    if x.ndim != 3:
        raise ValueError(
            f"{name} must have shape (num_samples, chains, dim), got shape {tuple(x.shape)}"
        )
    if x.shape[0] < 4:
        raise ValueError(f"{name} needs at least 4 samples per chain, got {x.shape[0]}")
    if x.shape[1] < 1 or x.shape[2] < 1:
        raise ValueError(f"{name} has an empty chain or dim axis: shape {tuple(x.shape)}")
    # (n, chains, dim) -> (dim, chains, n): the lag axis last, for the FFT.
    return x.detach().to(torch.float64).permute(2, 1, 0).contiguous(), is_numpy


def _output(value: torch.Tensor, is_numpy: bool):
    return value.cpu().numpy() if is_numpy else value


def _finite_rows(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Dims with a non-finite draw get NaN diagnostics; compute on zeros there instead."""
    bad = ~torch.isfinite(x).flatten(1).all(1)
    return torch.where(bad[:, None, None], torch.zeros((), dtype=x.dtype, device=x.device), x), bad


# ---------------------------------------------------------------------------
# Building blocks: splitting, ranks, quantiles


def _split_chains(x: torch.Tensor) -> torch.Tensor:
    """(dim, chains, n) -> (dim, 2*chains, n//2): first and last halves as separate chains.

    For odd ``n`` the middle draw is dropped, as in Stan and ArviZ.
    """
    half = x.shape[-1] // 2
    return torch.cat([x[..., :half], x[..., x.shape[-1] - half:]], dim=1)


def _sorted_flat(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Sort all draws of each dim together: (dim, chains, n) -> values, indices (dim, chains*n)."""
    return torch.sort(x.flatten(1), dim=-1)


def _quantile_sorted(values: torch.Tensor, prob: float) -> torch.Tensor:
    """Linear-interpolation quantile (Hyndman & Fan type 7) of sorted rows: (dim, m) -> (dim,)."""
    m = values.shape[-1]
    position = prob * (m - 1)
    lo = int(math.floor(position))
    hi = min(lo + 1, m - 1)
    frac = position - lo
    return (1.0 - frac) * values[:, lo] + frac * values[:, hi]


def _median_sorted(values: torch.Tensor) -> torch.Tensor:
    """Median of sorted rows, (a + b) / 2 of the middle pair for even length: (dim, m) -> (dim,).

    Written as numpy writes it, so that folded draws |x - median| tie exactly
    where they tie in the reference implementation.
    """
    m = values.shape[-1]
    if m % 2:
        return values[:, m // 2]
    return (values[:, m // 2 - 1] + values[:, m // 2]) / 2.0


def _average_ranks(x: torch.Tensor) -> torch.Tensor:
    """Ranks 1..m of all draws of each dim, ties sharing their average rank. Shape kept."""
    values, order = _sorted_flat(x)
    m = values.shape[-1]
    position = torch.arange(m, device=x.device).expand_as(values)
    starts = torch.ones_like(values, dtype=torch.bool)
    starts[:, 1:] = values[:, 1:] != values[:, :-1]
    ends = torch.ones_like(starts)
    ends[:, :-1] = starts[:, 1:]
    # The first and last sorted position of each element's tie group.
    first = torch.where(starts, position, 0).cummax(-1).values
    last = torch.where(ends, position, m).flip(-1).cummin(-1).values.flip(-1)
    sorted_ranks = (first + last).to(x.dtype) / 2.0 + 1.0
    ranks = torch.empty_like(sorted_ranks).scatter_(-1, order, sorted_ranks)
    return ranks.view_as(x)


def _z_scale(x: torch.Tensor) -> torch.Tensor:
    """Rank-normalize: z = Phi^{-1}((r - 3/8) / (S - 1/4 + 1)) over all draws (Eq. 14)."""
    size = x.shape[1] * x.shape[2]
    ranks = _average_ranks(x)
    return torch.special.ndtri((ranks - _BLOM_C) / (size - 2.0 * _BLOM_C + 1.0))


# ---------------------------------------------------------------------------
# The two estimators every diagnostic reduces to


def _autocovariance(x: torch.Tensor) -> torch.Tensor:
    """Biased autocovariance at every lag by FFT: (dim, chains, n) -> (dim, chains, n).

    acov[t] = (1/n) sum_i (x_i - xbar)(x_{i+t} - xbar); zero-padding to >= 2n
    makes the circular correlation of the FFT equal the linear one.
    """
    n = x.shape[-1]
    size = 1 << (2 * n - 1).bit_length()
    centred = x - x.mean(-1, keepdim=True)
    spectrum = torch.fft.rfft(centred, n=size, dim=-1)
    power = spectrum.real.square() + spectrum.imag.square()
    return torch.fft.irfft(power, n=size, dim=-1)[..., :n] / n


def _ess_core(x: torch.Tensor) -> torch.Tensor:
    """ESS of each dim from (dim, chains, n) with Geyer's initial monotone sequence.

    Multi-chain autocorrelation rho_t = 1 - (W - mean_c acov_c[t]) / var_plus
    (Eqs. 10-11 of Vehtari et al.; W uses the unbiased chain variance and
    var_plus = W (n-1)/n + B/n), truncated where the sum of an even-odd pair of
    lags first turns non-positive, pair sums made monotone, then
    ESS = chains * n / tau with tau = -1 + 2 sum rho_t (Eq. 12), bounded below
    by 1 / log10(chains * n) as Stan and ArviZ do.
    """
    dim, chains, n = x.shape
    total = chains * n
    acov = _autocovariance(x).mean(1)  # (dim, n): averaged over chains
    within = acov[:, 0] * n / (n - 1.0)
    var_plus = within * (n - 1.0) / n
    if chains > 1:
        var_plus = var_plus + x.mean(-1).var(dim=1, unbiased=True)
    rho = 1.0 - (within[:, None] - acov) / var_plus[:, None]
    rho[:, 0] = 1.0

    # Pair k = (rho_2k, rho_2k+1); Geyer's positive sequence scans k = 1..k_max
    # (the bound keeps the last pair inside the lags that were estimated).
    k_max = max((n - 3) // 2, 0)
    pairs = rho[:, 0:2 * k_max + 2:2] + rho[:, 1:2 * k_max + 2:2]  # (dim, k_max + 1)
    stop = pairs <= 0.0
    stop[:, k_max] = True
    k_stop = stop.to(torch.int8).argmax(dim=1)  # first non-positive pair, or k_max
    # Initial monotone sequence: each pair sum at most the previous one.
    monotone = pairs.cummin(dim=1).values
    lag_pairs = torch.arange(k_max + 1, device=x.device)
    body = torch.where(lag_pairs[None, :] < k_stop[:, None], monotone, 0.0).sum(1)
    # The even lag of the stopping pair still counts when it is positive (or the
    # scan ran out of lags with the pair still positive).
    rho_even = rho.gather(1, (2 * k_stop)[:, None]).squeeze(1)
    pair_stop = pairs.gather(1, k_stop[:, None]).squeeze(1)
    tail = torch.where((pair_stop >= 0.0) | (rho_even > 0.0), rho_even, 0.0)
    tau = (-1.0 + 2.0 * body + tail).clamp_min(1.0 / math.log10(total))
    ess_value = total / tau

    flat = x.flatten(1)
    constant = (flat.amax(1) - flat.amin(1)) < np.finfo(np.float64).resolution
    ess_value = torch.where(constant, torch.full_like(ess_value, float(total)), ess_value)
    return torch.where(torch.isnan(rho).any(1) & ~constant, torch.nan, ess_value)


def _rhat_core(x: torch.Tensor) -> torch.Tensor:
    """Potential scale reduction sqrt(var_plus / W) of (dim, chains, n) -> (dim,) (Eq. 4)."""
    n = x.shape[-1]
    between = n * x.mean(-1).var(dim=1, unbiased=True)
    within = x.var(dim=-1, unbiased=True).mean(1)
    return torch.sqrt((between / within + n - 1.0) / n)


# ---------------------------------------------------------------------------
# Public API


def ess(draws, kind: str = "bulk"):
    """Effective sample size of each dimension.

    Args:
        draws: ``(num_samples, chains, dim)``, torch tensor or numpy array,
            at least 4 samples per chain.
        kind: ``"bulk"`` — split chains, rank-normalized (Vehtari et al. 2021,
            Sec. 4.2), the default for the reliability of means and medians;
            ``"tail"`` — the smaller ESS of the split indicator chains
            ``I(x <= q_0.05)`` and ``I(x <= q_0.95)`` (Sec. 4.3);
            ``"mean"`` — the basic split-chain ESS of the raw draws, the one the
            Monte Carlo standard error of a mean uses.
    Returns:
        ``(dim,)``, same kind as ``draws`` (float64). NaN where a dim has a
        non-finite draw; ``num_samples * chains`` where a dim is constant.
    """
    x, is_numpy = _as_draws(draws)
    x, bad = _finite_rows(x)
    if kind == "bulk":
        value = _ess_core(_z_scale(_split_chains(x)))
    elif kind == "tail":
        values, _ = _sorted_flat(x)
        value = torch.stack([
            _ess_core(_split_chains((x <= _quantile_sorted(values, p)[:, None, None]).to(x.dtype)))
            for p in _TAIL_PROBS
        ]).amin(0)
    elif kind == "mean":
        value = _ess_core(_split_chains(x))
    else:
        raise ValueError(f"kind must be 'bulk', 'tail' or 'mean', got {kind!r}")
    return _output(torch.where(bad, torch.nan, value), is_numpy)


def rhat(draws):
    """Rank-normalized split R-hat of each dimension (Vehtari et al. 2021, Sec. 4.1).

    The larger of the bulk R-hat (split chains, rank-normalized) and the tail
    R-hat (the same on ``|x - median|``, "folded"). Values above 1.01 signal
    chains that have not mixed.

    Args:
        draws: ``(num_samples, chains, dim)``, at least 4 samples per chain.
            With one chain the two halves are compared with each other (ArviZ
            returns NaN there; Stan's split R-hat is defined).
    Returns:
        ``(dim,)``, same kind as ``draws``; NaN where a dim has a non-finite draw.
    """
    x, is_numpy = _as_draws(draws)
    x, bad = _finite_rows(x)
    split = _split_chains(x)
    values, _ = _sorted_flat(split)
    folded = (split - _median_sorted(values)[:, None, None]).abs()
    value = torch.maximum(_rhat_core(_z_scale(split)), _rhat_core(_z_scale(folded)))
    return _output(torch.where(bad, torch.nan, value), is_numpy)


def mcse_mean(draws):
    """Monte Carlo standard error of the posterior mean of each dimension.

    ``sd / sqrt(ESS_mean)``: the sample standard deviation of all draws
    (ddof 1) over the basic split-chain ESS of the raw draws (``ess(kind="mean")``).

    Args:
        draws: ``(num_samples, chains, dim)``.
    Returns:
        ``(dim,)``, same kind as ``draws``.
    """
    x, is_numpy = _as_draws(draws)
    x, bad = _finite_rows(x)
    sd = x.flatten(1).std(dim=1, unbiased=True)
    value = sd / torch.sqrt(_ess_core(_split_chains(x)))
    return _output(torch.where(bad, torch.nan, value), is_numpy)


def acceptance_rate(accept_prob, per_chain: bool = False):
    """Mean Metropolis acceptance probability.

    Args:
        accept_prob: ``(num_steps, chains)`` (or ``(num_steps,)``) per-step
            acceptance probabilities, as in a kernel's ``info.accept_prob``.
        per_chain: return one rate per chain instead of the overall mean.
    Returns:
        A float, or ``(chains,)`` of the input's kind when ``per_chain``.
    """
    is_numpy = not isinstance(accept_prob, torch.Tensor)
    a = torch.as_tensor(np.asarray(accept_prob) if is_numpy else accept_prob).to(torch.float64)
    if a.ndim not in (1, 2) or a.shape[0] == 0:
        raise ValueError(f"accept_prob must have shape (num_steps, chains), got {tuple(a.shape)}")
    if per_chain:
        return _output(a.reshape(a.shape[0], -1).mean(0), is_numpy)
    return float(a.mean())


def divergence_count(divergent, per_chain: bool = False):
    """Number of divergent transitions.

    Args:
        divergent: ``(num_steps, chains)`` booleans, as in a kernel's ``info.divergent``.
        per_chain: return one count per chain instead of the total.
    Returns:
        An int, or ``(chains,)`` int64 of the input's kind when ``per_chain``.
    """
    is_numpy = not isinstance(divergent, torch.Tensor)
    d = torch.as_tensor(np.asarray(divergent) if is_numpy else divergent)
    if d.ndim not in (1, 2):
        raise ValueError(f"divergent must have shape (num_steps, chains), got {tuple(d.shape)}")
    d = d.to(torch.bool)
    if per_chain:
        return _output(d.reshape(d.shape[0], -1).sum(0), is_numpy)
    return int(d.sum())


def summary(draws) -> dict:
    """Mean, sd, MCSE of the mean, bulk and tail ESS and R-hat of each dimension.

    Args:
        draws: ``(num_samples, chains, dim)``.
    Returns:
        dict of ``(dim,)`` arrays (same kind as ``draws``) with keys ``mean``,
        ``sd``, ``mcse_mean``, ``ess_bulk``, ``ess_tail``, ``rhat``.
    """
    x, is_numpy = _as_draws(draws)
    flat = x.flatten(1)
    return {
        "mean": _output(flat.mean(1), is_numpy),
        "sd": _output(flat.std(dim=1, unbiased=True), is_numpy),
        "mcse_mean": mcse_mean(draws),
        "ess_bulk": ess(draws, "bulk"),
        "ess_tail": ess(draws, "tail"),
        "rhat": rhat(draws),
    }
