"""Replica exchange: exact swap probabilities, mode weights of multimodal
targets within Monte Carlo error, converged R-hat, an adapted ladder with
equal swap rates, and a clear refusal for score-only targets.

Mode weights: each chain's fraction of draws nearest to mode k; the chains
are independent, so the spread of those fractions over C chains gives the
standard error of their mean whatever the autocorrelation. Each weight must
lie within 3 standard errors of the exact one (the issue's criterion; with
8 correlated fractions a false alarm has probability ~2%, checked over seeds).
"""


import pytest
import torch
from sampler_runs import start_points

from diffusion_course.samplers import MALA, RandomWalkMH, ULA, sample
from diffusion_course.samplers.diagnostics import rhat
from diffusion_course.samplers.targets import Gaussian, GaussianMixture
from diffusion_course.samplers.tempering import (ReplicaExchange, equal_rejection_ladder,
                                                 tempered)


def _mode_weights(draws, means):
    """(n, C, d) draws -> per-chain fractions (C, K) of draws nearest each mean."""
    label = (draws.unsqueeze(-2) - means.to(draws)).pow(2).sum(-1).argmin(-1)
    return torch.stack([(label == k).to(draws).mean(0) for k in range(means.shape[0])], -1)


def _check_weights(res, target, k=3.0):
    frac = _mode_weights(res.samples, target.means)
    m, se = frac.mean(0), frac.std(0) / frac.shape[0] ** 0.5
    z = (m - target.weights) / se
    assert z.abs().max() < k, z
    assert rhat(res.samples).max() < 1.01


def test_swap_probability_is_the_exact_metropolis_ratio():
    """Two temperatures, one chain per case: min(1, exp((b0 - b1)(log p(x1) - log p(x0))))."""
    target = Gaussian([0.0], [[1.0]])
    kernel = ReplicaExchange(RandomWalkMH(1e-9), betas=[1.0, 0.25])
    x = torch.tensor([[0.5], [2.0], [-3.0]], dtype=torch.float64)
    state = kernel.init(x, target)
    hot = torch.tensor([[1.5], [0.1], [1.0]], dtype=torch.float64)
    rep = state.replicas
    rows = torch.cat([x, hot])
    lp = target.log_prob(rows)
    state = kernel._wrap(type(rep)(x=rows, log_prob=lp * torch.tensor([1, 1, 1, .25, .25, .25]).double()),
                         lp, 3, 0)
    _, prob = kernel._swap(state, 3, torch.Generator().manual_seed(0))
    lp0, lp1 = lp[:3], lp[3:]
    expected = torch.exp(torch.clamp((1.0 - 0.25) * (lp1 - lp0), max=0.0))
    assert torch.allclose(prob[0], expected, atol=1e-12)


def test_an_accepted_swap_moves_states_and_rescales_their_cache():
    target = Gaussian([0.0], [[1.0]])
    kernel = ReplicaExchange(MALA(1e-9), betas=[1.0, 0.5])
    state = kernel.init(torch.tensor([[3.0]], dtype=torch.float64), target)
    rows = torch.tensor([[3.0], [0.0]], dtype=torch.float64)  # the hot replica sits at the mode
    b = torch.tensor([1.0, 0.5], dtype=torch.float64)
    lp, s = target.log_prob(rows), -rows
    state = kernel._wrap(type(state.replicas)(x=rows, log_prob=b * lp, score=b[:, None] * s), lp, 1, 0)
    new, prob = kernel._swap(state, 1, torch.Generator().manual_seed(0))
    assert prob.item() == 1.0  # (1 - 0.5)(log p(0) - log p(3)) > 0
    assert new.x.item() == 0.0 and new.replicas.x[1].item() == 3.0
    assert torch.allclose(new.replicas.log_prob, b * target.log_prob(new.replicas.x))
    assert torch.allclose(new.replicas.score, -b[:, None] * new.replicas.x)


def test_equal_rejection_ladder_equalises_a_known_barrier():
    """Rejections (0.6, 0.2, 0.2) on betas (1, .5, .25, .125): Lambda = 0 .2 .4 1.0 from the hot
    end; equal thirds put the new points at Lambda = 1/3 and 2/3."""
    betas = torch.tensor([1.0, 0.5, 0.25, 0.125], dtype=torch.float64)
    new = equal_rejection_ladder(betas, torch.tensor([0.6, 0.2, 0.2], dtype=torch.float64))
    # ascending: b = .125 .25 .5 1, Lambda = 0 .2 .4 1; 1/3 -> .25 + (.133/.2) .25; 2/3 -> .5 + (.267/.6) .5
    expected = torch.tensor([1.0, 0.5 + 0.5 * (2 / 3 - 0.4) / 0.6, 0.25 + 0.25 * (1 / 3 - 0.2) / 0.2, 0.125],
                            dtype=torch.float64)
    assert torch.allclose(new, expected)


def test_ring_of_eight_modes_has_equal_weights():
    ring = GaussianMixture.ring()
    res = sample(ReplicaExchange(RandomWalkMH(0.5), 6, 20.0), ring, start_points(32, 2, seed=1), 1000,
                 warmup=500, seed=2)
    _check_weights(res, ring)
    swap = res.extra["swap_prob"].mean(0)
    assert swap.shape == (5,) and (swap.max() - swap.min()) < 0.1  # the ladder equalised them
    assert res.extra["trajectory"]["betas"][0] == 1.0


def test_two_modes_ten_sd_apart_with_unequal_weights():
    """N((-5, 0), I) and N((5, 0), I) with weights 0.3 / 0.7: the density between them is
    e^-12.5 of the peaks, so plain MALA never crosses; the ladder up to T = 50 flattens it."""
    mix = GaussianMixture([[-5.0, 0.0], [5.0, 0.0]], torch.eye(2).expand(2, 2, 2), [0.3, 0.7])
    res = sample(ReplicaExchange(MALA(0.5), 8, 50.0), mix, start_points(32, 2, seed=3), 1000, warmup=500,
                 seed=4)
    _check_weights(res, mix)
    plain = sample(MALA(0.5), mix, start_points(32, 2, seed=3), 300, warmup=200, seed=4, diagnose_run=False)
    assert rhat(plain.samples).max() > 1.1  # what tempering fixes


def test_score_only_targets_are_refused_with_the_reason():
    class ScoreOnly:
        def grad_log_prob(self, x):
            return -x

    with pytest.raises(ValueError, match="line integral"):
        ReplicaExchange(ULA(0.1), 4, 10.0).init(torch.zeros(4, 2, dtype=torch.float64), ScoreOnly())
    # ... while the tempered score itself is available (ULA at one temperature).
    x = torch.ones(3, 2, dtype=torch.float64)
    assert torch.allclose(tempered(ScoreOnly(), 0.25).grad_log_prob(x), -0.25 * x)
    assert not hasattr(tempered(ScoreOnly(), 0.25), "log_prob")
