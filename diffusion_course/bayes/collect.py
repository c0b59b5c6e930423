"""Collecting posterior samples from an optimizer run: burn-in, thinning, timestamps.

An SGLD-type optimizer is a Markov chain on the parameters; ``collect`` runs it
and keeps a copy of every parameter after ``burn_in`` steps, every ``thin``-th
step, with the wall-clock time at which it was kept, so that any error can be
plotted against run time afterwards (``diffusion_course.metrics.error_curve``). Nothing here knows
which optimizer it drives: ``torch.optim.SGD`` gives a MAP trajectory.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import torch
from tqdm.auto import tqdm

from .config import check_positive_int


@dataclass
class PosteriorTrace:
    """What ``collect`` kept.

    Attributes:
        samples: one tensor per optimized parameter, in ``param_groups``
            order, each ``(num_kept, *param.shape)``. A parameter holding
            parallel chains, ``(chains, dim)``, gives ``(num_kept, chains, dim)``.
        steps: ``(num_kept,)`` optimizer step (1-based) of each kept sample.
        times: ``(num_kept,)`` seconds since the run started (sampling only).
        losses: ``(num_kept,)`` the loss ``L~`` evaluated at the step that
            produced the sample (summed over chains).
    """

    samples: list
    steps: torch.Tensor
    times: torch.Tensor
    losses: torch.Tensor

    def __len__(self) -> int:
        return len(self.steps)

    def stacked(self, names: list[str]) -> dict:
        """``{name: samples}`` for ``torch.func.functional_call`` over kept samples."""
        if len(names) != len(self.samples):
            raise ValueError(f"names has {len(names)} entries for {len(self.samples)} parameters")
        return dict(zip(names, self.samples))


def collect(optimizer: torch.optim.Optimizer, loss_fn, num_steps: int, burn_in: int = 0,
            thin: int = 1, scheduler=None, progress: bool = False,
            desc: str = "sampling", time_budget_s: float | None = None) -> PosteriorTrace:
    """Run ``num_steps`` optimizer steps and keep samples after burn-in, every ``thin`` steps.

    Args:
        optimizer: any ``torch.optim.Optimizer`` (SGLD, pSGLD, SGHMC, SGD...).
        loss_fn: ``() -> L~``, a scalar; draws its own minibatch each call.
        num_steps: total steps (burn-in included).
        burn_in: steps discarded before the first kept sample.
        thin: keep every ``thin``-th step after burn-in.
        scheduler: optional LR scheduler, stepped after every update.
        progress: show a tqdm bar.
        time_budget_s: optional wall-clock budget: stop after the first step that
            ends past it (for equal-time comparisons); ``num_steps`` stays the cap.
    Returns:
        a :class:`PosteriorTrace` with ``(num_steps - burn_in) // thin`` samples
        (fewer if the time budget ran out first).
    """
    check_positive_int("num_steps", num_steps)
    check_positive_int("burn_in", burn_in, minimum=0)
    check_positive_int("thin", thin)
    if burn_in >= num_steps:
        raise ValueError(f"burn_in ({burn_in}) must be < num_steps ({num_steps})")
    params = [p for g in optimizer.param_groups for p in g["params"]]
    kept: list[list[torch.Tensor]] = [[] for _ in params]
    steps, times, losses = [], [], []
    start = time.perf_counter()
    for t in tqdm(range(1, num_steps + 1), disable=not progress, desc=desc, leave=False):
        optimizer.zero_grad()
        loss = loss_fn()
        loss.backward()
        optimizer.step()
        if scheduler is not None:
            scheduler.step()
        if t > burn_in and (t - burn_in) % thin == 0:
            for bucket, p in zip(kept, params):
                bucket.append(p.detach().clone())
            steps.append(t)
            times.append(time.perf_counter() - start)
            losses.append(loss.detach())
        if time_budget_s is not None and time.perf_counter() - start >= time_budget_s:
            break
    if not steps:
        raise ValueError(f"no sample kept: the run stopped before burn_in ({burn_in}) + thin "
                         f"({thin}) steps (time_budget_s={time_budget_s})")
    return PosteriorTrace(samples=[torch.stack(b) for b in kept],
                          steps=torch.tensor(steps), times=torch.tensor(times, dtype=torch.float64),
                          losses=torch.stack(losses).cpu())


__all__ = ["PosteriorTrace", "collect"]
