"""Warps from the unit square to directions and points, with their densities.

Every random decision of the renderer goes through one of these functions, so a
light path is a deterministic (and, away from discontinuities, differentiable)
function of its primary samples ``u in [0, 1)^D``. Densities are with respect
to solid angle for directions and to area for points. Shapes: ``u`` is
``(..., 2)``, directions and points ``(..., 3)``, densities ``(...)``.

Vectors are ``(..., 3)`` tensors, but the renderer builds them with
:func:`vec3`, as views of ``(3, ...)`` storage ("structure of arrays"): torch
runs a CPU loop along the innermost storage axis, and an axis of length 3 there
makes broadcasts, ``where`` and dots several times slower than the same work
along the long axis of rays. Shapes and indexing are the same either way;
only :func:`take` (rows by index) and :func:`norm` must know, and do.

This file holds no scene knowledge: frames, warps and their pdfs only.
"""

from __future__ import annotations

import math

import torch

__all__ = [
    "vec3", "take", "norm", "coordinate_frame", "to_local", "to_world", "dot",
    "square_to_cosine_hemisphere", "cosine_hemisphere_pdf",
    "square_to_uniform_sphere", "uniform_sphere_pdf",
    "square_to_uniform_cone", "uniform_cone_pdf", "square_to_triangle",
]


def vec3(x: torch.Tensor, y: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    """Components ``(...)`` into vectors ``(..., 3)``, stored as ``(3, ...)`` (see above)."""
    return torch.stack([x, y, z], 0).movedim(0, -1)


def take(v: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Rows ``v[idx]``: ``v (K,)`` or ``(K, C)``, ``idx (N,)`` long -> ``(N,)`` or ``(N, C)``.

    Vectors in the layout of :func:`vec3` and small tables are gathered along
    the long axis (``index_select`` of whole narrow rows is slow), so the result
    comes out in that layout; other row-major tensors, row by row.
    """
    if v.dim() == 1:
        return v.index_select(0, idx)
    if v.stride(0) == 1 or v.shape[0] <= 256:
        return v.T.index_select(1, idx).T
    return v.index_select(0, idx)


def norm(v: torch.Tensor) -> torch.Tensor:
    """Euclidean length ``(...)`` of vectors ``(..., 3)``, fast in either layout."""
    return torch.sqrt(dot(v, v))


def dot(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Row-wise dot product: ``(..., 3), (..., 3) -> (...)``.

    Written as two fused multiply-adds: a reduction over a last dimension of
    size 3 is several times slower on CPU.
    """
    a, b = torch.broadcast_tensors(a, b)
    return torch.addcmul(torch.addcmul(a[..., 0] * b[..., 0], a[..., 1], b[..., 1]), a[..., 2], b[..., 2])


def coordinate_frame(n: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Two tangents ``s, t`` with ``(s, t, n)`` orthonormal and right-handed.

    Branch-free construction of Duff et al. 2017 ("Building an orthonormal
    basis, revisited"), continuous everywhere except on the ``n_z = 0`` seam it
    handles with ``copysign``. ``n``: ``(..., 3)`` unit vectors.
    """
    x, y, z = n.unbind(-1)
    sign = torch.copysign(torch.ones_like(z), z)
    a = -1.0 / (sign + z)
    b = x * y * a
    s = vec3(1.0 + sign * x * x * a, sign * b, -sign * x)
    t = vec3(b, sign + y * y * a, -y)
    return s, t


def to_local(v, s, t, n):
    """World vector ``(..., 3)`` into the frame ``(s, t, n)``: local ``z`` is along ``n``."""
    return vec3(dot(v, s), dot(v, t), dot(v, n))


def to_world(v, s, t, n):
    """Local vector ``(..., 3)`` in frame ``(s, t, n)`` back to world space."""
    return v[..., 0:1] * s + v[..., 1:2] * t + v[..., 2:3] * n


def square_to_cosine_hemisphere(u: torch.Tensor) -> torch.Tensor:
    """Cosine-weighted direction about +z: ``p(w) = cos(theta) / pi`` (Malley's method).

    ``u``: ``(..., 2)`` -> ``(..., 3)``. The radius ``sqrt(u_0)`` on the unit disk
    is lifted to the hemisphere, so the map is smooth inside the square.
    """
    ### BEGIN SOLUTION pathtrace.1
    r = torch.sqrt(u[..., 0])
    phi = 2.0 * math.pi * u[..., 1]
    z = torch.sqrt(torch.clamp(1.0 - u[..., 0], min=0.0))
    return vec3(r * torch.cos(phi), r * torch.sin(phi), z)
    ### END SOLUTION
    #: # TODO(pathtrace.1): a uniform point on the unit disk (radius sqrt(u0)), lifted to the hemisphere.
    #: raise NotImplementedError("pathtrace.1")


def cosine_hemisphere_pdf(w: torch.Tensor) -> torch.Tensor:
    """Solid-angle density of :func:`square_to_cosine_hemisphere`: ``max(cos, 0) / pi``."""
    return torch.clamp(w[..., 2], min=0.0) / math.pi


def square_to_uniform_sphere(u: torch.Tensor) -> torch.Tensor:
    """Uniform direction on the unit sphere, ``p = 1 / (4 pi)``. ``(..., 2) -> (..., 3)``."""
    z = 1.0 - 2.0 * u[..., 0]
    r = torch.sqrt(torch.clamp(1.0 - z * z, min=0.0))
    phi = 2.0 * math.pi * u[..., 1]
    return vec3(r * torch.cos(phi), r * torch.sin(phi), z)


def uniform_sphere_pdf(w: torch.Tensor) -> torch.Tensor:
    """Density of :func:`square_to_uniform_sphere`: ``1 / (4 pi)`` everywhere. ``(...)``."""
    return torch.full(w.shape[:-1], 1.0 / (4.0 * math.pi), dtype=w.dtype, device=w.device)


def square_to_uniform_cone(u: torch.Tensor, cos_max: float) -> torch.Tensor:
    """Uniform direction in the cone ``cos(theta) >= cos_max`` about +z.

    Density ``1 / (2 pi (1 - cos_max))``. ``(..., 2) -> (..., 3)``.
    """
    z = 1.0 - u[..., 0] * (1.0 - cos_max)
    r = torch.sqrt(torch.clamp(1.0 - z * z, min=0.0))
    phi = 2.0 * math.pi * u[..., 1]
    return vec3(r * torch.cos(phi), r * torch.sin(phi), z)


def uniform_cone_pdf(w: torch.Tensor, cos_max: float) -> torch.Tensor:
    """Density of :func:`square_to_uniform_cone` (zero outside the cone). ``(...)``."""
    inside = w[..., 2] >= cos_max
    return inside.to(w.dtype) / (2.0 * math.pi * (1.0 - cos_max))


def square_to_triangle(u: torch.Tensor) -> torch.Tensor:
    """Uniform barycentrics ``(b1, b2)`` on the triangle ``b1, b2 >= 0, b1 + b2 <= 1``.

    ``(..., 2) -> (..., 2)``; the point is ``p0 + b1 e1 + b2 e2``. Square-root
    warp (Shirley): uniform in area, so the density is ``1 / area``.
    """
    su = torch.sqrt(u[..., 0])
    return torch.stack([1.0 - su, u[..., 1] * su], -1)
