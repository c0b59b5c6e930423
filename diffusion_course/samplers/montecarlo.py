"""Monte Carlo integration and importance sampling: the estimators every sampler feeds.

``E_p[f] ~ (1/N) sum f(x_i)`` with ``x_i ~ p`` has standard error
``std(f) / sqrt(N)``, whatever the dimension: the N^(-1/2) rate the course
sets against quadrature (Sec. 2.2). Drawing from ``q`` instead and weighting by
``w = p / q`` keeps the estimate unbiased; when ``p`` is known only up to a
constant, the weights are normalised over the sample (self-normalised
importance sampling, consistent but biased at finite N). The renderer's pixel
estimates and the IWAE bound are instances of these three lines.
"""

from __future__ import annotations

import torch


def mc_estimate(values: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The Monte Carlo mean and its standard error over the draws.

    Args:
        values: ``(N, ...)``, ``f(x_i)`` for ``N`` independent draws.
    Returns:
        ``(estimate, stderr)``, each ``(...)``: the sample mean and the sample
        standard deviation (``N - 1`` denominator) over ``sqrt(N)``.
    """
    n = values.shape[0]
    if n < 2:
        raise ValueError(f"values: need at least 2 draws for a standard error, got {n}")
    ### BEGIN SOLUTION mc.1
    estimate = values.mean(0)
    stderr = values.std(0) / n ** 0.5
    ### END SOLUTION
    #: # TODO(mc.1): the sample mean, and the standard error std / sqrt(N).
    #: raise NotImplementedError("mc.1")
    return estimate, stderr


def importance_estimate(values: torch.Tensor, log_p: torch.Tensor, log_q: torch.Tensor):
    """Importance sampling of ``E_p[f]`` from draws of ``q``: the mean of ``f w``, ``w = p / q``.

    Args:
        values: ``(N, ...)`` ``f(x_i)``; log_p, log_q: ``(N,)`` normalised
            log-densities of the target and the proposal at ``x_i ~ q``.
    Returns:
        ``(estimate, stderr)`` of ``mc_estimate`` on ``f w``, each ``(...)``.
    """
    ### BEGIN SOLUTION mc.2
    w = torch.exp(log_p - log_q)
    fw = values * w.reshape(w.shape + (1,) * (values.dim() - 1))
    ### END SOLUTION
    #: # TODO(mc.2): weight each f(x_i) by p(x_i) / q(x_i), from the log-densities.
    #: raise NotImplementedError("mc.2")
    return mc_estimate(fw)


def self_normalized_estimate(values: torch.Tensor, log_w: torch.Tensor) -> torch.Tensor:
    """Self-normalised importance sampling: ``sum w_i f_i / sum w_i``, for unnormalised ``w``.

    Args:
        values: ``(N, ...)``; log_w: ``(N,)`` log weights known up to a constant
            (``log p~ - log q``).
    Returns:
        ``(...)``. Computed with a softmax, so weights of any scale neither
        overflow nor underflow.
    """
    ### BEGIN SOLUTION mc.3
    weights = torch.softmax(log_w, dim=0)
    return (weights.reshape(weights.shape + (1,) * (values.dim() - 1)) * values).sum(0)
    ### END SOLUTION
    #: # TODO(mc.3): normalise the weights over the sample (stably), then average f with them.
    #: raise NotImplementedError("mc.3")


__all__ = ["mc_estimate", "importance_estimate", "self_normalized_estimate"]
