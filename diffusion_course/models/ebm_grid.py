"""2-D densities normalized on a grid: how an EBM's Z_theta is made tractable in 2-D.

An unnormalized log-density f on a square box [lo, hi]^2 is evaluated at the
centers of ``resolution x resolution`` cells and turned into cell masses
m_i = exp(f_i) / sum_j exp(f_j) (midpoint rule; the cell area cancels). Two
such grids give KL(p || q) = sum_i m^p_i (log m^p_i - log m^q_i), cells with
m^p_i = 0 contributing nothing (checkerboard). The project's convention for
grid metrics is the box [-4, 4]^2 at 180 x 180.

This file is about grid normalization only; sample-based distances are in
``diffusion_course.metrics``.
"""

from __future__ import annotations

import math

import torch

__all__ = ["grid_centers", "grid_log_mass", "grid_kl", "grid_log_normalizer"]


def _check_grid(box, resolution) -> tuple[float, float]:
    lo, hi = (float(v) for v in box)
    if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
        raise ValueError(f"box must be (lo, hi) with lo < hi, got {tuple(box)}")
    if not (isinstance(resolution, int) and resolution >= 2):
        raise ValueError(f"resolution must be an int >= 2, got {resolution!r}")
    return lo, hi


def grid_centers(box=(-4.0, 4.0), resolution: int = 180, device=None,
                 dtype=torch.float32) -> torch.Tensor:
    """Cell centers of the box, ``(resolution * resolution, 2)``, row-major in (y, x).

    Reshaped to ``(resolution, resolution)``, row i holds y_i and column j x_j
    (``imshow(..., origin="lower")`` draws it upright).
    """
    lo, hi = _check_grid(box, resolution)
    width = (hi - lo) / resolution
    c = lo + width * (torch.arange(resolution, device=device, dtype=dtype) + 0.5)
    yy, xx = torch.meshgrid(c, c, indexing="ij")
    return torch.stack([xx.reshape(-1), yy.reshape(-1)], -1)


@torch.no_grad()
def _evaluate(log_fn, points: torch.Tensor, chunk: int = 16384) -> torch.Tensor:
    return torch.cat([log_fn(p) for p in points.split(chunk)])


def grid_log_normalizer(log_fn, box=(-4.0, 4.0), resolution: int = 180, device=None,
                        dtype=torch.float32) -> float:
    """log Z ~ log(sum_i exp(f(c_i)) * cell area): the midpoint-rule normalizer of exp(f) on the box.

    ``log_fn`` maps ``(n, 2) -> (n,)``. ``f(x) - log Z`` is then a log-density
    (per unit area) that integrates to one over the box.
    """
    lo, hi = _check_grid(box, resolution)
    values = _evaluate(log_fn, grid_centers(box, resolution, device, dtype))
    cell_area = ((hi - lo) / resolution) ** 2
    return (torch.logsumexp(values.double(), 0) + math.log(cell_area)).item()


def grid_log_mass(log_fn, box=(-4.0, 4.0), resolution: int = 180, device=None,
                  dtype=torch.float32) -> torch.Tensor:
    """log m_i, the normalized log cell masses of exp(log_fn), ``(resolution, resolution)`` float64.

    ``log_fn`` maps ``(n, 2) -> (n,)`` and may return -inf (zero density);
    raises ``ValueError`` if it is NaN or +inf anywhere, or -inf everywhere.
    """
    values = _evaluate(log_fn, grid_centers(box, resolution, device, dtype)).double()
    if torch.isnan(values).any() or (values == math.inf).any():
        raise ValueError("log_fn is NaN or +inf on the grid; cannot normalize")
    if not torch.isfinite(values).any():
        raise ValueError("log_fn is -inf on the whole grid; cannot normalize")
    return (values - torch.logsumexp(values, 0)).reshape(resolution, resolution)


def grid_kl(log_mass_p: torch.Tensor, log_mass_q: torch.Tensor) -> float:
    """KL(p || q) between two normalized grids of log cell masses (same shape).

    Cells where p has no mass contribute 0; a cell where p has mass and q has
    none gives +inf, as it should.
    """
    if log_mass_p.shape != log_mass_q.shape:
        raise ValueError(f"log_mass_q must have the shape of log_mass_p {tuple(log_mass_p.shape)}, "
                         f"got {tuple(log_mass_q.shape)}")
    p = torch.exp(log_mass_p)
    terms = torch.where(p > 0, p * (log_mass_p - log_mass_q), torch.zeros_like(p))
    return terms.sum().item()
