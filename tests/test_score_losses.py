"""Denoising and sliced score matching at the exact score reach their closed-form minimum.

Gaussian data N(m, C) in D = 3 dimensions: the noised marginal is
N(alpha m, alpha^2 C + sigma^2 I), so E||grad log p_t||^2 = tr((alpha^2 C + sigma^2 I)^{-1})
and both minima are closed forms (``losses.py``'s docstring). The Monte Carlo loss
at the exact score must lie within 4 standard errors of them, and a score off by
30% must not.
"""

import math

import pytest
import torch

from diffusion_course.models.diffusion import GaussianMixture
from diffusion_course.models.score import VESDE, VPSDE, dsm_loss, sample_times, ssm_loss

D = 3
_g = torch.Generator().manual_seed(0)
_A = torch.randn(D, D, generator=_g, dtype=torch.float64)
COV = _A @ _A.T / D + 0.2 * torch.eye(D, dtype=torch.float64)
GAUSS = GaussianMixture(torch.ones(1), torch.randn(1, D, generator=_g, dtype=torch.float64),
                        COV[None])
EVALS = torch.linalg.eigvalsh(COV)


def _closed(sde, kind, weighting, levels):
    if levels:
        t = sde.t_min + (1 - sde.t_min) * torch.arange(levels, dtype=torch.float64) / (levels - 1)
    else:                                       # midpoint rule on [t_min, 1], 1e5 points
        t = sde.t_min + (1 - sde.t_min) * (torch.arange(100000, dtype=torch.float64) + 0.5) / 1e5
    a2, s2 = sde.alpha(t) ** 2, sde.sigma2(t)
    trace = (1 / (a2[:, None] * EVALS + s2[:, None])).sum(1)
    lam = s2 if weighting == "sigma2" else sde.g2(t)
    per_t = 0.5 * lam / s2 * (D - s2 * trace) if kind == "dsm" else -0.5 * lam * trace  # SSM, SSM-VR
    return float(per_t.mean())


def _x0(n, seed=0):
    return GAUSS.sample(n, torch.Generator().manual_seed(seed))


def _loss(kind, score, sde, weighting, levels, seed, n=20000):
    x = _x0(n, seed=seed)
    g = torch.Generator().manual_seed(10**6 + seed)   # a stream apart from the data's
    if kind == "dsm":
        return dsm_loss(score, x, sde, levels=levels, weighting=weighting, generator=g).detach()
    return ssm_loss(score, x, sde, levels=levels, weighting=weighting, generator=g,
                    create_graph=False, variance_reduction=kind == "ssm_vr").detach()


@pytest.mark.parametrize("sde", [VESDE(0.01, 10.0), VPSDE()], ids=["ve", "vp"])
@pytest.mark.parametrize("kind", ["dsm", "ssm", "ssm_vr"])
@pytest.mark.parametrize("weighting,levels", [("sigma2", 0), ("sigma2", 10), ("likelihood", 0)])
def test_loss_at_the_exact_score_is_the_closed_form_minimum(sde, kind, weighting, levels):
    exact = lambda x, t: GAUSS.noised_score(x, sde.alpha(t.double()), sde.sigma(t.double()))
    loss = _loss(kind, exact, sde, weighting, levels, seed=10)
    se = float(loss.std()) / math.sqrt(len(loss))
    closed = _closed(sde, kind, weighting, levels)
    assert abs(float(loss.mean()) - closed) < 4 * se, (float(loss.mean()), closed, se)
    if weighting == "sigma2":
        # The planted bug: a score 30% too large is detected. Both losses are minimised
        # exactly at the true score, with excess 0.5 * 0.09 E[lambda ||s||^2]; on the same
        # data, noise and projections (paired) the excess exceeds 4 of its standard errors.
        off = _loss(kind, lambda x, t: 1.3 * exact(x, t), sde, weighting, levels, seed=10)
        excess = off - loss
        assert float(excess.mean()) > 4 * float(excess.std()) / math.sqrt(len(excess))


def test_training_times_lie_on_the_levels_or_the_interval():
    sde = VESDE(0.01, 10.0)
    t = sample_times(sde, 5000, levels=4, generator=torch.Generator().manual_seed(0))
    levels = sde.t_min + (1 - sde.t_min) * torch.arange(4, dtype=torch.float64) / 3
    torch.testing.assert_close(t.unique(), levels)
    t = sample_times(sde, 5000, generator=torch.Generator().manual_seed(0))
    assert float(t.min()) >= sde.t_min and float(t.max()) <= 1.0


@pytest.mark.parametrize("call,match", [
    (lambda s, x: dsm_loss(lambda a, t: a, x, s, weighting="uniform"), "weighting"),
    (lambda s, x: dsm_loss(lambda a, t: a, x, s, levels=1), "levels"),
    (lambda s, x: ssm_loss(lambda a, t: a, x, s, projection="sphere"), "projection"),
    (lambda s, x: ssm_loss(lambda a, t: a, x, s, num_projections=0), "num_projections"),
])
def test_bad_loss_arguments_name_themselves(call, match):
    with pytest.raises(ValueError, match=match):
        call(VESDE(), torch.zeros(4, 2))
