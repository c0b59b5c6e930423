"""The records every kernel passes around: ``State`` and ``Info``.

A kernel is two functions (``init``, ``step``) and these two records. The
``State`` holds only what the next step needs; ``Info`` only diagnostics, per
chain, and is never carried from step to step.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class State:
    """A batch of chains.

    x: ``(chains, dim)``; log_prob: ``(chains,)`` or ``None`` for kernels that
    need none; score: ``(chains, dim)`` or ``None`` for gradient-free kernels;
    step: iterations taken since ``init`` (annealed kernels read it).
    """

    x: torch.Tensor
    log_prob: torch.Tensor | None = None
    score: torch.Tensor | None = None
    step: int = 0


@dataclass(frozen=True)
class Info:
    """Per-chain diagnostics of one step, all ``(chains,)``.

    accept_prob: min(1, MH ratio) (1 for unadjusted kernels); accepted: bool;
    divergent: bool, a non-finite or exploding proposal (rejected, counted);
    energy_error: the change in the Hamiltonian (HMC) or ``-log`` MH ratio
    (others; 0 for unadjusted kernels); grad_evals: gradient evaluations per
    chain spent by this step (an int: batched kernels evaluate every chain at
    every batched call, so this is the number of batched calls).
    extra: optional kernel-specific ``(chains,)`` tensors (``"energy"``: the
    Hamiltonian of the new state, for E-BFMI; ``"outside_support"``: a
    rejection because the proposal's log-density is ``-inf``, counted apart
    from divergences; ``"tree_depth"``, ``"num_steps"``: NUTS's tree;
    ``"lipschitz"``: ULA's secant estimate of the score's Lipschitz constant).
    """

    accept_prob: torch.Tensor
    accepted: torch.Tensor
    divergent: torch.Tensor
    energy_error: torch.Tensor
    grad_evals: int
    extra: dict | None = None


class UnsupportedDtypeError(ValueError):
    """Chains in a floating-point type too coarse for MCMC (bfloat16, float16).

    With 8 or 11 bits of mantissa the Metropolis test and the leapfrog's energy
    bookkeeping are lost in rounding (a bfloat16 run's mean came out 87 sd
    wrong with R-hat 1.008): there is no safe way to run them, so they are refused.
    """


class NonFiniteStartError(ValueError):
    """A start point where the target's log-density or its score is not finite."""


def check_positions(x: torch.Tensor, name: str = "x") -> None:
    """Raise ``ValueError`` naming ``name`` unless ``x`` is a finite float ``(chains, dim)`` tensor.

    float16 and bfloat16 raise ``UnsupportedDtypeError`` (use float32 or float64).
    """
    if not isinstance(x, torch.Tensor):
        raise ValueError(f"{name} must be a torch.Tensor of shape (chains, dim); got {type(x).__name__}")
    if x.dim() != 2 or x.shape[0] < 1 or x.shape[1] < 1:
        raise ValueError(f"{name} must have shape (chains, dim); got {tuple(x.shape)}")
    if not x.is_floating_point():
        raise ValueError(f"{name} must be a floating-point tensor; got {x.dtype}")
    if x.dtype in (torch.float16, torch.bfloat16):
        raise UnsupportedDtypeError(f"{name} has dtype {x.dtype}, too coarse for MCMC (the "
                                    "Metropolis test and energy errors drown in rounding); use "
                                    "torch.float32 or torch.float64")
    if not torch.isfinite(x).all():
        bad = (~torch.isfinite(x)).any(-1).nonzero().flatten()[:5].tolist()
        raise ValueError(f"{name} must be finite; non-finite values in chains {bad}")


def check_initial_log_prob(log_prob: torch.Tensor | None, name: str = "x0") -> None:
    """Chains must start where the target has finite log-density (else ``NonFiniteStartError``)."""
    if log_prob is not None and not torch.isfinite(log_prob).all():
        bad = (~torch.isfinite(log_prob)).nonzero().flatten()[:5].tolist()
        raise NonFiniteStartError(f"target.log_prob({name}) is not finite for chains {bad}: start "
                                  "the chains inside the target's support")


def check_initial_score(score: torch.Tensor | None, name: str = "x0") -> None:
    """Chains must start where the score is finite (else ``NonFiniteStartError``).

    A NaN gradient at the start would freeze the chain (every proposal
    rejected) and drive the adapted step size to zero; it is caught here instead.
    """
    if score is not None and not torch.isfinite(score).all():
        bad = (~torch.isfinite(score)).any(-1).nonzero().flatten()[:5].tolist()
        raise NonFiniteStartError(f"the score (gradient of log p) at {name} is not finite for "
                                  f"chains {bad}: start the chains where the target is smooth")


def outside_support(log_prob_new: torch.Tensor | None, x_new: torch.Tensor,
                    score_new: torch.Tensor | None = None, branch: bool = True) -> torch.Tensor:
    """Proposals at finite positions whose log-density is ``-inf``: ``(chains,)`` bool.

    Their rejection is the ordinary Metropolis answer at a support boundary
    (a half-normal's 0), not a failure of the integrator, so they are
    counted apart from divergences. With ``score_new`` given, a point whose
    score is finite and non-zero is *not* counted: a log-density that is
    ``-inf`` while its gradient is an ordinary number is an overflow (a chain
    exploding to |x| ~ 1e153), whereas outside a support the gradient is 0
    (a masked branch) or NaN. ``branch=False`` skips the shortcut below (a
    test of a tensor's value, which a compiled step cannot contain): same result.
    """
    if log_prob_new is None:
        return torch.zeros(x_new.shape[0], dtype=torch.bool, device=x_new.device)
    out = log_prob_new == -math.inf
    if branch and not out.any():  # the common case costs two ops
        return out
    out = out & torch.isfinite(x_new).all(-1)
    if score_new is not None:
        overflow = torch.isfinite(score_new).all(-1) & (score_new != 0).any(-1)
        out = out & ~overflow
    return out


def check_step_size(value, name: str = "step_size") -> None:
    """Step sizes are positive and finite (a float or a tensor of them)."""
    t = torch.as_tensor(value, dtype=torch.float64)
    if not (torch.isfinite(t).all() and (t > 0).all()):
        raise ValueError(f"{name} must be positive and finite; got {value}")


def divergence_mask(energy_error: torch.Tensor, threshold: float = 1000.0) -> torch.Tensor:
    """A step diverges when its energy error is NaN, ``+inf`` or above ``threshold`` (Stan's 1000).

    Energy errors are ``-log_ratio`` of ``rules.metropolis_log_ratio``, which is
    never NaN or ``+inf``, so they are never ``-inf``; NaN fails the comparison.
    """
    return ~(energy_error <= threshold)


# ---------------------------------------------------------------------------
# Noise for a slice of the chains
#
# A run split over processes (``sample(..., distributed=True)``) must draw the
# same numbers as one process holding every chain. Each rank therefore draws
# the full ``(all chains, ...)`` tensor from the shared-seed generator and keeps
# its own rows: exact, and cheap next to the gradients the rows pay for (noise
# is one ``randn`` per chain and coordinate, a gradient is a whole target
# evaluation). ``None`` (one process) leaves every draw as it is.
_CHAIN_SLICE: tuple[int, int, int] | None = None


@contextlib.contextmanager
def chain_slice(start: int, stop: int, total: int):
    """Within the block, kernels hold chains ``start:stop`` of ``total``; noise is drawn for all."""
    global _CHAIN_SLICE
    previous, _CHAIN_SLICE = _CHAIN_SLICE, (int(start), int(stop), int(total))
    try:
        yield
    finally:
        _CHAIN_SLICE = previous


def all_chains(n: int) -> int:
    """The chain count to draw noise for, given this process holds ``n`` chains."""
    return n if _CHAIN_SLICE is None else _CHAIN_SLICE[2]


def own_chains(t: torch.Tensor, dim: int = 0) -> torch.Tensor:
    """This process's rows (along ``dim``) of a tensor drawn for ``all_chains``."""
    if _CHAIN_SLICE is None:
        return t
    start, stop, _ = _CHAIN_SLICE
    return t.narrow(dim, start, stop - start)


def uniform(x: torch.Tensor, generator) -> torch.Tensor:
    """U(0, 1) per chain, ``(chains,)``, typed and placed like ``x``: the Metropolis coins."""
    u = torch.rand(all_chains(x.shape[0]), generator=generator, dtype=x.dtype, device=x.device)
    return own_chains(u)


def standard_normal(x: torch.Tensor, generator, widen: bool = True) -> torch.Tensor:
    """N(0, I) noise shaped, typed and placed like ``x``: ``(chains, dim)``.

    Every kernel and integrator draws its Gaussian noise here. It is drawn in
    float32 and widened: torch's float64 normal sampler is 4-5x slower on CPU
    (64 x 100 draws: ~110 us against ~25 us), which made the noise cost more
    than a cheap target's gradient, and 24-bit noise lies far below any chain's
    Monte Carlo error. Ground-truth ``sample`` methods of targets stay float64.
    ``widen=False`` returns the float32 draw (a compiled step widens it inside
    its fused code: the same numbers, one eager op fewer).
    """
    shape = (all_chains(x.shape[0]),) + tuple(x.shape[1:])
    z = torch.randn(shape, generator=generator, dtype=torch.float32, device=x.device)
    return own_chains(z).to(x.dtype) if widen else own_chains(z)


__all__ = ["State", "Info", "UnsupportedDtypeError", "NonFiniteStartError", "check_positions",
           "check_initial_log_prob", "check_initial_score", "check_step_size", "outside_support",
           "divergence_mask", "standard_normal", "uniform", "chain_slice", "all_chains",
           "own_chains"]
