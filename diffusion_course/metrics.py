"""Distances between sample sets and densities, and error against run time.

Moment errors (standardized mean error, relative covariance error), sliced
Wasserstein-2, maximum mean discrepancy with a Gaussian kernel, KL divergence
and total variation on a 2-D grid, and ``error_curve``, which evaluates any
of them on growing prefixes of a chain against its wall-clock timestamps.

Sample sets are ``(n, dim)`` torch tensors; functions that take samples also
accept ``(..., dim)`` (e.g. ``(num_samples, chains, dim)`` draws) and pool the
leading axes. Everything runs batched on the inputs' device, without
gradients. This file measures; it never samples (the kernels do that).
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple

import numpy as np
import torch

__all__ = [
    "mean_error", "cov_error", "sliced_wasserstein2", "wasserstein2_1d", "mmd",
    "median_bandwidth", "density_grid", "histogram_grid", "grid_kl",
    "grid_total_variation", "grid_mode_mass", "ErrorCurve", "error_curve",
]

# ---------------------------------------------------------------------------
# Helpers


def _samples(x, name: str) -> torch.Tensor:
    """Validate a sample set and pool its leading axes: (..., dim) -> (n, dim)."""
    x = torch.as_tensor(x)
    if x.ndim < 2 or x.shape[-1] < 1 or x.numel() == 0:
        raise ValueError(f"{name} must have shape (n, dim), got {tuple(x.shape)}")
    if not x.is_floating_point():
        x = x.to(torch.get_default_dtype())
    return x.detach().reshape(-1, x.shape[-1])


def _sample_pair(a, b) -> tuple[torch.Tensor, torch.Tensor]:
    """Two sample sets of one dimension, ``b`` cast to ``a``'s dtype and device."""
    a = _samples(a, "a")
    b = _samples(b, "b").to(a)
    if a.shape[-1] != b.shape[-1]:
        raise ValueError(f"a and b must have the same dim, got {a.shape[-1]} and {b.shape[-1]}")
    return a, b


def _like(value, ref: torch.Tensor, name: str, shape: tuple) -> torch.Tensor:
    """Tensor on ``ref``'s device and dtype, checked against an allowed shape."""
    t = torch.as_tensor(value, dtype=ref.dtype, device=ref.device)
    if tuple(t.shape) != shape:
        raise ValueError(f"{name} must have shape {shape}, got {tuple(t.shape)}")
    return t


def _box(box) -> tuple[float, float, float, float]:
    if len(box) != 4 or not (box[0] < box[1] and box[2] < box[3]):
        raise ValueError(f"box must be (xmin, xmax, ymin, ymax) with min < max, got {box}")
    return tuple(float(b) for b in box)


def _resolution(resolution) -> int:
    if int(resolution) != resolution or resolution < 1:
        raise ValueError(f"resolution must be a positive integer, got {resolution}")
    return int(resolution)


# ---------------------------------------------------------------------------
# Moment errors


def mean_error(samples, mean, cov_or_std, reduction: str = "max") -> float:
    """Standardized error of the sample mean: ``|xbar_d - mu_d| / sigma_d`` reduced over dims.

    The default reduction is the maximum over dimensions: a sampler that gets
    one coordinate wrong has failed, however good the others are. ``"rms"``
    gives the root mean square, a typical-coordinate summary. Dividing by the
    marginal standard deviation makes the error scale-free: a value of 0.1
    means the mean is off by a tenth of a posterior sd. (With N effective
    samples the Monte Carlo error of this quantity is about 1/sqrt(N) per dim.)

    Args:
        samples: ``(n, dim)`` or ``(..., dim)``.
        mean: ``(dim,)`` true mean.
        cov_or_std: ``(dim, dim)`` true covariance (its diagonal is used),
            ``(dim,)`` true standard deviations, or a scalar sd.
        reduction: ``"max"`` or ``"rms"``.
    Returns:
        A float.
    """
    x = _samples(samples, "samples")
    dim = x.shape[-1]
    mu = _like(mean, x, "mean", (dim,))
    scale = torch.as_tensor(cov_or_std, dtype=x.dtype, device=x.device)
    if scale.ndim == 2:
        scale = _like(scale, x, "cov_or_std", (dim, dim)).diagonal().sqrt()
    elif scale.ndim == 0:
        scale = scale.expand(dim)
    elif tuple(scale.shape) != (dim,):
        raise ValueError(f"cov_or_std must be (dim, dim), (dim,) or scalar, got {tuple(scale.shape)}")
    if not bool((scale > 0).all()):
        raise ValueError("cov_or_std must give positive standard deviations")
    z = (x.mean(0) - mu).abs() / scale
    if reduction == "max":
        return float(z.max())
    if reduction == "rms":
        return float(z.square().mean().sqrt())
    raise ValueError(f"reduction must be 'max' or 'rms', got {reduction!r}")


def cov_error(samples, cov) -> float:
    """Relative Frobenius error of the sample covariance: ``||C_hat - C||_F / ||C||_F``.

    ``C_hat`` is the unbiased sample covariance (divisor n - 1).

    Args:
        samples: ``(n, dim)`` or ``(..., dim)``, ``n >= 2``.
        cov: ``(dim, dim)`` true covariance.
    Returns:
        A float.
    """
    x = _samples(samples, "samples")
    if x.shape[0] < 2:
        raise ValueError(f"samples needs at least 2 rows for a covariance, got {x.shape[0]}")
    dim = x.shape[-1]
    c = _like(cov, x, "cov", (dim, dim))
    centred = x - x.mean(0)
    c_hat = centred.T @ centred / (x.shape[0] - 1)
    return float(torch.linalg.matrix_norm(c_hat - c) / torch.linalg.matrix_norm(c))


# ---------------------------------------------------------------------------
# Sliced Wasserstein-2


def wasserstein2_1d(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Exact squared W2 between 1-D empirical distributions, batched over rows.

    ``W2^2 = int_0^1 (F_a^{-1}(u) - F_b^{-1}(u))^2 du`` with the empirical
    quantile functions (step functions with steps at i/n and j/m); the integral
    is summed exactly over the merged steps, so ``n != m`` needs no resampling.

    Args:
        a: ``(batch, n)``, b: ``(batch, m)``.
    Returns:
        ``(batch,)``.
    """
    a, _ = torch.sort(a, dim=-1)
    b, _ = torch.sort(b, dim=-1)
    n, m = a.shape[-1], b.shape[-1]
    if n == m:
        return (a - b).square().mean(-1)
    # Merged breakpoints i/n, j/m in exact integer arithmetic on the grid 1/(n m).
    ticks = torch.unique(torch.cat([
        torch.arange(1, n + 1, device=a.device) * m, torch.arange(1, m + 1, device=a.device) * n,
    ]))
    widths = torch.diff(ticks, prepend=ticks.new_zeros(1)).to(a.dtype) / (n * m)
    # Interval (t_prev, t] uses quantile index ceil(t / m) - 1 of a, ceil(t / n) - 1 of b.
    ia = torch.div(ticks - 1, m, rounding_mode="floor")
    ib = torch.div(ticks - 1, n, rounding_mode="floor")
    return ((a[:, ia] - b[:, ib]).square() * widths).sum(-1)


def sliced_wasserstein2(a, b, num_projections: int = 128, generator=None) -> float:
    """Sliced Wasserstein-2 distance ``sqrt(E_theta W2^2(theta.a, theta.b))``.

    Directions ``theta`` are uniform on the unit sphere (normalized Gaussians
    from ``generator``); each 1-D W2 is exact (``wasserstein2_1d``). For
    isotropic Gaussians N(mu1, s1^2 I) and N(mu2, s2^2 I) in d dims the exact
    value is ``sqrt(|mu1 - mu2|^2 / d + (s1 - s2)^2)``.

    Args:
        a: ``(n, dim)``, b: ``(m, dim)`` (or ``(..., dim)``).
        num_projections: number of random directions.
        generator: ``torch.Generator`` on the samples' device, for reproducibility.
    Returns:
        A float.
    """
    a, b = _sample_pair(a, b)
    if num_projections < 1:
        raise ValueError(f"num_projections must be >= 1, got {num_projections}")
    theta = torch.randn(num_projections, a.shape[-1], generator=generator,
                        dtype=a.dtype, device=a.device)
    theta = theta / theta.norm(dim=-1, keepdim=True)
    return float(wasserstein2_1d(theta @ a.T, theta @ b.T).mean().sqrt())


# ---------------------------------------------------------------------------
# Maximum mean discrepancy


def _pairwise_sq(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    return (x.square().sum(-1)[:, None] + y.square().sum(-1)[None, :] - 2.0 * x @ y.T).clamp_min(0.0)


def median_bandwidth(a, b, max_points: int = 1000) -> float:
    """Median heuristic: the median Euclidean distance between distinct pooled points.

    Uses at most ``max_points`` points of the pooled sample (evenly strided from
    ``a`` and ``b``, half from each), so the cost stays bounded.

    Args:
        a: ``(n, dim)``, b: ``(m, dim)``.
    Returns:
        A float (> 0 unless all points coincide).
    """
    a = _samples(a, "a")
    b = _samples(b, "b").to(a)
    half = max(max_points // 2, 1)
    pooled = torch.cat([a[:: max(1, a.shape[0] // half)][:half], b[:: max(1, b.shape[0] // half)][:half]])
    d2 = _pairwise_sq(pooled, pooled)
    off_diagonal = d2[~torch.eye(pooled.shape[0], dtype=torch.bool, device=pooled.device)]
    return float(off_diagonal.sqrt().median())


def _kernel_mean(x: torch.Tensor, y: torch.Tensor, gamma: float, block: int,
                 skip_diagonal: bool) -> torch.Tensor:
    """Mean of exp(-gamma |x_i - y_j|^2) over pairs, in row blocks to bound memory."""
    total = x.new_zeros(())
    for start in range(0, x.shape[0], block):
        k = torch.exp(-gamma * _pairwise_sq(x[start:start + block], y))
        if skip_diagonal:
            rows = torch.arange(start, min(start + block, x.shape[0]), device=x.device)
            k[rows - start, rows] = 0.0
        total = total + k.sum()
    pairs = x.shape[0] * (y.shape[0] - 1) if skip_diagonal else x.shape[0] * y.shape[0]
    return total / pairs


def mmd(a, b, bandwidth: float | None = None, block: int = 2048) -> float:
    """Unbiased estimate of the squared maximum mean discrepancy, MMD^2.

    Kernel: Gaussian (RBF) ``k(x, y) = exp(-|x - y|^2 / (2 h^2))`` with
    bandwidth ``h`` (default: ``median_bandwidth(a, b)``). The estimator is
    the U-statistic of Gretton et al. (2012), Eq. 3:

        MMD_u^2 = 1/(n(n-1)) sum_{i!=j} k(a_i, a_j) + 1/(m(m-1)) sum_{i!=j} k(b_i, b_j)
                  - 2/(n m) sum_{i,j} k(a_i, b_j),

    which is unbiased, so it can be slightly negative when the two
    distributions agree. For N(mu1, s1^2 I) and N(mu2, s2^2 I) in d dims,
    ``E k(X, Y) = (h^2 / (h^2 + s1^2 + s2^2))^(d/2) exp(-|mu1 - mu2|^2 / (2 (h^2 + s1^2 + s2^2)))``.

    Args:
        a: ``(n, dim)``, b: ``(m, dim)`` with ``n, m >= 2``.
        bandwidth: ``h > 0``; ``None`` for the median heuristic.
        block: rows per kernel block (memory ~ block * max(n, m)).
    Returns:
        A float.
    """
    a, b = _sample_pair(a, b)
    if a.shape[0] < 2 or b.shape[0] < 2:
        raise ValueError("a and b need at least 2 samples each for the unbiased MMD")
    h = median_bandwidth(a, b) if bandwidth is None else float(bandwidth)
    if not h > 0.0:
        raise ValueError(f"bandwidth must be positive, got {h}")
    gamma = 1.0 / (2.0 * h * h)
    value = (_kernel_mean(a, a, gamma, block, True) + _kernel_mean(b, b, gamma, block, True)
             - 2.0 * _kernel_mean(a, b, gamma, block, False))
    return float(value)


# ---------------------------------------------------------------------------
# Densities on a 2-D grid


def _cell_centres(box, resolution, dtype, device) -> torch.Tensor:
    """(resolution, resolution, 2) cell centres; ``[ix, iy]`` indexes (x, y)."""
    xmin, xmax, ymin, ymax = box
    hx, hy = (xmax - xmin) / resolution, (ymax - ymin) / resolution
    xs = xmin + hx * (torch.arange(resolution, dtype=dtype, device=device) + 0.5)
    ys = ymin + hy * (torch.arange(resolution, dtype=dtype, device=device) + 0.5)
    return torch.stack(torch.meshgrid(xs, ys, indexing="ij"), dim=-1)


def density_grid(log_prob_fn: Callable, box=(-4.0, 4.0, -4.0, 4.0), resolution: int = 180,
                 dtype=None, device=None) -> torch.Tensor:
    """Cell probabilities of a 2-D density known up to a constant.

    ``p_ij = exp(log p(c_ij)) / sum_kl exp(log p(c_kl))`` at the cell centres
    ``c_ij`` (midpoint rule, normalized over the box's cells, so an unnormalized
    log-density or a model's ``-E(x)`` works as well).

    Args:
        log_prob_fn: maps ``(cells, 2)`` to ``(cells,)``; ``-inf`` is allowed
            (zero mass), NaN is not.
        box: ``(xmin, xmax, ymin, ymax)``.
        resolution: cells per axis.
        dtype, device: of the evaluation points (default dtype, cpu).
    Returns:
        ``(resolution, resolution)``, ``[ix, iy]`` order (first axis = x), sums to 1.
    """
    box, resolution = _box(box), _resolution(resolution)
    centres = _cell_centres(box, resolution, dtype or torch.get_default_dtype(), device)
    with torch.no_grad():
        log_p = torch.as_tensor(log_prob_fn(centres.reshape(-1, 2)))
    if tuple(log_p.shape) != (resolution * resolution,):
        raise ValueError(f"log_prob_fn must return shape ({resolution * resolution},), "
                         f"got {tuple(log_p.shape)}")
    if bool(torch.isnan(log_p).any()) or bool((log_p == math.inf).any()):
        raise ValueError("log_prob_fn returned NaN or +inf on the grid")
    if bool((log_p == -math.inf).all()):
        raise ValueError("log_prob_fn is -inf on every cell of the box")
    return torch.softmax(log_p.detach().reshape(-1), 0).reshape(resolution, resolution)


def grid_mode_mass(p, centres, radius: float, box=(-4.0, 4.0, -4.0, 4.0)) -> torch.Tensor:
    """Mass of a 2-D grid density within ``radius`` of each of ``centres``.

    Says whether a density holds the modes it should: a model that learns a
    ring where the truth has separate blobs keeps its KL moderate yet puts
    little mass in the disks around the true centres.

    Args:
        p: ``(resolution, resolution)`` cell probabilities in ``[ix, iy]`` order
            (``density_grid`` or ``histogram_grid``).
        centres: ``(K, 2)`` disk centres.
        radius: disk radius (> 0); a cell counts when its centre lies inside.
        box: the grid's ``(xmin, xmax, ymin, ymax)``.
    Returns:
        ``(K,)`` float64 masses (disks that overlap share their cells' mass).
    """
    p = torch.as_tensor(p)
    if p.ndim != 2 or p.shape[0] != p.shape[1]:
        raise ValueError(f"p must be a square (resolution, resolution) grid, got {tuple(p.shape)}")
    centres = torch.as_tensor(centres, dtype=torch.float64)
    if centres.ndim != 2 or centres.shape[1] != 2:
        raise ValueError(f"centres must have shape (K, 2), got {tuple(centres.shape)}")
    if not (math.isfinite(radius) and radius > 0):
        raise ValueError(f"radius must be > 0, got {radius}")
    cells = _cell_centres(_box(box), p.shape[0], torch.float64, p.device)
    inside = (cells[:, :, None, :] - centres.to(p.device)).norm(dim=-1) < radius  # (r, r, K)
    return (inside * p.double()[:, :, None]).sum((0, 1))


def histogram_grid(samples, box=(-4.0, 4.0, -4.0, 4.0), resolution: int = 180,
                   pseudocount: float = 0.0) -> torch.Tensor:
    """Cell frequencies of 2-D samples on the same cells as ``density_grid``.

    ``q_ij = (count_ij + pseudocount) / (n + pseudocount * resolution^2)``.
    Samples outside the box are counted in ``n`` but in no cell, so the grid
    sums to 1 minus the fraction outside; the grid metrics treat that missing
    mass as one extra "outside" cell. A positive ``pseudocount`` (additive,
    e.g. 0.5) keeps the KL finite where a cell happens to be empty.

    Args:
        samples: ``(n, 2)`` or ``(..., 2)``.
    Returns:
        ``(resolution, resolution)`` in ``[ix, iy]`` order.
    """
    box, resolution = _box(box), _resolution(resolution)
    x = _samples(samples, "samples")
    if x.shape[-1] != 2:
        raise ValueError(f"samples must have shape (n, 2), got {tuple(x.shape)}")
    if pseudocount < 0:
        raise ValueError(f"pseudocount must be >= 0, got {pseudocount}")
    xmin, xmax, ymin, ymax = box
    lo = torch.tensor([xmin, ymin], dtype=x.dtype, device=x.device)
    width = torch.tensor([xmax - xmin, ymax - ymin], dtype=x.dtype, device=x.device)
    cell = torch.floor((x - lo) / width * resolution).long()
    inside = ((cell >= 0) & (cell < resolution)).all(-1) & torch.isfinite(x).all(-1)
    flat = cell[inside, 0] * resolution + cell[inside, 1]
    counts = torch.bincount(flat, minlength=resolution * resolution).to(x.dtype)
    total = x.shape[0] + pseudocount * resolution * resolution
    return ((counts + pseudocount) / total).reshape(resolution, resolution)


def _grid(p, box, resolution, name: str) -> torch.Tensor:
    """A probability grid from a grid tensor or a log-density callable."""
    if callable(p):
        return density_grid(p, box, resolution)
    g = torch.as_tensor(p)
    if g.ndim != 2 or bool((g < 0).any()) or float(g.sum()) > 1.0 + 1e-6:
        raise ValueError(f"{name} must be a 2-D grid of cell probabilities (>= 0, sum <= 1)")
    return g.detach()


def _with_outside(p: torch.Tensor) -> torch.Tensor:
    """Append the mass outside the box as one extra cell: (r, r) -> (r*r + 1,).

    Outside mass below 1e-12 is rounding of a grid normalized over the box
    (1 - sum is ~1e-16 for one grid and 0 for another), not real mass, and is
    set to zero; otherwise it would make KL between two in-box grids infinite.
    """
    flat = p.reshape(-1)
    outside = (1.0 - flat.sum()).clamp_min(0.0)
    outside = torch.where(outside < 1e-12, torch.zeros_like(outside), outside)
    return torch.cat([flat, outside.reshape(1)])


def grid_kl(p_true, q_model, box=(-4.0, 4.0, -4.0, 4.0), resolution: int = 180) -> float:
    """KL(p_true || q_model) = sum_cells p log(p / q) on a 2-D grid.

    Each argument is either a probability grid (``density_grid``,
    ``histogram_grid``) or a log-density callable, turned into a grid with
    ``box`` and ``resolution``. Mass outside the box counts as one more cell.
    Returns ``inf`` where q is zero on a cell that p charges (use a
    ``pseudocount`` for histograms).

    Returns:
        A float (nats).
    """
    p = _with_outside(_grid(p_true, box, resolution, "p_true"))
    q = _with_outside(_grid(q_model, box, resolution, "q_model").to(p))
    if p.shape != q.shape:
        raise ValueError(f"p_true and q_model grids differ in shape: {p.shape} vs {q.shape}")
    charged = p > 0
    return float((p[charged] * (p[charged].log() - q[charged].log())).sum())


def grid_total_variation(p, q, box=(-4.0, 4.0, -4.0, 4.0), resolution: int = 180) -> float:
    """Total variation 0.5 * sum_cells |p - q| on a 2-D grid (outside mass as a cell).

    Arguments as in ``grid_kl``. Returns a float in [0, 1].
    """
    pg = _with_outside(_grid(p, box, resolution, "p"))
    qg = _with_outside(_grid(q, box, resolution, "q").to(pg))
    if pg.shape != qg.shape:
        raise ValueError(f"p and q grids differ in shape: {pg.shape} vs {qg.shape}")
    return float(0.5 * (pg - qg).abs().sum())


# ---------------------------------------------------------------------------
# Error against run time


class ErrorCurve(NamedTuple):
    """Error of growing chain prefixes: each field has shape ``(points,)``."""

    num_samples: np.ndarray  # prefix length (draws per chain)
    time: np.ndarray  # wall-clock seconds at which that prefix was complete
    error: np.ndarray  # error_fn on the prefix


def error_curve(draws, timestamps, error_fn: Callable, num_points: int = 20,
                min_samples: int = 10) -> ErrorCurve:
    """Error of the first k draws against the wall time at which they existed.

    Prefix lengths are log-spaced from ``min_samples`` to ``num_samples`` (for
    log-log plots of error against time).

    Args:
        draws: ``(num_samples, chains, dim)``.
        timestamps: ``(num_samples,)`` seconds (from the run's start) when each
            draw was produced, e.g. ``result.timestamps``.
        error_fn: maps a prefix ``(k, chains, dim)`` to a float; the metrics
            above accept it directly, e.g.
            ``lambda d: mean_error(d, target.mean, target.cov)``.
        num_points: at most this many prefixes (duplicates after rounding dropped).
        min_samples: shortest prefix.
    Returns:
        ``ErrorCurve(num_samples, time, error)``.
    """
    draws = torch.as_tensor(draws)
    if draws.ndim != 3:
        raise ValueError(f"draws must have shape (num_samples, chains, dim), got {tuple(draws.shape)}")
    times = np.asarray(torch.as_tensor(timestamps).detach().cpu(), dtype=np.float64)
    n = draws.shape[0]
    if times.shape != (n,):
        raise ValueError(f"timestamps must have shape ({n},), got {times.shape}")
    if num_points < 1:
        raise ValueError(f"num_points must be >= 1, got {num_points}")
    start = min(max(int(min_samples), 1), n)
    ks = np.unique(np.round(np.geomspace(start, n, num_points)).astype(np.int64))
    errors = np.array([float(error_fn(draws[:k])) for k in ks])
    return ErrorCurve(ks, times[ks - 1], errors)
