"""Chains across processes: the collectives ``sample(..., distributed=True)`` needs.

Under ``torchrun`` every rank holds a contiguous block of the chains
(``ChainSplit``). What warm-up pools over chains is pooled over all ranks
exactly as one process pools it: the step-size search stops when no chain of
any rank is still searching, the mass-matrix estimator sees every chain's draw
(all-gathered, so its float64 sums run in the same order as in one process),
and the final step size is the median over all chains. The kernels draw their
noise for all chains and keep their rows (``base.chain_slice``), so a run on
``R`` processes gives the same draws, bit for bit, as one process.

The process group is the one already initialised, or one started here from
torchrun's environment (gloo for CPU tensors, NCCL for CUDA ones).
"""

from __future__ import annotations

import torch
import torch.distributed as dist

from .base import State


class ChainSplit:
    """Rank ``rank`` of ``world`` holds chains ``start:stop`` of ``total``.

    Chains are split as evenly as possible, the first ``total % world`` ranks
    holding one more.
    """

    def __init__(self, total: int, device: torch.device):
        if not dist.is_available():
            raise ValueError("distributed=True: torch.distributed is not available in this build")
        if not dist.is_initialized():
            dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
        self.rank, self.world, self.total = dist.get_rank(), dist.get_world_size(), int(total)
        if self.total < self.world:
            raise ValueError(f"x0: {self.total} chains cannot be split over {self.world} processes")
        base, extra = divmod(self.total, self.world)
        self.counts = [base + (r < extra) for r in range(self.world)]
        self.start = sum(self.counts[:self.rank])
        self.stop = self.start + self.counts[self.rank]

    def _padded(self, t: torch.Tensor, dim: int) -> torch.Tensor:
        # collectives need equal shapes: pad this rank's rows up to the largest block
        t = t.contiguous()
        missing = max(self.counts) - t.shape[dim]
        if missing == 0:
            return t
        shape = list(t.shape)
        shape[dim] = missing
        return torch.cat([t, t.new_zeros(shape)], dim)

    def _unpad(self, parts, dim: int) -> torch.Tensor:
        return torch.cat([p.narrow(dim, 0, n) for p, n in zip(parts, self.counts)], dim)

    def all_gather(self, t: torch.Tensor, dim: int = 0) -> torch.Tensor:
        """Every rank's rows along ``dim``, in chain order, on every rank."""
        t = self._padded(t, dim)
        parts = [torch.empty_like(t) for _ in range(self.world)]
        dist.all_gather(parts, t)
        return self._unpad(parts, dim)

    def gather(self, t: torch.Tensor, dim: int = 0) -> torch.Tensor | None:
        """Every rank's rows along ``dim`` on rank 0 (``None`` elsewhere)."""
        if t.dtype == torch.bool:  # not every backend reduces or gathers bools
            out = self.gather(t.to(torch.uint8), dim)
            return None if out is None else out.bool()
        t = self._padded(t, dim)
        parts = [torch.empty_like(t) for _ in range(self.world)] if self.rank == 0 else None
        dist.gather(t, parts, dst=0)
        return self._unpad(parts, dim) if self.rank == 0 else None

    def stack(self, t: torch.Tensor) -> torch.Tensor | None:
        """Every rank's ``t`` (the same shape on all), ``(world, ...)`` on rank 0."""
        t = t.contiguous()
        parts = [torch.empty_like(t) for _ in range(self.world)] if self.rank == 0 else None
        dist.gather(t, parts, dst=0)
        return torch.stack(parts) if self.rank == 0 else None

    def any(self, flag: torch.Tensor) -> bool:
        """True when ``flag.any()`` on some rank."""
        v = flag.any().to(torch.int32).reshape(1)
        dist.all_reduce(v, op=dist.ReduceOp.MAX)
        return bool(v.item())

    def reduce(self, value: float, op: str = "sum") -> float:
        """A scalar summed (``"sum"``) or maximised (``"max"``) over ranks."""
        v = torch.tensor([float(value)], dtype=torch.float64)
        if dist.get_backend() == "nccl":
            v = v.cuda()
        dist.all_reduce(v, op=dist.ReduceOp.SUM if op == "sum" else dist.ReduceOp.MAX)
        return v.item()


def check_distributable(kernel) -> None:
    """Refuse kernels whose draws or adaptation a chain split would change."""
    name = type(kernel).__name__
    if getattr(kernel, "pooled_warmup_step", False):
        raise ValueError(f"distributed=True: {name} builds trees whose length depends on every "
                         "chain; it is not supported across processes")
    make_adapter = getattr(kernel, "trajectory_adapter", None)
    if make_adapter is not None and make_adapter(1, []) is not None:
        hint = " (give HMC a num_leapfrog)" if name == "HMC" else ""
        raise ValueError(f"distributed=True: {name}'s trajectory adaptation is not pooled across "
                         f"processes{hint}")


def gather_run(split, draws, accept, energy, divergent, mean, var, state, stamps, grads_at, extra):
    """Collect a finished run's per-chain records on rank 0, in chain order.

    draws: ``(num_samples, chains, dim)`` or ``None``; accept, energy,
    divergent and ``extra``'s tensors: ``(num_samples, chains)``; mean, var:
    ``(chains, dim)``; stamps, grads_at: ``(num_samples,)`` numpy, returned as
    the slowest rank's time and the sum over ranks (``extra["rank_timestamps"]``
    keeps every rank's). Other ranks get ``None`` for the gathered fields.
    """
    g = split.gather
    device = accept.device
    per_rank = split.stack(torch.as_tensor(stamps, device=device))
    grads_by_rank = split.stack(torch.as_tensor(grads_at, device=device))
    tensors = {k: (g(v, 1) if isinstance(v, torch.Tensor) and v.dim() >= 2 else v)
               for k, v in extra.items()}
    state = State(x=g(state.x), log_prob=None if state.log_prob is None else g(state.log_prob),
                  score=None if state.score is None else g(state.score), step=state.step)
    out = (None if draws is None else g(draws, 1), g(accept, 1), g(energy, 1), g(divergent, 1),
           g(mean), g(var), state)
    if split.rank != 0:
        return out + (None, None, None)
    tensors["rank_timestamps"] = per_rank.cpu().numpy()
    return out + (per_rank.max(0).values.cpu().numpy(),
                  grads_by_rank.sum(0).cpu().numpy(), tensors)


__all__ = ["ChainSplit", "check_distributable", "gather_run"]
