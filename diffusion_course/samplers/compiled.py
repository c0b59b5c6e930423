"""Compiled kernel steps: the opt-in ``compile=True`` of MALA, ULA and Metropolis–Hastings.

On a cheap target (a batched gradient of 20–100 µs) an eager step spends
most of its time dispatching the twenty-odd small tensor operations around
the gradient (the proposal, the two proposal densities, the test, the
selects), not in arithmetic. ``torch.compile`` fuses the deterministic part
of the step — everything after the random numbers, target included — into a
few generated loops. The random numbers are still drawn eagerly, by the same
calls in the same order (``base.standard_normal``, ``base.uniform``), so a
compiled chain sees exactly the noise of an eager one: its draws equal the
eager draws up to floating-point rounding of the fused arithmetic (which
can reorder sums), and runs split over processes stay exact.

Compiling costs seconds once per process and kernel (and again when the
target's tensors change shape or type); ``benchmarks/samplers.md`` measures
when it repays that.
"""

from __future__ import annotations

import functools

import torch


def check_compile(flag, kernel: str) -> None:
    """``compile`` must be a bool, and ``True`` only where ``torch.compile`` works (ValueError)."""
    if not isinstance(flag, bool):
        raise ValueError(f"{kernel}: compile must be True or False; got {flag!r}")
    if flag and not compile_supported():
        raise ValueError(f"{kernel}: compile=True needs torch.compile, which this Python / torch "
                         "build does not support; use compile=False")


def compile_supported() -> bool:
    """Whether ``torch.compile`` can run here (TorchDynamo supports this Python)."""
    dynamo = getattr(torch, "_dynamo", None)
    check = getattr(dynamo, "is_dynamo_supported", None)
    try:
        return bool(check()) if check is not None else hasattr(torch, "compile")
    except Exception:  # an unsupported interpreter raises instead of answering
        return False


# One compiled wrapper per step function for the process: a fresh torch.compile
# wrapper would compile again (its cache entries are tied to the wrapper's backend),
# and kernels are copied at every warm-up iteration.
@functools.cache
def compiled(fn):
    """``torch.compile(fn)`` with static shapes, made once per function."""
    return torch.compile(fn, dynamic=False)


def step_tensor(step_size, x: torch.Tensor) -> torch.Tensor:
    """A step size as a tensor of ``x``'s type: ``(chains, 1)`` for a scalar, else as given.

    A Python float would be baked into the compiled code (a recompilation at
    every warm-up iteration); one shape for the warm-up's per-chain steps and
    the sampling phase's single one keeps it to one compilation.
    """
    if not isinstance(step_size, torch.Tensor):
        return torch.full((x.shape[0], 1), float(step_size), dtype=x.dtype, device=x.device)
    h = step_size.to(dtype=x.dtype, device=x.device)
    return h.expand(x.shape[0], 1).contiguous() if h.dim() == 0 else h


__all__ = ["check_compile", "compile_supported", "compiled", "step_tensor"]
