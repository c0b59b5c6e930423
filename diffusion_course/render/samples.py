"""Primary samples drawn as the paths use them, for the independent-sample integrators.

A camera path reads its primary samples ``u (N, D)`` a block per vertex
(``pathtracer.py``). With ``D`` about 50 and most paths ending after a few
vertices (an open scene, Russian roulette), drawing all of ``u`` up front
spends most of a wave's random numbers on vertices no path reaches; on the
CPU that was a third of a wave's time. :class:`SampleStream` draws each
block only for the rows still alive when it is read. The values are fresh
independent uniforms all the same, so the estimate is unchanged in
distribution (tested against the up-front tensor), and a wave's stream is
seeded by the wave alone, so images stay deterministic for any number of
workers. The Markov-chain integrators, which choose ``u`` themselves, pass
tensors; :func:`film_samples` and :func:`sample_block` read either.

On the CPU the blocks come from NumPy's PCG64 (a few ns a number, about
twice torch's Mersenne twister), elsewhere from a torch generator on the device.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["SampleStream", "film_samples", "sample_block"]


class SampleStream:
    """``N`` rows of ``D`` primary samples whose columns after the film point are drawn on demand.

    ``film (N, 2)``: the rows' film points (stratified by the caller); ``dimension``: ``D``;
    ``seed``: the stream's seed (a 32-bit integer). Blocks are read in a fixed order by a
    deterministic integrator, so the same seed gives the same paths.
    """

    def __init__(self, film: torch.Tensor, dimension: int, seed: int):
        if film.dim() != 2 or film.shape[1] != 2:
            raise ValueError(f"film: expected shape (N, 2), got {tuple(film.shape)}")
        self.film, self.dimension = film, dimension
        self.dtype, self.device = film.dtype, film.device
        if film.device.type == "cpu":
            self._np = np.random.Generator(np.random.PCG64(seed))
            self._np_dtype = {torch.float32: np.float32, torch.float64: np.float64}[film.dtype]
        else:
            self._np = None
            self._gen = torch.Generator(device=film.device).manual_seed(seed)

    @property
    def shape(self) -> tuple[int, int]:
        return (self.film.shape[0], self.dimension)

    def dim(self) -> int:
        return 2

    def draw(self, rows: int, width: int) -> torch.Tensor:
        """Fresh uniforms ``(rows, width)``, stored column by column (each column contiguous)."""
        if self._np is not None:
            return torch.from_numpy(self._np.random((width, rows), dtype=self._np_dtype)).T
        return torch.rand(width, rows, generator=self._gen, device=self.device, dtype=self.dtype).T


def film_samples(u) -> torch.Tensor:
    """The film points ``(N, 2)`` of ``u``: a tensor ``(N, D)`` or a :class:`SampleStream`."""
    return u.film if isinstance(u, SampleStream) else u[:, :2]


def sample_block(u, start: int, width: int, rows: torch.Tensor | None) -> torch.Tensor:
    """Columns ``start .. start + width - 1`` of ``u`` for the rows ``rows (K,)`` (all rows
    when ``None``): ``(K, width)``. From a :class:`SampleStream`, fresh draws."""
    if isinstance(u, SampleStream):
        return u.draw(u.shape[0] if rows is None else rows.numel(), width)
    block = u.narrow(1, start, width)
    return block if rows is None else block.index_select(0, rows)
