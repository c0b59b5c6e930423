"""Primary sample space: the target density of Metropolis light transport, and Kelemen's mutation.

A camera path is a deterministic function of its primary samples
``u in [0, 1)^D`` (``pathtracer.path_trace``). Its value ``f / p`` has
luminance ``c(u)``; Kelemen et al. (2002) run a Markov chain on ``u`` whose
stationary density is ``c(u) / b`` with ``b = integral of c over [0, 1)^D``,
so that each chain sample, splatted where it lands with weight
``b * value(u) / c(u)``, is an unbiased (ergodic) estimate of the image.

* :class:`PSSTarget` is that density for the core's kernels: ``log_prob(u)``
  is ``log c(u)`` (``-inf`` where the path carries nothing), for ``u`` of
  shape ``(chains, D)``, differentiable through ``path_trace`` where the path
  is (its score comes from torch autograd, for MALA and HMC). ``u`` outside
  ``[0, 1)`` is wrapped (``u - floor(u)``): the target is periodic, which is how
  the gradient kernels handle the boundary. It remembers its last evaluation
  (film point, value, luminance), so that an integrator splats a proposal
  without tracing it twice: every core kernel evaluates its proposal last.
* :class:`KelemenMutation` is the PSSMLT proposal: with probability
  ``p_large`` a *large step* (a fresh uniform ``u``), otherwise a *small step*
  moving every coordinate by Kelemen's exponential perturbation
  (``s2 * exp(-log(s2 / s1) * xi)`` with a random sign) or by a Gaussian, wrapped
  to ``[0, 1)``. Both steps are symmetric on the torus, and so is their mixture,
  so the proposal has no ``log_density``: the Hastings term cancels.

Every coordinate is mutated at every small step. Kelemen mutates lazily (a
coordinate is perturbed only when a path reads it, by the steps it missed);
that saves work in a scalar renderer and has the same distribution, while a
batch of chains reads all ``D`` coordinates of a row anyway.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from .pathtracer import path_dimension, path_trace

__all__ = ["LUMINANCE", "luminance", "wrap_unit", "PSSTarget", "KelemenMutation", "LargeStepRecord"]

# Rec. 709 luminance weights: the scalar c(u) the chains target.
LUMINANCE = (0.2126, 0.7152, 0.0722)


def luminance(rgb: torch.Tensor) -> torch.Tensor:
    """``(N, 3) -> (N,)``: Rec. 709 luminance, the scalar contribution c of a path value."""
    w = torch.tensor(LUMINANCE, dtype=rgb.dtype, device=rgb.device)
    return rgb @ w


def wrap_unit(u: torch.Tensor) -> torch.Tensor:
    """``u - floor(u)`` in ``[0, 1)``, elementwise (any shape), with gradient 1.

    In floating point ``u - floor(u)`` is exactly 1 for tiny negative ``u``;
    that value is mapped to 0 (the same point of the torus).
    """
    w = u - torch.floor(u)
    return torch.where(w >= 1.0, w - 1.0, w)


def _wrap_(y: torch.Tensor) -> torch.Tensor:
    """:func:`wrap_unit` in place, without gradient: ``y`` (any shape, finite) into ``[0, 1)``."""
    y.sub_(torch.floor(y))
    return y.masked_fill_(y >= 1.0, 0.0)


class PSSTarget:
    """The primary-sample-space density ``c(u) / b`` of camera paths (up to ``b``).

    Args:
        scene: a :class:`~.scene.Scene`.
        nee: next-event estimation with MIS in the path (the ``path_mis`` estimator).
        max_depth: path segments (default: the scene's).
        features: override the scene's features.

    Attributes after each ``log_prob`` call (detached): ``last_u (chains, D)``
    (wrapped), ``last_film (chains, 2)``, ``last_value (chains, 3)``,
    ``last_luminance (chains,)`` (the target's ``c``).

    ``film_weight``: ``None`` (the target is the luminance) or a positive
    ``(H * W,)`` tensor; then ``c(u) = lum(value(u)) * film_weight[pixel(u)]``,
    still a deterministic function of ``u``, so every estimate built on ``c``
    (``b = integral of c``, splats ``b value / c``) stays unbiased for any
    positive weight; the weight only moves where the chains spend their time
    (``pssmlt.bootstrap`` sets it).
    """

    def __init__(self, scene, nee: bool = True, max_depth: int | None = None, features=None):
        self.scene, self.nee, self.features = scene, nee, features
        self.max_depth = scene.max_depth if max_depth is None else max_depth
        self.dim = path_dimension(self.max_depth, nee)
        self.last_u = self.last_film = self.last_value = self.last_luminance = None
        self.film_weight = None

    def trace(self, u: torch.Tensor):
        """``u (N, D)`` (wrapped first) -> ``u``, ``film (N, 2)``, ``value (N, 3)``, ``c (N,)``.

        Rows with a non-finite entry (a diverged proposal) carry nothing: value 0
        (they are traced at ``u = 0`` so that no NaN reaches an index).
        """
        if u.dim() != 2 or u.shape[1] != self.dim:
            raise ValueError(f"u: expected shape (chains, {self.dim}), got {tuple(u.shape)}")
        lo, hi = torch.aminmax(u.detach())
        if lo >= 0.0 and hi < 1.0:          # the usual case (NaN fails both): one pass, not five
            film, value = path_trace(self.scene, u, nee=self.nee, max_depth=self.max_depth,
                                     features=self.features)
            return u, film, value, luminance(value)
        finite = torch.isfinite(u).all(-1)
        u = wrap_unit(torch.where(finite[:, None], u, 0.0))
        film, value = path_trace(self.scene, u, nee=self.nee, max_depth=self.max_depth,
                                 features=self.features)
        value = torch.where(finite[:, None], value, 0.0)
        return u, film, value, luminance(value)

    def evaluate(self, u: torch.Tensor):
        """:meth:`trace`, with ``c`` the chains' target: the luminance times the film weight of
        the pixel the path lands in, when :attr:`film_weight` ``(H * W,)`` is set."""
        u, film, value, c = self.trace(u)
        if self.film_weight is not None:
            c = c * self.film_weight.index_select(0, self.scene.camera.pixel_index(film.detach()))
        return u, film, value, c

    def log_prob(self, u: torch.Tensor) -> torch.Tensor:
        """``log c(u)``, ``(chains, D) -> (chains,)``; ``-inf`` where ``c = 0``.

        Where ``c = 0`` the gradient is 0 (never NaN): the log is taken of a
        clamped value, and the discarded branch carries no ``inf``.
        """
        u, film, value, c = self.evaluate(u)
        positive = c > 0
        lp = torch.where(positive, torch.log(torch.where(positive, c, 1.0)), -math.inf)
        self.last_u, self.last_film = u.detach(), film.detach()
        self.last_value, self.last_luminance = value.detach(), c.detach()
        return lp

    def log_prob_and_grad(self, u: torch.Tensor, need_log_prob: bool = True):
        """``(log c(u) (chains,), score (chains, D))``, the score by autograd through the tracer.

        A row whose autograd score is not finite (a path grazing an edge, where
        ``c`` jumps) gets the score 0 there. MALA's and HMC's Metropolis tests stay
        exact with any deterministic drift: MALA's proposal density is evaluated
        with the same drift at both ends, and a leapfrog with any position-only force
        is still a volume-preserving involution (with the momentum flip).
        """
        with torch.enable_grad():
            ur = u.detach().requires_grad_(True)
            lp = self.log_prob(ur)
            (score,) = torch.autograd.grad(lp.sum(), ur)
        score = torch.where(torch.isfinite(score).all(-1, keepdim=True), score, 0.0)
        return lp.detach(), score


@dataclass(frozen=True)
class KelemenMutation:
    """Kelemen et al. (2002)'s mutation of primary samples, a symmetric proposal object.

    Args:
        p_large: probability of a large step (a fresh uniform ``u``), per chain, in [0, 1].
        kind: ``"exponential"`` (Kelemen's perturbation, offsets between ``s1``
            and ``s2`` with density ~ 1/offset) or ``"gaussian"`` (standard
            deviation ``sigma``).
        s1, s2: smallest and largest exponential offsets, ``0 < s1 < s2 <= 0.5``
            (Kelemen's 1/1024 and 1/64).
        sigma: the Gaussian's standard deviation, ``0 < sigma <= 1``.
    """

    p_large: float = 0.3
    kind: str = "exponential"
    s1: float = 1.0 / 1024.0
    s2: float = 1.0 / 64.0
    sigma: float = 0.01

    def __post_init__(self):
        if not 0.0 <= self.p_large <= 1.0:
            raise ValueError(f"p_large: expected a probability in [0, 1], got {self.p_large!r}")
        if self.kind not in ("exponential", "gaussian"):
            raise ValueError(f"mutation: expected 'exponential' or 'gaussian', got {self.kind!r}")
        if not 0.0 < self.s1 < self.s2 <= 0.5:
            raise ValueError(f"s1, s2: expected 0 < s1 < s2 <= 0.5, got {self.s1!r}, {self.s2!r}")
        if not 0.0 < self.sigma <= 1.0:
            raise ValueError(f"sigma: expected 0 < sigma <= 1, got {self.sigma!r}")

    def small_step(self, u: torch.Tensor, generator=None) -> torch.Tensor:
        """Every coordinate perturbed and wrapped: ``(chains, D) -> (chains, D)``."""
        if self.kind == "gaussian":
            xi = torch.randn(u.shape, generator=generator, dtype=torch.float32, device=u.device)
            return _wrap_(xi.to(u.dtype).mul_(self.sigma).add_(u))
        # Kelemen's Eq. (11): offset s2 * exp(-log(s2/s1) * xi), xi ~ U(0, 1), random sign.
        # One uniform r gives both: the sign from r < 1/2, xi = 2r mod 1 (uniform given the sign).
        # Written in place on two temporaries: a row of chains is all D coordinates, and
        # these few passes over (chains, D) numbers cost as much as a third of a path.
        r = torch.rand(u.shape, generator=generator, dtype=u.dtype, device=u.device)
        ### BEGIN SOLUTION pssmlt.1
        xi = (r * 2.0).frac_()                       # 2r mod 1
        offset = xi.mul_(-math.log(self.s2 / self.s1)).exp_().mul_(self.s2)
        sign = r.neg_().add_(0.5)                    # 1/2 - r > 0: a positive offset
        return _wrap_(offset.copysign_(sign).add_(u))
        ### END SOLUTION
        #: # TODO(pssmlt.1): sign from r < 1/2, xi = 2r mod 1, offset s2 exp(-log(s2 / s1) xi);
        #: # add the signed offset to u and wrap it back to [0, 1) (wrap_unit).
        #: raise NotImplementedError("pssmlt.1")

    def sample(self, u: torch.Tensor, generator=None) -> torch.Tensor:
        """A proposal for every chain: ``(chains, D) -> (chains, D)`` in ``[0, 1)^D``."""
        return self.sample_and_large(u, generator)[0]

    def sample_and_large(self, u: torch.Tensor, generator=None):
        """``(y (chains, D), large (chains,) bool)``: the proposals and which were large steps."""
        small = self.small_step(u, generator)
        if self.p_large == 0.0:
            return small, torch.zeros(u.shape[0], dtype=torch.bool, device=u.device)
        large = torch.rand(u.shape[0], generator=generator, dtype=u.dtype, device=u.device) < self.p_large
        rows = large.nonzero().squeeze(1)       # fresh numbers only for the large steps
        fresh = torch.rand(rows.numel(), u.shape[1], generator=generator, dtype=u.dtype, device=u.device)
        return small.index_copy_(0, rows, fresh), large


class LargeStepRecord:
    """A :class:`KelemenMutation` that remembers which chains its last ``sample`` gave a large
    step (``large (chains,)`` bool), for the large-step MIS splats of ``pssmlt.run_chains``."""

    def __init__(self, mutation: KelemenMutation):
        self.mutation, self.p_large, self.large = mutation, mutation.p_large, None

    def sample(self, u: torch.Tensor, generator=None) -> torch.Tensor:
        y, self.large = self.mutation.sample_and_large(u, generator)
        return y
