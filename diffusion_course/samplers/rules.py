"""Update rules, written once: pure functions that take their noise as input.

Every Langevin step, Metropolis test and leapfrog step in the project comes
from here (the leapfrog lives in ``integrators.py`` beside the other
integrators). Kernels draw the random numbers; these functions only compute,
so they can be tested exactly with injected noise and reused by the SGLD
optimizer, the EBM's negative sampler, the score models and the renderer.
"""

from __future__ import annotations

import math

import torch

# ---------------------------------------------------------------------------
# Langevin dynamics


def langevin_update(x: torch.Tensor, score: torch.Tensor, step_size, noise: torch.Tensor):
    """One unadjusted Langevin (Euler–Maruyama) step of dx = grad log p dt + sqrt(2) dW.

    ``x' = x + h * score + sqrt(2h) * noise`` with ``noise ~ N(0, I)``.

    Args:
        x, score, noise: ``(chains, dim)`` (any matching shapes broadcast).
        step_size: ``h``, a float or a tensor broadcastable to ``x``
            (e.g. ``(chains, 1)`` for one step size per chain).
    Returns:
        ``(chains, dim)``.
    """
    ### BEGIN SOLUTION langevin.1
    return x + step_size * score + (2.0 * step_size) ** 0.5 * noise
    ### END SOLUTION
    #: # TODO(langevin.1): move by h along the score, then add sqrt(2h) Gaussian noise.
    #: raise NotImplementedError("langevin.1")


def langevin_log_density(x_to: torch.Tensor, x_from: torch.Tensor, score_from: torch.Tensor,
                         step_size) -> torch.Tensor:
    """log q(x_to | x_from) of the Langevin proposal N(x_from + h*score_from, 2h I).

    Up to the constant that cancels in the MALA ratio (it depends only on ``h``).

    Args:
        x_to, x_from, score_from: ``(chains, dim)``.
        step_size: float, or a tensor broadcastable to ``x`` (``(chains, 1)``:
            one step per chain; ``(dim,)``: one per coordinate).
    Returns:
        ``(chains,)``.
    """
    ### BEGIN SOLUTION langevin.2
    diff = x_to - x_from - step_size * score_from
    return (diff * diff / (-4.0 * step_size)).sum(-1)
    ### END SOLUTION
    #: # TODO(langevin.2): the Gaussian log-density of the Langevin proposal, without its constant.
    #: raise NotImplementedError("langevin.2")


def tempered_langevin_update(x: torch.Tensor, score: torch.Tensor, tau, temperature,
                             noise: torch.Tensor) -> torch.Tensor:
    """The course's tempered Langevin step: ``x + (tau^2 / 2T) * score + tau * noise``.

    At temperature ``T`` this is ``langevin_update`` on the tempered density
    p^(1/T) with step ``h = tau^2 / 2`` — the same rule, not a second one.

    Args:
        x, score, noise: ``(chains, dim)``; tau, temperature: floats or tensors.
    Returns:
        ``(chains, dim)``.
    """
    ### BEGIN SOLUTION annealed.1
    return langevin_update(x, score / temperature, 0.5 * tau * tau, noise)
    ### END SOLUTION
    #: # TODO(annealed.1): langevin_update on the score of p^(1/T), with step h = tau^2 / 2.
    #: raise NotImplementedError("annealed.1")


# ---------------------------------------------------------------------------
# Metropolis–Hastings


def metropolis_log_ratio(log_prob_new: torch.Tensor, log_prob_old: torch.Tensor,
                         log_q_backward=None, log_q_forward=None) -> torch.Tensor:
    """log of the Metropolis–Hastings ratio, with non-finite proposals mapped to -inf.

    ``log a = log p(x') - log p(x) + log q(x | x') - log q(x' | x)``; the two
    proposal terms are omitted for a symmetric proposal.

    Args:
        all: ``(chains,)``.
    Returns:
        ``(chains,)``, ``-inf`` wherever the ratio is NaN or ``+inf``: with the
        chains' own ``log_prob_old`` finite (kernels check it at ``init`` and
        accept only finite proposals), that is wherever the proposal's
        log-density is not finite or its proposal density underflowed. Such
        proposals are always rejected.
    """
    ### BEGIN SOLUTION mh.1
    log_ratio = log_prob_new - log_prob_old
    if log_q_backward is not None:
        log_ratio = log_ratio + log_q_backward - log_q_forward
    ### END SOLUTION
    #: # TODO(mh.1): the log acceptance ratio, with the Hastings term when q is given.
    #: raise NotImplementedError("mh.1")
    # One op, not six: on cheap targets the test's own cost is a visible share of a step.
    return torch.nan_to_num(log_ratio, nan=-math.inf, posinf=-math.inf, neginf=-math.inf)


def metropolis_accept(log_ratio: torch.Tensor, log_uniform: torch.Tensor):
    """Accept where ``log u < log a``; return ``(accepted, accept_prob)``.

    Args:
        log_ratio: ``(chains,)`` from ``metropolis_log_ratio``.
        log_uniform: ``(chains,)``, ``log`` of U(0, 1) draws.
    Returns:
        accepted: bool ``(chains,)``; accept_prob: ``min(1, exp(log a))``, ``(chains,)``.
    """
    ### BEGIN SOLUTION mh.2
    accepted = log_uniform < log_ratio
    accept_prob = torch.exp(torch.clamp(log_ratio, max=0.0))
    ### END SOLUTION
    #: # TODO(mh.2): accept when log u < log a; the probability is min(1, a).
    #: raise NotImplementedError("mh.2")
    return accepted, accept_prob


def select(accepted: torch.Tensor, new: torch.Tensor, old: torch.Tensor) -> torch.Tensor:
    """Per-chain choice: ``new`` where accepted else ``old``.

    Args:
        accepted: bool ``(chains,)``; new, old: ``(chains, ...)``.
    """
    mask = accepted
    for _ in range(new.dim() - accepted.dim()):
        mask = mask.unsqueeze(-1)  # a third of reshape's cost on small batches
    return torch.where(mask, new, old)


__all__ = [
    "langevin_update",
    "langevin_log_density",
    "tempered_langevin_update",
    "metropolis_log_ratio",
    "metropolis_accept",
    "select",
]


# ---------------------------------------------------------------------------
# The predictor-corrector's Langevin step size


def snr_step_size(score: torch.Tensor, noise: torch.Tensor, snr, alpha=1.0) -> torch.Tensor:
    """Langevin corrector step from a signal-to-noise ratio (Song et al. 2021, Alg. 4-5).

    ``h = 2 alpha (snr ||z|| / ||score||)^2``, chosen so that the drift and the
    noise of the step keep a fixed ratio, ``||h score|| / ||sqrt(2h) z|| = snr
    sqrt(alpha)``, whatever the score's scale. Used as
    ``langevin_update(x, score, h, z)``. The norms are per-chain norms averaged
    over the chains (as in the paper's released code, not per chain as Alg. 4
    reads): a chain sitting where its score nearly vanishes (between modes)
    would otherwise get an unbounded step. Where every score is zero the step is 0.

    Args:
        score, noise: ``(chains, ...)``; snr: float >= 0; alpha: float.
    Returns:
        a 0-dim tensor ``h``.
    """
    if snr < 0:
        raise ValueError(f"snr: must be >= 0, got {snr}")
    ### BEGIN SOLUTION score.2
    g = score.reshape(score.shape[0], -1).norm(dim=1).mean()
    z = noise.reshape(noise.shape[0], -1).norm(dim=1).mean()
    if not g > 0:
        return torch.zeros((), dtype=score.dtype, device=score.device)
    return 2.0 * alpha * (snr * z / g) ** 2
    ### END SOLUTION
    #: # TODO(score.2): mean per-chain norms of score and noise, then h = 2 alpha (snr ||z|| / ||score||)^2
    #: # (0 where every score is zero).
    #: raise NotImplementedError("score.2")


__all__ += ["snr_step_size"]
