"""Paths through mirrors and glass as Metropolis light transport measures them.

A delta BSDF (mirror, smooth dielectric) makes ``f(x)`` of ``path_space.py`` a
distribution, so MLT measures specular paths in a measure of its own. Read the
path from the camera (Veach 1997, Sec. 8.3.2): a vertex ``x_i`` whose predecessor
``x_{i-1}`` is non-specular (or the pinhole) is *free*, measured by area; a vertex
after a specular vertex is *determined* by the two before it. The delta in
``f_s(x_{i-1})`` collapses the area integral over ``x_i``:
``int G(x_{i-1}, x_i) rho delta_sigma_perp(w - w_spec) dA(x_i) = rho``. So with

    mu~ = prod over free x_i of A(x_i)   (times the choice of branch, reflect or refract),

the path's value in ``mu~`` is the *generalized contribution*

    f~(x) = W G(x_0, x_1) prod_i [f_s(x_i) or the delta weight rho_i] prod_{free x_i, i >= 2} G(x_{i-1}, x_i) Le,

the geometry terms only on edges leaving non-specular vertices, visibility on
every edge, ``rho_i`` the mirror's reflectance, or the dielectric's Fresnel
``F`` (reflection) and ``(1 - F) eta^2`` (refraction, radiance scaling). It is
exactly the path tracer's ``f / p`` times the density of its free choices, so
the image ``int f~ d mu~`` is the measurement. Densities in ``mu~``: a free vertex
sampled by BSDF or camera ray has its area density; a determined vertex the
probability of its branch (``F`` or ``1 - F``, 1 for a mirror). Light-side sampling
(a vertex drawn from its successor) is an area density in ``mu~`` only where both
the vertex and its successor are non-specular: the Jacobian of a specular chain
is never needed because a mutation that would need it is not proposed.

A specular vertex whose predecessor moved no longer obeys its law: ``f~`` checks
the law (the sampled direction against the stored one) and is zero there.
Shapes: ``N`` paths of ``k`` vertices, ``x_0`` the pinhole (``path_space.Path``).
"""

from __future__ import annotations

import torch

from .path_space import Path, _contribution, _frames, _unit, light_ends, vertex_pdfs
from .sampling import coordinate_frame, dot, to_local, to_world

__all__ = ["specular_step", "generalized_contribution", "generalized_vertex_pdfs", "branch"]

# Law check: cosine between the stored and the re-sampled direction (float32 vertices
# a few ray offsets apart agree to ~1e-6; a moved predecessor misses by far more).
_LAW_COS = 1.0 - 1e-4


def branch(ng, w_prev, w_next):
    """``True`` where ``w_next`` leaves on the side of ``w_prev`` (reflection), ``(N,)``."""
    return dot(ng, w_prev) * dot(ng, w_next) > 0


def specular_step(scene, mat, ng, w_prev, reflect):
    """Follow a delta BSDF on the branch ``reflect (N,)`` for light arriving from ``w_prev``.

    Returns ``w_next (N, 3)`` (unit), the delta weight ``rho (N, 3)`` (radiance mode, the
    sampled weight times its lobe probability), the lobe probability ``(N,)`` and ``ok (N,)``
    (false where the branch does not exist: refraction under total internal reflection).
    """
    s, t = coordinate_frame(ng)
    wo = to_local(w_prev, s, t, ng)
    # The dielectric picks reflection when u < F: u = 0 forces it, u -> 1 refraction.
    u = torch.zeros(len(mat), 3, dtype=ng.dtype, device=ng.device)
    u[:, 0] = torch.where(reflect, 0.0, 1.0 - 1e-7)
    bs = scene.materials.sample(mat, wo, u, "radiance")
    w = to_world(bs.wi, s, t, ng)
    w = w / w.norm(dim=1, keepdim=True).clamp_min(1e-30)
    ok = (bs.pdf > 0) & (branch(ng, w_prev, w) == reflect)
    return w, bs.weight * bs.pdf[:, None], torch.where(ok, bs.pdf, 0.0), ok


def _delta_terms(scene, mat, ng, w_prev, w_next):
    """At specular vertices: ``rho (N, 3)`` and the lobe probability ``(N,)``, both zero where
    ``w_next`` breaks the law of reflection or refraction."""
    w, rho, lobe, ok = specular_step(scene, mat, ng, w_prev, branch(ng, w_prev, w_next))
    ok = ok & (dot(w, w_next) > _LAW_COS)
    return torch.where(ok[:, None], rho, 0.0), torch.where(ok, lobe, 0.0)


def generalized_contribution(scene, path: Path) -> torch.Tensor:
    """``f~(x)`` (module docstring) of every path, ``(N, 3)``, visibility included
    (``path_space._contribution`` with the delta weights of :func:`specular_step`)."""
    return _contribution(scene, path, _delta_terms)


def generalized_vertex_pdfs(scene, path: Path):
    """``vertex_pdfs`` with the densities of ``mu~``: ``p_cam`` of a vertex after a specular
    one is its branch probability (``vertex_pdfs`` writes the marker 1). ``(N, k + 1)`` each:
    ``p_cam, p_light, connectible``."""
    pc, pl, conn = vertex_pdfs(scene, path)
    if not bool(scene.materials.delta.any()):           # no specular vertex anywhere
        return pc, pl, conn
    _, ng, mat, delta = _frames(scene, path)            # ng: the shading normals here
    n, k, _ = path.points.shape
    x0 = scene.camera.position.expand(n, 3)
    _, sun, _ = light_ends(scene, path.prims[:, -1])
    pts = path.points.clone()
    if k >= 2:                                          # the sun: a point along its direction
        pts[:, -1] = torch.where(sun[:, None], pts[:, -2] + path.points[:, -1], pts[:, -1])
    xs = torch.cat([x0[:, None], pts], 1)
    pc = pc.clone()
    for i in range(1, k):                 # x_i specular: x_{i+1}'s density is the branch's
        rows = delta[:, i - 1].nonzero().squeeze(1)
        if rows.numel() == 0:
            continue
        w_prev, _ = _unit(xs[rows, i - 1] - xs[rows, i])
        w_next, _ = _unit(xs[rows, i + 1] - xs[rows, i])
        _, lobe = _delta_terms(scene, mat[rows, i - 1], ng[rows, i - 1], w_prev, w_next)
        pc[rows, i + 1] = lobe.to(pc.dtype)
    return pc, pl, conn
