"""SGLD on the conjugate Gaussian regression posterior: exact moments at a small step,
and the closed-form inflation of the covariance at a constant step.

Chains are independent (one ``(chains, d)`` parameter, one batch per chain),
so the final states are iid: the standard error of a covariance entry is
``sqrt((S_ii S_jj + S_ij^2) / C)`` and of a mean ``sqrt(S_ii / C)``.
"""

import torch

from diffusion_course.bayes.linreg import (
    exact_posterior,
    make_problem,
    predicted_sgld_cov,
    run_chains,
)

CHAINS = 4000


def _se(S):
    d = S.diagonal()
    return ((d[:, None] * d[None, :] + S * S) / CHAINS).sqrt()


def _exact_init(mean, cov, seed):
    g = torch.Generator().manual_seed(seed)
    return mean + torch.randn(CHAINS, len(mean), generator=g, dtype=mean.dtype) @ torch.linalg.cholesky(cov).T


def test_small_step_sgld_keeps_the_exact_posterior_moments():
    """Started at the exact posterior, 400 steps at eta = 2e-4 (1.2 relaxation times of the
    slowest direction): a wrong drift or noise scale (no N/n factor, sqrt(2 eta) noise)
    moves the covariance by many standard errors in that time."""
    prob = make_problem()
    mean, cov = exact_posterior(prob)
    lr = 2e-4
    # The method's own bias at this step is below one standard error, so exact is the oracle.
    bias = predicted_sgld_cov(prob, lr, batch_size=10) - cov
    assert (bias.abs() < _se(cov)).all()
    _, w = run_chains(prob, CHAINS, lr, 400, batch_size=10, seed=1,
                      init=_exact_init(mean, cov, seed=2))
    assert ((w.mean(0) - mean).abs() < 4 * (cov.diagonal() / CHAINS).sqrt()).all()  # 4 SE
    assert ((torch.cov(w.T) - cov).abs() < 4 * _se(cov)).all()                        # 4 SE


def test_constant_step_inflation_matches_the_closed_form():
    """eta = 0.01, batch 10: the covariance is inflated by ~70% (prediction includes the
    minibatch noise); with the full-batch gradient it is A^-1 (I - eta A / 4)^-1."""
    prob = make_problem()
    mean, cov = exact_posterior(prob)
    lr = 0.01  # relaxation time 2 / (eta lambda_min) = 6.5 steps; 200 steps mix fully
    for batch, seed in ((10, 3), (None, 4)):
        predicted = predicted_sgld_cov(prob, lr, batch_size=batch)
        _, w = run_chains(prob, CHAINS, lr, 200, batch_size=batch, seed=seed,
                          init=_exact_init(mean, cov, seed=seed + 10))
        assert ((torch.cov(w.T) - predicted).abs() < 4 * _se(predicted)).all()     # 4 SE
        assert ((w.mean(0) - mean).abs() < 4 * (predicted.diagonal() / CHAINS).sqrt()).all()
        assert ((predicted - cov).diagonal() > 5 * _se(cov).diagonal()).all()  # visible bias
    precision = torch.linalg.inv(cov)
    ula = torch.linalg.inv(precision - 0.25 * lr * precision @ precision)  # A^-1 (I - eta A/4)^-1
    torch.testing.assert_close(predicted_sgld_cov(prob, lr, None), ula)
    assert (predicted_sgld_cov(prob, lr, 10).diagonal() > 1.3 * ula.diagonal()).all()
