"""Multiplexed Metropolis light transport: a chain over BDPT's primary samples and its techniques.

Hachisuka et al. (2014). Bidirectional path tracing (``bdpt.py``) turns primary
samples ``u in [0, 1)^D`` into one camera and one light subpath and joins them
by every technique ``j = (s, t)``, ``s + t - 1 = k`` segments, ``k = 1 ..
max_depth``: ``T = sum_k (k + 1) = K (K + 3) / 2`` techniques in all (a
pinhole has no ``t = 0``). Its image is the sum over techniques of the
MIS-weighted contributions ``w_j(u) C_j(u)`` (``C_j = f / p_j``, RGB), each
splatted at its film point. PSSMLT on BDPT would make the chain's target the
luminance of that whole sum, and pay for every join at every step. Multiplexed
MLT lets the chain choose the technique instead.

The state is ``(u, j)``; ``j`` is one more primary sample ``u_T`` (the last
coordinate), ``j = floor(T u_T)`` with the techniques ordered by ``k``, then
``s``. On the extended space, with the uniform measure ``du du_T`` (so each ``j``
has measure ``1 / T``), the target is

    c(u, u_T) = T * lum(w_j(u) C_j(u)),

and its integral is ``sum_j (1 / T) * T * integral lum(w_j C_j) du = b``, the
mean luminance of all of BDPT's splats of one path: the same ``b`` as BDPT's
image mean. A chain with stationary density ``c / b`` that splats ``b v / c``
with ``v = T w_j C_j`` at ``j``'s film point has expectation ``sum_j integral
w_j C_j du`` in every pixel, BDPT's image. The factor ``T`` is the inverse
probability of the technique under a uniform ``u_T``. With the length ``k``
fixed per chain, as in pbrt-v3's ``MLTIntegrator``, the factor would be the
number of techniques of that length, ``k + 1`` (pbrt's ``depth + 2``, its depth
counting bounces, ``k - 1``), and each length would need its own ``b_k``; here
one coordinate chooses the length and the technique, so one chain (and one
``b``) covers every length.

Mutations are Kelemen's (``pss.KelemenMutation``) on all ``D + 1``
coordinates, in the core's ``samplers.MetropolisHastings``: a large step draws
a fresh ``u`` and a fresh technique; a small step perturbs ``u_T`` too, which
moves to a neighbouring technique (the next ``s`` of the same length, or the
next length) when it crosses a bin edge. Both are symmetric on the torus, so
the Metropolis ratio is ``c(y) / c(x)`` with no Hastings term, technique
changes included. Each step joins one pair of vertices per chain instead of
all ``k + 1``; the walks are traced in full.

Bootstrap, ``b`` and its error, expected-value splats and chain statistics
are ``pssmlt.py``'s: :class:`MMLTTarget` has :class:`~.pss.PSSTarget`'s
interface, and the ``mmlt`` integrator (``film.py``) hands it to
``pssmlt.render_markov`` with the ``pssmlt`` schedule.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .bdpt import HEURISTICS, bdpt_dimension, bdpt_options, bdpt_trace
from .options import choice
from .pss import PSSTarget, luminance, wrap_unit
from .pss_kernels import MCMCOptions

__all__ = ["techniques", "mmlt_dimension", "MMLTOptions", "MMLTTarget", "mmlt_trace"]


@dataclass(frozen=True)
class MMLTOptions(MCMCOptions):
    """Settings of ``mmlt``: the chains' (:class:`~.pss_kernels.MCMCOptions`, without the
    gradient kernels' ``step_size``, ``gradient_steps``, ``num_leapfrog``) and ``heuristic``,
    BDPT's MIS heuristic in the target (``"power"`` or ``"balance"``)."""

    heuristic: str = "power"

    def __post_init__(self):
        super().__post_init__()
        choice("heuristic", self.heuristic, HEURISTICS)


def techniques(max_depth: int, device=None) -> torch.Tensor:
    """All ``(s, t)`` of paths of ``1 .. max_depth`` segments, ``(T, 2)`` long, ordered by
    length ``k = s + t - 1`` and then ``s``; ``T = max_depth (max_depth + 3) / 2``."""
    if not isinstance(max_depth, int) or isinstance(max_depth, bool) or max_depth < 1:
        raise ValueError(f"max_depth: expected a positive integer, got {max_depth!r}")
    st = [(s, k + 1 - s) for k in range(1, max_depth + 1) for s in range(k + 1)]
    return torch.tensor(st, dtype=torch.long, device=device)


def mmlt_dimension(max_depth: int) -> int:
    """``D + 1``: BDPT's primary samples and the technique's coordinate (the last)."""
    return bdpt_dimension(max_depth) + 1


class MMLTTarget(PSSTarget):
    """The multiplexed target ``c(u, u_T) = T lum(w_j C_j)`` for the core's kernels.

    Args:
        scene: a :class:`~.scene.Scene`.
        heuristic: BDPT's MIS heuristic, ``"power"`` or ``"balance"``.
        max_depth: path segments (default: the scene's).
        features: override the scene's features.

    ``log_prob``, ``last_*`` as :class:`~.pss.PSSTarget` (``u (chains, D + 1)``).
    ``last_film`` is the chosen technique's film point (``t = 1`` lands where the light
    subpath meets the film; a row that carries nothing keeps ``u[:, :2]``).
    """

    def __init__(self, scene, heuristic: str = "power", max_depth: int | None = None, features=None):
        super().__init__(scene, nee=True, max_depth=max_depth, features=features)
        self.heuristic = bdpt_options(heuristic)["heuristic"]
        self.table = techniques(self.max_depth, scene.device)
        self.count = self.table.shape[0]
        self.dim = mmlt_dimension(self.max_depth)

    def technique(self, u: torch.Tensor) -> torch.Tensor:
        """``(s, t)`` of each row, ``(N, 2)`` long, from the last coordinate of ``u (N, D + 1)``."""
        j = (u[:, -1] * self.count).long().clamp(0, self.count - 1)
        return self.table[j]

    def trace(self, u: torch.Tensor):
        """``u (N, D + 1)`` (wrapped first) -> ``u``, ``film (N, 2)``, ``value (N, 3)``, ``c (N,)``
        with ``value = T w_j C_j`` and ``c = lum(value)``; non-finite rows carry nothing."""
        if u.dim() != 2 or u.shape[1] != self.dim:
            raise ValueError(f"u: expected shape (chains, {self.dim}), got {tuple(u.shape)}")
        finite = torch.isfinite(u).all(-1)
        u = wrap_unit(torch.where(finite[:, None], u, 0.0))
        film_j, value_j, row = bdpt_trace(self.scene, u[:, :-1], self.heuristic, self.max_depth,
                                          self.features, technique=self.technique(u))
        film = u[:, :2].clone()
        value = u.new_zeros(u.shape[0], 3)
        film[row] = film_j.to(u.dtype)          # at most one splat per row: its technique's
        value[row] = value_j.to(u.dtype) * self.count
        value = torch.where(finite[:, None], value, 0.0)
        return u, film, value, luminance(value)


def mmlt_trace(scene, u: torch.Tensor, features=None, heuristic: str = "power"):
    """The multiplexed estimator without chains, ``u (N, D + 1)`` uniform: one technique per
    path, ``T w_j C_j``, unbiased for BDPT's image. Returns ``film (S, 2)``, ``value (S, 3)``,
    ``path (S,)`` (the integrator contract of ``film.py``)."""
    _, film, value, c = MMLTTarget(scene, heuristic, features=features).trace(u)
    live = (c > 0).nonzero().squeeze(1)
    return film[live], value[live], live
