"""The sampling loop: warm-up with adaptation, then draws with timestamps.

``sample(kernel, target, x0, num_samples, warmup, adapt, seed, progress)``
drives any kernel of this package, records per-step diagnostics, the
cumulative gradient count and wall-clock timestamps, so that every run can
report error against run time.

Warm-up adapts the step size (dual averaging) and the metric (Stan's windows);
a kernel that tunes more brings a ``trajectory_adapter(num_warmup, windows)``
whose ``observe`` sees every warm-up iteration and whose ``finish`` fixes the
result (HMC's quarter-period ``num_leapfrog``, ChEES's length, replica
exchange's ladder). After the sampling phase the run is checked
(``problems.diagnose``): each problem is issued as a ``SamplerWarning`` and kept
on ``result.problems``, and ``result.summary_line`` says the run in one line.
``distributed=True`` splits the chains over ``torchrun``'s processes
(``distributed.py``) with the same draws as one process.
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
import torch
from tqdm.auto import tqdm

from .adaptation import (
    DualAveraging,
    MassMatrixEstimator,
    compose_step,
    find_reasonable_step_size,
    initial_buffer,
    stan_windows,
)
from .base import State, chain_slice, check_positions
from .distributed import ChainSplit, check_distributable, gather_run
from .hmc import check_dense_size
from .problems import diagnose, summary_line, warn

# ---------------------------------------------------------------------------
# Configuration and result records


@dataclass(frozen=True)
class Adaptation:
    """What warm-up adapts.

    step_size: dual averaging toward ``target_accept`` (the kernel's default
    when ``None``); mass: ``None``, ``"diag"`` or ``"dense"`` (kernels with an
    inverse mass matrix only, i.e. HMC), or ``"auto"``: diagonal for HMC,
    none otherwise.
    """

    step_size: bool = True
    mass: str | None = "auto"
    target_accept: float | None = None

    def __post_init__(self):
        if self.mass not in (None, "auto", "diag", "dense"):
            raise ValueError(f"adapt.mass must be None, 'auto', 'diag' or 'dense'; got {self.mass!r}")
        if self.target_accept is not None and not 0 < self.target_accept < 1:
            raise ValueError(f"adapt.target_accept must be in (0, 1); got {self.target_accept}")


@dataclass
class SampleResult:
    """The output of ``sample``.

    samples: ``(num_samples, chains, dim)`` (``None`` with ``store=False``);
    accept_prob, energy_error: ``(num_samples, chains)``; divergent: bool
    ``(num_samples, chains)``; timestamps: ``(num_samples,)`` seconds since the
    sampling phase began (warm-up excluded; ``warmup_time`` has it);
    grad_evals_at: ``(num_samples,)`` cumulative gradient evaluations, summed
    over chains; grad_evals: their total (sampling phase); warmup_grad_evals;
    accept_rate: mean acceptance probability; divergences: count over all steps
    and chains; kernel: the kernel used for sampling, with ``step_size`` and
    ``inverse_mass`` as adapted; mean, var: running ``(chains, dim)`` moments
    of the draws (always kept, so huge runs can skip ``samples``).
    extra: the kernel's per-draw records ``(num_samples, chains)`` (NUTS's
    ``tree_depth`` and ``num_steps``, the ``energy`` used for E-BFMI,
    ``outside_support``, ULA's ``lipschitz``) and what warm-up adapted beyond
    the step and metric (``"trajectory"``: the chosen length and why).
    problems: the ``SamplerWarning`` sentences of ``problems.diagnose``;
    summary_line: the run in one line.
    """

    samples: torch.Tensor | None
    accept_prob: torch.Tensor
    divergent: torch.Tensor
    energy_error: torch.Tensor
    timestamps: np.ndarray
    grad_evals_at: np.ndarray
    grad_evals: int
    warmup_grad_evals: int
    warmup_time: float
    warmup_divergences: int
    kernel: Any
    final_state: State
    mean: torch.Tensor
    var: torch.Tensor
    extra: dict = field(default_factory=dict)
    problems: list = field(default_factory=list)
    summary_line: str = ""

    @property
    def accept_rate(self) -> float:
        return torch.nan_to_num(self.accept_prob, nan=0.0).mean().item()

    @property
    def divergences(self) -> int:
        return int(self.divergent.sum().item())

    @property
    def step_size(self):
        return getattr(self.kernel, "step_size", None)

    @property
    def inverse_mass(self):
        return getattr(self.kernel, "inverse_mass", None)

    @property
    def num_leapfrog(self):
        """HMC's number of leapfrog steps in the sampling phase (adapted or given)."""
        return getattr(self.kernel, "steps", None)


# ---------------------------------------------------------------------------
# Helpers


def _resolve_adapt(adapt, kernel) -> Adaptation | None:
    if adapt in (None, False) or not getattr(kernel, "adaptable", False):
        return None
    if adapt in ("auto", True):
        adapt = Adaptation()
    elif isinstance(adapt, dict):
        unknown = set(adapt) - {f.name for f in dataclasses.fields(Adaptation)}
        if unknown:
            raise ValueError(f"unknown adapt keys {sorted(unknown)}; expected step_size, mass, "
                             "target_accept")
        adapt = Adaptation(**adapt)
    elif not isinstance(adapt, Adaptation):
        raise ValueError(f"adapt must be 'auto', None, a dict or an Adaptation; got {adapt!r}")
    if adapt.mass == "auto":
        adapt = dataclasses.replace(adapt, mass="diag" if hasattr(kernel, "with_inverse_mass") else None)
    if adapt.mass is not None and not hasattr(kernel, "with_inverse_mass"):
        raise ValueError(f"adapt.mass={adapt.mass!r} needs a kernel with a mass matrix (HMC); "
                         f"{type(kernel).__name__} has none")
    target_accept = adapt.target_accept or getattr(kernel, "target_accept", None)
    if adapt.step_size and target_accept is None:
        adapt = dataclasses.replace(adapt, step_size=False)  # unadjusted kernels: nothing to aim at
    return dataclasses.replace(adapt, target_accept=target_accept)


def _sync(x: torch.Tensor) -> None:
    if x.is_cuda:  # timestamps must measure finished work, not queued kernels
        torch.cuda.synchronize(x.device)


def _warmup(kernel, target, state, num_warmup, adapt, generator, bar, callback, split=None):
    """Run ``num_warmup`` adaptive steps; return the tuned kernel, state, counts and records.

    ``split``: a ``distributed.ChainSplit`` when the chains lie across processes;
    what is pooled over chains is then pooled over all of them.
    """
    any_active = split.any if split is not None else None
    grads, divergences, records = 0, 0, {}
    da, base = None, getattr(kernel, "step_size", None)
    # Kernels whose batched cost is set by the slowest chain (NUTS: the deepest tree)
    # adapt one step for all chains: a chain tuned to a small step alone would make
    # every chain pay for its long trees. Not from the start, though: in the initial
    # fast interval (Stan's first buffer) the chains are still in their transients, and
    # one far from the bulk may need a step orders of magnitude smaller than the others
    # to move at all; at the pooled step it would diverge on every iteration and never
    # arrive. So every chain dual-averages its own step until that interval ends, and
    # only then are the steps pooled (the median of the averages, in log).
    pooled = getattr(kernel, "pooled_warmup_step", False)
    per_chain_until = max(1, initial_buffer(num_warmup)) if pooled else num_warmup
    pooling = False  # whether the step is one for all chains yet
    pool = lambda f: f.log().median().exp().reshape(1)
    if adapt is not None and adapt.step_size and num_warmup > 0:
        h = find_reasonable_step_size(kernel, state, target, generator, adapt.target_accept,
                                      any_active=any_active)
        kernel = kernel.with_step_size(compose_step(base, h))
        da = DualAveraging(adapt.target_accept, h)
    windows = stan_windows(num_warmup) if adapt is not None and adapt.mass else []
    estimator = MassMatrixEstimator(adapt.mass) if windows else None
    window_ends = {end for _, end in windows}
    in_window = lambda i: any(a <= i < b for a, b in windows)
    # Kernels that adapt their trajectory (HMC's quarter-period rule, ChEES) bring an adapter.
    make_adapter = getattr(kernel, "trajectory_adapter", None)
    adapter = make_adapter(num_warmup, windows) if make_adapter and adapt and num_warmup > 0 else None
    lipschitz, unstable = 0.0, 0
    for i in range(num_warmup):
        previous = state
        state, info = kernel.step(state, target, generator)
        grads += info.grad_evals * state.x.shape[0]
        divergences += int(info.divergent.sum().item())
        if info.extra and "lipschitz" in info.extra:  # ULA's stability check
            lip = info.extra["lipschitz"]
            h_now = torch.as_tensor(kernel.step_size, dtype=lip.dtype).reshape(-1)
            unstable += int((lip * h_now.max() >= 2.0).sum())
            lipschitz = max(lipschitz, float(lip.max()))
        if adapter is not None:
            kernel = adapter.observe(i, kernel, previous, state, info)
        if da is not None:
            accept = torch.nan_to_num(info.accept_prob, nan=0.0)
            h = da.update(accept.mean().reshape(1) if pooling else accept).to(state.x)
            if pooled and i + 1 == per_chain_until:  # the transients are over: one step for all
                final = da.final if split is None else split.all_gather(da.final)
                h = pool(final).to(state.x)
                da.restart(h)
                pooling = True
            kernel = kernel.with_step_size(compose_step(base, h))
        if estimator is not None and in_window(i):
            estimator.add(state.x if split is None else split.all_gather(state.x))
        if estimator is not None and (i + 1) in window_ends:
            kernel = kernel.with_inverse_mass(estimator.inverse_mass().to(state.x.dtype))
            state = kernel.init(state.x, target)  # re-validate against the new metric
            estimator.reset()
            if da is not None:
                h = find_reasonable_step_size(kernel, state, target, generator,
                                              adapt.target_accept, base=base, initial=h,
                                              any_active=any_active)
                h = pool(h) if pooling else h
                kernel = kernel.with_step_size(compose_step(base, h))
                da.restart(h)
        if callback is not None:
            callback({"phase": "warmup", "iteration": i, "state": state, "info": info})
        bar.update(1)
    if da is not None:
        kernel = kernel.with_step_size(compose_step(base, da.pooled(
            None if split is None else split.all_gather(da.final))))
    if adapter is not None:
        kernel = adapter.finish(kernel)
        records["trajectory"] = adapter.record
    if split is not None:
        lipschitz, unstable = split.reduce(lipschitz, "max"), int(split.reduce(unstable))
    if num_warmup and lipschitz:
        records["warmup_lipschitz"], records["warmup_unstable"] = lipschitz, unstable
    return kernel, state, grads, divergences, records


class _ExtraRecorder:
    """Per-draw storage of a kernel's ``Info.extra`` tensors, ``(num_samples, chains)`` each."""

    def __init__(self, num_samples: int):
        self.n, self.store = num_samples, {}

    def add(self, i: int, extra, first_of_thin: bool) -> None:
        if not extra:
            return
        for key, value in extra.items():
            if key not in self.store:
                self.store[key] = torch.zeros((self.n,) + tuple(value.shape), dtype=value.dtype,
                                              device=value.device)
            if value.dtype == torch.bool and not first_of_thin:
                self.store[key][i] |= value  # any thinned step counts
            else:
                self.store[key][i] = value


# ---------------------------------------------------------------------------
# The loop


def sample(kernel, target, x0: torch.Tensor, num_samples: int, warmup: int = 0, adapt="auto",
           seed: int | None = 0, generator: torch.Generator | None = None, progress: bool = False,
           store: bool = True, thin: int = 1, callback: Callable | None = None,
           diagnose_run: bool = True, distributed: bool = False) -> SampleResult | None:
    """Run ``kernel`` on ``target`` from ``x0: (chains, dim)``.

    Args:
        kernel: any kernel of this package (``init``/``step``).
        target: an object with ``log_prob`` and/or ``grad_log_prob``.
        x0: ``(chains, dim)`` finite starting points.
        num_samples: draws kept per chain after warm-up (after thinning).
        warmup: adaptive iterations before sampling (discarded).
        adapt: ``"auto"`` (step size, plus a diagonal mass matrix for HMC),
            ``None`` (none), a dict or an ``Adaptation``.
        seed / generator: the only source of randomness (a generator wins).
        progress: show a tqdm bar.
        store: keep all draws; ``False`` keeps only running moments.
        thin: keep every ``thin``-th iteration.
        callback: optional ``callback(dict)`` after every iteration.
        diagnose_run: check the finished run (``problems.diagnose``), issue a
            ``SamplerWarning`` per problem and fill ``problems`` and
            ``summary_line``; ``False`` skips it (R-hat and ESS cost a sort of
            the draws).
        distributed: split the chains over the processes of a ``torchrun``
            launch (gloo for CPU tensors, NCCL for CUDA ones). Every rank
            calls ``sample`` with the same arguments (the full ``x0``, the
            same seed) and runs its block of chains; warm-up pools over all
            chains as one process does (``samplers.distributed``), and rank 0 gets
            the whole run: the same draws, bit for bit, as one process holding
            every chain. Timestamps are the slowest rank's
            (``extra["rank_timestamps"]``: ``(ranks, num_samples)``). Each
            rank draws the noise of all chains and keeps its rows (a
            ``randn`` per chain and coordinate, small against the gradients);
            a custom MH proposal must draw through ``base.standard_normal``.
            NUTS, ChEES, replica exchange and HMC with an adapted
            ``num_leapfrog`` are refused (their trees and adapters are not
            pooled across processes). A rank that raises exits with its
            error and ``torchrun`` stops the others.
    Returns:
        A ``SampleResult``; ``result.kernel`` carries the adapted parameters.
        With ``distributed=True``, ``None`` on every rank but 0.
    Raises:
        ValueError (``base.UnsupportedDtypeError`` for float16/bfloat16,
        ``base.NonFiniteStartError`` for a start with non-finite log p or
        score, ``hmc.MetricSizeError`` for a dense metric above
        ``hmc.DENSE_METRIC_MAX_DIM``, ``hmc.MetricPrecisionError`` for a dense
        metric float32 cannot hold), naming the input.
    """
    check_positions(x0, "x0")
    if not (isinstance(num_samples, int) and num_samples >= 1):
        raise ValueError(f"num_samples must be an int >= 1; got {num_samples!r}")
    if not (isinstance(warmup, int) and warmup >= 0):
        raise ValueError(f"warmup must be an int >= 0; got {warmup!r}")
    if not (isinstance(thin, int) and thin >= 1):
        raise ValueError(f"thin must be an int >= 1; got {thin!r}")
    if generator is None:
        generator = torch.Generator(device=x0.device)
        generator.manual_seed(0 if seed is None else seed)
    adapt = _resolve_adapt(adapt, kernel)
    split = None
    if distributed:
        check_distributable(kernel)
        split = ChainSplit(x0.shape[0], x0.device)
        x0 = x0[split.start:split.stop]
    chains, dim = x0.shape
    if adapt is not None and adapt.mass == "dense" and warmup > 0:
        check_dense_size(dim)
    bar = tqdm(total=warmup + num_samples * thin, disable=not progress, desc=type(kernel).__name__)

    # one process: no slice, every draw as before; across processes: noise for all chains
    noise = chain_slice(split.start, split.stop, split.total) if split else contextlib.nullcontext()
    with noise:
        start = time.perf_counter()
        try:
            state = kernel.init(x0, target)
        except ValueError as err:
            raise type(err)(f"x0: {err}") from err
        kernel, state, warm_grads, warm_div, records = _warmup(kernel, target, state, warmup, adapt,
                                                               generator, bar, callback, split)
        _sync(x0)
        warmup_time = time.perf_counter() - start

        opts = dict(dtype=x0.dtype, device=x0.device)
        draws = torch.empty(num_samples, chains, dim, **opts) if store else None
        accept = torch.empty(num_samples, chains, **opts)
        energy = torch.empty(num_samples, chains, **opts)
        divergent = torch.zeros(num_samples, chains, dtype=torch.bool, device=x0.device)
        stamps, grads_at = np.empty(num_samples), np.empty(num_samples, dtype=np.int64)
        mean = torch.zeros(chains, dim, **opts)
        m2 = torch.zeros(chains, dim, **opts)
        grads, extras = 0, _ExtraRecorder(num_samples)
        start = time.perf_counter()
        for i in range(num_samples):
            for t in range(thin):
                state, info = kernel.step(state, target, generator)
                grads += info.grad_evals * chains
                divergent[i] |= info.divergent
                extras.add(i, info.extra, t == 0)
                if callback is not None:
                    callback({"phase": "sampling", "iteration": i, "state": state, "info": info})
                bar.update(1)
            if store:
                draws[i] = state.x
            accept[i], energy[i] = info.accept_prob, info.energy_error
            delta = state.x - mean  # Welford, per chain
            mean += delta / (i + 1)
            m2 += delta * (state.x - mean)
            _sync(x0)
            stamps[i], grads_at[i] = time.perf_counter() - start, grads
        bar.close()
    var = m2 / max(num_samples - 1, 1)
    extra = {**extras.store, **records}
    if split is not None:
        draws, accept, energy, divergent, mean, var, state, stamps, grads_at, extra = gather_run(
            split, draws, accept, energy, divergent, mean, var, state, stamps, grads_at, extra)
        grads, warm_grads = int(split.reduce(grads)), int(split.reduce(warm_grads))
        warm_div, warmup_time = int(split.reduce(warm_div)), split.reduce(warmup_time, "max")
        if split.rank != 0:
            return None
    result = SampleResult(samples=draws, accept_prob=accept, divergent=divergent,
                          energy_error=energy, timestamps=stamps, grad_evals_at=grads_at,
                          grad_evals=grads, warmup_grad_evals=warm_grads, warmup_time=warmup_time,
                          warmup_divergences=warm_div, kernel=kernel, final_state=state,
                          mean=mean, var=var, extra=extra)
    if diagnose_run:
        result.problems, stats = diagnose(result, kernel)
        result.summary_line = summary_line(result, kernel, stats)
        warn(result.problems)
    return result


__all__ = ["sample", "SampleResult", "Adaptation"]
