"""The loss every stochastic-gradient sampler here is handed: L~, the minibatch
estimate of the full-data negative log posterior (the project's SGLD convention)."""

from __future__ import annotations

import torch


def minibatch_loss(log_likelihood: torch.Tensor, log_prior: torch.Tensor,
                   num_data: int) -> torch.Tensor:
    """``L~(theta) = -log p(theta) - (N / n) sum_batch log p(x_i | theta)``.

    The ``N / n`` factor makes ``L~`` an unbiased estimate of the full-data
    negative log posterior ``-log p(theta) - sum_{i=1}^N log p(x_i | theta)``
    when the ``n`` batch indices are drawn uniformly (with or without
    replacement), so its gradient is an unbiased estimate of the full
    gradient — what SGLD's noise analysis assumes (Welling & Teh 2011, Eq. 4).

    Args:
        log_likelihood: per-example ``log p(x_i | theta)``, shape ``(..., n)``;
            leading dimensions index parallel chains.
        log_prior: ``log p(theta)``, shape ``()`` or ``(...)``, broadcastable
            to the leading dimensions.
        num_data: ``N``, the size of the full data set.
    Returns:
        ``L~``, shape ``(...)`` (a scalar for one chain). For parallel chains
        call ``backward`` on ``.sum()``: the chains do not interact.
    """
    if isinstance(num_data, bool) or int(num_data) != num_data or num_data < 1:
        raise ValueError(f"num_data must be a positive integer, got {num_data!r}")
    if log_likelihood.dim() == 0 or log_likelihood.shape[-1] == 0:
        raise ValueError("log_likelihood must have a last dimension of n >= 1 examples, got "
                         f"shape {tuple(log_likelihood.shape)}")
    n = log_likelihood.shape[-1]
    ### BEGIN SOLUTION sgld.1
    return -log_prior - (float(num_data) / n) * log_likelihood.sum(-1)
    ### END SOLUTION
    #: # TODO(sgld.1): minus the log prior minus the minibatch log-likelihood scaled up to N points.
    #: raise NotImplementedError("sgld.1")


__all__ = ["minibatch_loss"]
