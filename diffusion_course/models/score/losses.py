"""Score matching without sampling: denoising (DSM) and sliced (SSM) score matching.

A score network ``score(x_t, t)`` is trained on noised data
``x_t = alpha_t x_0 + sigma_t z`` of an SDE (``sde.py``), at times drawn either
from ``L`` fixed levels (``sample_times``; NCSN's noise levels on the VE
SDE, Song & Ermon 2019) or uniformly on ``[t_min, 1]`` (continuous time, Song et
al. 2021). Both losses are returned per example, shape ``(batch,)``, with the
factor 1/2 of the papers.

* ``dsm_loss``: ``1/2 lambda(t) ||score(x_t, t) + z / sigma_t||^2`` (Vincent 2011;
  Song & Ermon 2019 Eq. 2) with ``lambda = sigma^2`` (NCSN's weighting, which makes
  every level's term O(1): ``1/2 ||sigma score + z||^2``), or the likelihood
  weighting ``lambda = g(t)^2`` (Song et al. 2021b, Thm. 1: then the loss over
  continuous t bounds the KL to the data up to the prior term).
* ``ssm_loss``: ``lambda(t) [v^T (d score / dx) v + 1/2 (v^T score)^2]`` at the
  noised point, with ``v`` Rademacher or Gaussian (Song et al. 2019, Eq. 8): the
  score of ``p_t`` itself is matched, no conditional target needed; ``v^T J v``
  costs one extra reverse-mode pass per projection.

At the exact score both losses reach a closed-form minimum (the tests check it):
DSM ``1/2 lambda/sigma^2 (D - sigma^2 E||grad log p_t||^2)`` and SSM
``-1/2 lambda E||grad log p_t||^2`` per time, which for Gaussian data with
covariance ``C`` is ``tr((alpha^2 C + sigma^2 I)^{-1})`` in place of the expectation.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from diffusion_course.models.parameterisation import expand

__all__ = ["sample_times", "dsm_loss", "ssm_loss", "WEIGHTINGS", "PROJECTIONS"]

WEIGHTINGS = ("sigma2", "likelihood")
PROJECTIONS = ("rademacher", "gaussian")

# ---------------------------------------------------------------------------
# Helpers


def _sum_dims(x: torch.Tensor) -> torch.Tensor:
    return x.reshape(x.shape[0], -1).sum(1)


def sample_times(sde, n: int, levels: int = 0, t_min: float | None = None,
                 generator: torch.Generator | None = None, device=None) -> torch.Tensor:
    """``(n,)`` float64 training times, uniform on ``[t_min, 1]`` (``levels = 0``) or on ``L`` levels.

    The levels are ``t_i = t_min + (1 - t_min) i / (L - 1)``: on the VE SDE (``t_min
    = 1e-5``) NCSN's geometric noise levels from ``sigma_max`` down to ``sigma_min``
    (to a relative 1e-4).
    """
    gdev = generator.device if generator is not None else device
    t_min = sde.t_min if t_min is None else float(t_min)
    if not 0.0 < t_min < 1.0:
        raise ValueError(f"t_min: must lie in (0, 1), got {t_min}")
    if levels:
        if isinstance(levels, bool) or int(levels) != levels or levels < 2:
            raise ValueError(f"levels: must be 0 (continuous) or an integer >= 2, got {levels!r}")
        i = torch.randint(int(levels), (n,), generator=generator, device=gdev)
        return (t_min + (1.0 - t_min) * i.double() / (levels - 1)).to(device)
    u = torch.rand(n, generator=generator, dtype=torch.float64, device=gdev)
    return (t_min + (1.0 - t_min) * u).to(device)


def _weight(sde, t, weighting: str) -> torch.Tensor:
    if weighting not in WEIGHTINGS:
        raise ValueError(f"weighting: must be one of {WEIGHTINGS}, got {weighting!r}")
    return sde.sigma2(t) if weighting == "sigma2" else sde.g2(t)


def _noised(sde, x0, t, generator):
    gdev = generator.device if generator is not None else x0.device
    z = torch.randn(x0.shape, generator=generator, dtype=x0.dtype, device=gdev).to(x0.device)
    mean, std = sde.marginal(x0, t)
    return mean + expand(std, x0) * z, z, std


# ---------------------------------------------------------------------------
# Losses


def dsm_loss(score: Callable, x0: torch.Tensor, sde, *, levels: int = 0,
             weighting: str = "sigma2", t_min: float | None = None,
             generator: torch.Generator | None = None, t: torch.Tensor | None = None
             ) -> torch.Tensor:
    """Denoising score matching, ``(batch, ...) -> (batch,)``.

    ``1/2 lambda(t) ||score(x_t, t) + z / sigma_t||^2``, computed as
    ``1/2 (lambda / sigma^2) ||sigma score + z||^2`` so that small ``sigma`` loses no digits.

    Args:
        score: ``score(x_t (batch, ...), t (batch,)) -> (batch, ...)``, the score itself.
        x0: ``(batch, ...)`` data.
        levels, t_min: where the times come from (``sample_times``); or give ``t``.
        weighting: ``"sigma2"`` or ``"likelihood"`` (``g^2``).
    """
    t = sample_times(sde, x0.shape[0], levels, t_min, generator, x0.device) if t is None else t
    x_t, z, std = _noised(sde, x0, t, generator)
    s = score(x_t, t.to(x0.dtype))
    ### BEGIN SOLUTION score.1
    # The target is grad log q(x_t | x_0) = -z / sigma; times sigma it is -z, O(1) at every level.
    w = (_weight(sde, t, weighting) / sde.sigma2(t)).to(x0.dtype)
    return 0.5 * w * _sum_dims((expand(std, s) * s + z) ** 2)
    ### END SOLUTION
    #: # TODO(score.1): 1/2 lambda ||s + z / sigma||^2 per example, as 1/2 (lambda / sigma^2) ||sigma s + z||^2.
    #: raise NotImplementedError("score.1")


def ssm_loss(score: Callable, x0: torch.Tensor, sde, *, levels: int = 0,
             weighting: str = "sigma2", projection: str = "rademacher", num_projections: int = 1,
             t_min: float | None = None, generator: torch.Generator | None = None,
             t: torch.Tensor | None = None, create_graph: bool = True,
             variance_reduction: bool = False) -> torch.Tensor:
    """Sliced score matching on the noised data, ``(batch, ...) -> (batch,)``.

    ``lambda(t) mean_v [v^T grad_x (v^T score) + 1/2 (v^T score)^2]`` with
    ``num_projections`` draws of ``v`` (``"rademacher"`` or ``"gaussian"``).
    ``variance_reduction`` replaces ``1/2 (v^T score)^2`` by its expectation over
    ``v``, ``1/2 ||score||^2`` (SSM-VR, Song et al. 2019, Eq. 9): same minimum,
    less noise. The graph is kept (``create_graph``) so the loss can be
    differentiated again in the network's parameters.
    """
    if projection not in PROJECTIONS:
        raise ValueError(f"projection: must be one of {PROJECTIONS}, got {projection!r}")
    if isinstance(num_projections, bool) or int(num_projections) != num_projections or num_projections < 1:
        raise ValueError(f"num_projections: must be an integer >= 1, got {num_projections!r}")
    t = sample_times(sde, x0.shape[0], levels, t_min, generator, x0.device) if t is None else t
    x_t, _, _ = _noised(sde, x0, t, generator)
    gdev = generator.device if generator is not None else x0.device
    total = torch.zeros(x0.shape[0], dtype=x0.dtype, device=x0.device)
    with torch.enable_grad():
        x_t = x_t.detach().requires_grad_(True)
        s = score(x_t, t.to(x0.dtype))
        for _ in range(int(num_projections)):
            v = torch.randn(x0.shape, generator=generator, dtype=x0.dtype, device=gdev).to(x0.device)
            if projection == "rademacher":
                v = torch.where(v >= 0, torch.ones_like(v), -torch.ones_like(v))
            vs = _sum_dims(v * s)
            (grad,) = torch.autograd.grad(vs.sum(), x_t, create_graph=create_graph)
            total = total + _sum_dims(grad * v)
            if not variance_reduction:
                total = total + 0.5 * vs * vs
        if variance_reduction:
            total = total + 0.5 * num_projections * _sum_dims(s * s)
    return _weight(sde, t, weighting).to(x0.dtype) * total / int(num_projections)
