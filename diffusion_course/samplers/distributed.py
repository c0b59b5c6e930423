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


__all__ = ["ChainSplit"]
