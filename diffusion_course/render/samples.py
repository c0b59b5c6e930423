"""Primary samples drawn block by block as the paths read them, for the independent-sample integrators.

A camera path reads its primary samples ``u (N, D)`` a block per vertex
(``pathtracer.py``). Drawing all of ``u`` up front with torch's CPU generator
(a Mersenne twister) was a third of a wave's time on an open scene.
:class:`SampleStream` draws each block when the first path reaches its
vertex, for all ``N`` rows, from its own NumPy PCG64 stream (about twice as
fast per number on the CPU; elsewhere a torch generator on the device), so
blocks no path reaches are never drawn. Column ``j`` of row ``i`` is the same
number whichever paths are still alive: the samples are a fixed ``u``, drawn
lazily, and two scenes rendered with one seed share their random numbers
path by path (common random numbers, which the tests of similar scenes rely
on). The Markov-chain integrators, which choose ``u`` themselves, pass
tensors; :func:`film_samples` and :func:`sample_block` read either.
"""

from __future__ import annotations

import numpy as np
import torch

from .sampling import take

__all__ = ["SampleStream", "film_samples", "sample_block"]


class SampleStream:
    """``N`` rows of ``D`` primary samples whose blocks after the film point are drawn on demand.

    ``film (N, 2)``: the rows' film points (stratified by the caller); ``dimension``: ``D``;
    ``seed``: the stream's seed (a 32-bit integer). The block starting at column ``start``
    comes from a generator seeded by ``(seed, start)``: the same numbers in any order of reading.
    """

    def __init__(self, film: torch.Tensor, dimension: int, seed: int):
        if film.dim() != 2 or film.shape[1] != 2:
            raise ValueError(f"film: expected shape (N, 2), got {tuple(film.shape)}")
        self.film, self.dimension, self.seed = film, dimension, int(seed)
        self.dtype, self.device = film.dtype, film.device
        self._np_dtype = {torch.float32: np.float32, torch.float64: np.float64}.get(film.dtype)
        self._blocks = {}

    @property
    def shape(self) -> tuple[int, int]:
        return (self.film.shape[0], self.dimension)

    def dim(self) -> int:
        return 2

    def block(self, start: int, width: int) -> torch.Tensor:
        """Columns ``start .. start + width - 1`` for all rows, ``(N, width)``, each column
        contiguous (the layout of ``sampling.vec3``); drawn once, then kept."""
        key = (start, width)
        if key not in self._blocks:
            n = self.film.shape[0]
            if self.device.type == "cpu" and self._np_dtype is not None:
                gen = np.random.Generator(np.random.PCG64([self.seed, start]))
                b = torch.from_numpy(gen.random((width, n), dtype=self._np_dtype))
            else:
                gen = torch.Generator(device=self.device).manual_seed(self.seed * 65537 + start)
                b = torch.rand(width, n, generator=gen, device=self.device, dtype=self.dtype)
            self._blocks = {key: b.T}           # (blocks are read once each, in order)
        return self._blocks[key]


def film_samples(u) -> torch.Tensor:
    """The film points ``(N, 2)`` of ``u``: a tensor ``(N, D)`` or a :class:`SampleStream`."""
    return u.film if isinstance(u, SampleStream) else u[:, :2]


def sample_block(u, start: int, width: int, rows: torch.Tensor | None) -> torch.Tensor:
    """Columns ``start .. start + width - 1`` of ``u`` (a tensor or a :class:`SampleStream`)
    for the rows ``rows (K,)`` (all rows when ``None``): ``(K, width)``."""
    block = u.block(start, width) if isinstance(u, SampleStream) else u.narrow(1, start, width)
    return block if rows is None else take(block, rows)
