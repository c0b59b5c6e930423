"""Held-out metrics of a 2-D energy-based model on a grid, where Z_theta is tractable.

On a square box the midpoint rule gives log Z = log(sum_cells exp(f(c)) * cell
area), so f(x) - log Z is a normalized log-density: its mean over test points
is a held-out negative log-likelihood (``grid_nll``), and the cell masses give
KL(true || model) against a toy density with an exact ``log_prob``
(``grid_kl``). The cells and their masses are those of
``metrics.density_grid``. Images have no such grid: the digits run is judged
by the Fréchet digits distance of its samples instead (``diffusion_course.fid``).
"""

from __future__ import annotations

import math

import torch

from diffusion_course.metrics import density_grid

__all__ = ["grid_log_normalizer", "grid_metrics", "box_kl"]


def box_kl(p: torch.Tensor, q: torch.Tensor) -> float:
    """KL(p || q) = sum_cells p log(p / q) of two cell-mass grids that each sum to 1 on the box.

    Unlike ``metrics.grid_kl`` no "outside the box" cell is appended: both
    grids are normalized over the box, and the outside mass 1 - sum(p) is then
    pure rounding (about 1e-16 for one grid, clamped to 0 for the other), which
    would make that KL infinite.
    """
    charged = p > 0
    return float((p[charged] * (p[charged].log() - q[charged].log())).sum())


def grid_log_normalizer(log_fn, box=(-4.0, 4.0), resolution: int = 180, device=None) -> float:
    """log Z of exp(f) on the square ``box^2`` (midpoint rule), a float.

    ``log_fn`` maps ``(n, 2) -> (n,)``; ``f(x) - log Z`` is then a log-density
    per unit area over the box.
    """
    lo, hi = (float(v) for v in box)
    width = (hi - lo) / resolution
    c = lo + width * (torch.arange(resolution, device=device, dtype=torch.float32) + 0.5)
    centres = torch.stack(torch.meshgrid(c, c, indexing="ij"), -1).reshape(-1, 2)
    with torch.no_grad():
        values = torch.cat([log_fn(chunk) for chunk in centres.split(16384)])
    return (torch.logsumexp(values.double(), 0) + 2.0 * math.log(width)).item()


def grid_metrics(log_fn, f_test: torch.Tensor, box=(-4.0, 4.0), resolution: int = 180,
                 reference: str | None = None, device=None) -> dict[str, float]:
    """``{"grid_nll": ..., ["grid_kl": ...]}`` of the unnormalized 2-D log-density ``log_fn``.

    ``f_test``: ``log_fn`` at held-out points, ``(n,)``. ``reference``: the name
    of a toy density (``diffusion_course.data.toy_density``) with an exact
    ``log_prob`` for KL(reference || model) on the same cells.
    """
    out = {"grid_nll": grid_log_normalizer(log_fn, box, resolution, device)
           - f_test.double().mean().item()}
    if reference:
        from diffusion_course.data import toy_density

        square = (box[0], box[1], box[0], box[1])
        ref = toy_density(reference)
        # float64 softmax: cells far below the modes keep a tiny, non-zero mass
        p = density_grid(lambda x: ref.log_prob(x).double(), square, resolution, device=device)
        q = density_grid(lambda x: log_fn(x).double(), square, resolution, device=device)
        out["grid_kl"] = box_kl(p, q)
    return out
