"""Monte Carlo standard errors for tests, from many independent chains.

With C independent chains, the chain averages of f(x) are i.i.d., so the
standard error of their mean is std(chain averages) / sqrt(C) whatever the
within-chain autocorrelation. Tests compare |estimate - truth| with k of these.
"""

import torch


def chain_mean_and_se(values: torch.Tensor):
    """values: (num_samples, chains, ...) -> (mean, standard error), each (...)."""
    per_chain = values.mean(0)
    c = per_chain.shape[0]
    return per_chain.mean(0), per_chain.std(0) / c ** 0.5


def z_scores(samples: torch.Tensor, mean: torch.Tensor, var: torch.Tensor):
    """z-scores of the first and second central moments against the truth.

    samples: (num_samples, chains, dim); mean, var: (dim,). Returns two (dim,)
    tensors: (x̄ - mean) / se and (mean of (x - mean)^2 - var) / se.
    """
    mean, var = mean.to(samples), var.to(samples)
    m, se_m = chain_mean_and_se(samples)
    v, se_v = chain_mean_and_se((samples - mean) ** 2)
    return (m - mean) / se_m, (v - var) / se_v
