"""Perturbations through specular chains: lens, multi-chain and caustic (Veach 1997, Sec. 11.4.3).

Paths are measured in ``mu~`` with the generalized contribution ``f~`` of
``path_specular.py`` (free vertices by area, vertices after a specular one
determined). Write ``S`` for a specular vertex, ``D`` for a non-specular one,
``L`` the light vertex and ``E`` the pinhole; a path is read from the camera.
Every perturbation keeps the branch (reflect or refract) of each specular vertex
it re-traces, so ``y`` has the structure of ``x`` and the reverse move exists.

* **Lens perturbation**, paths ``E S* D (D|L) ...``: move the film point of ``x``
  by a Gaussian step, trace through the specular vertices to the first ``D``,
  join it to the kept next vertex. Only free vertex ``x_1`` moves (the rest of the
  chain is determined), the film step is symmetric, so
  ``T(y -> x) / T(x -> y) = p_cam(x_1) / p_cam(y_1)``.
* **Multi-chain perturbation**, paths ``E S* D S+ ...``: as the lens perturbation,
  but at each ``D`` whose successor is specular the direction to that successor
  is rotated by a random angle (below) and traced on through the next chain, until
  a ``D`` whose successor is non-specular, which is joined. Each rotated direction
  moves one free vertex ``x_{j+1}`` (the successor of the ``D`` vertex ``x_j``); its area
  density is ``p(w' | w) |cos_{j+1}| / |x_j - x_{j+1}|^2`` with ``p`` symmetric, so each
  chain multiplies the ratio by ``(|cos x_{j+1}| / d_x^2) / (|cos y_{j+1}| / d_y^2)``.
* **Caustic perturbation**, paths ``E D S+ (D|L) ...``: keep ``x_s`` (the first non-
  specular vertex after the chain), rotate its direction to ``x_{s-1}``, trace back
  through the chain to a new ``D`` vertex ``y_1`` and join it to the pinhole. Here
  ``x_s`` is fixed although in ``mu~`` it is determined by ``(x_1, x_2)``: the move
  lives in the coordinates ``(x_s, w_s)``. Étendue is conserved along specular
  chains, ``dA(x_1) dsigma_perp(w_1) = dA(x_s) dsigma_perp(w_s)`` (up to the squared
  index ratio, the same for ``x`` and ``y``: same branches), and
  ``dA(x_2) = dsigma_perp(w_1) / G(x_1, x_2)``, so
  ``d mu~ = dA(x_s) |cos_s| dsigma(w_s) / G(x_1, x_2)``. In ``(x_s, w_s)`` the rotation
  is symmetric, hence ``T(y -> x) / T(x -> y)`` in ``mu~`` is
  ``(|cos_s(y)| / G(y_1, y_2)) / (|cos_s(x)| / G(x_1, x_2))``; no Jacobian of the
  chain is ever evaluated.

The random rotation (Veach's): angle ``theta`` log-uniform on ``[theta_min, theta_max]``,
azimuth uniform. Its solid-angle density depends only on the angle between ``w`` and
``w'``: symmetric. A chain whose path has not the move's structure, or whose re-traced
vertices change type, makes an invalid proposal (the chain stays): the move's kernel is
the identity there, which keeps detailed balance. Shapes: ``C`` chains, ``K`` the depth.
"""

from __future__ import annotations

import math

import torch

from .geometry import offset_origin
from .path_space import light_ends, shading_normals
from .path_specular import branch, specular_step
from .sampling import coordinate_frame, dot, norm

__all__ = ["path_structure", "rotate", "lens_chain_perturbation", "caustic_perturbation"]


def _unit(v):
    d = norm(v)
    return v / d.clamp_min(1e-30)[:, None], d


def path_structure(scene, points, prims, length):
    """Per vertex ``x_1 .. x_K``: ``delta (C, K)`` (specular, false past the end and at a point
    or sun end), ``reflect (C, K)`` (the branch of specular vertices, about the shading normal)
    and geometric normals ``(C, K, 3)``."""
    c, kmax = prims.shape
    live = torch.arange(kmax, device=prims.device)[None, :] < length[:, None]
    surf = prims >= 0
    pr = prims.clamp(min=0)
    delta = scene.materials.delta[scene.prim_material[pr]] & live & surf
    ng = scene.geometry.normal(points.reshape(-1, 3), pr.reshape(-1)).reshape(c, kmax, 3)
    ns = shading_normals(scene, points.reshape(-1, 3), pr.reshape(-1), ng.reshape(-1, 3)).reshape(c, kmax, 3)
    x0 = scene.camera.position.expand(c, 1, 3)
    xs = torch.cat([x0, points], 1)
    nxt = torch.cat([points[:, 1:], points[:, -1:]], 1)
    # Towards a sun end the stored vertex is a direction.
    _, sun, _ = light_ends(scene, prims.gather(1, (length - 1).clamp(min=0)[:, None]).squeeze(1))
    last = torch.arange(kmax, device=prims.device)[None, :] == (length - 2)[:, None]
    to_next = torch.where((last & sun[:, None])[..., None], nxt, nxt - points)
    refl = branch(ns.reshape(-1, 3), (xs[:, :-1] - points).reshape(-1, 3),
                  to_next.reshape(-1, 3)).reshape(c, kmax)
    return delta, refl, ng


def rotate(w, gen, theta_min: float, theta_max: float):
    """Rotate unit ``w (N, 3)`` by ``theta`` log-uniform on ``[theta_min, theta_max]`` about a
    uniform azimuth: a kernel symmetric in ``w, w'``. Returns ``(N, 3)``."""
    u = torch.rand(len(w), 2, generator=gen, device=w.device, dtype=torch.float64)
    theta = (theta_max * (theta_min / theta_max) ** u[:, 0]).to(w.dtype)
    phi = (2 * math.pi * u[:, 1]).to(w.dtype)
    s, t = coordinate_frame(w)
    out = (torch.cos(theta)[:, None] * w + torch.sin(theta)[:, None]
           * (torch.cos(phi)[:, None] * s + torch.sin(phi)[:, None] * t))
    return out / norm(out).clamp_min(1e-30)[:, None]


def _hit(scene, o, n_o, d):
    o = offset_origin(o, n_o, d, scene.geometry.extent)
    t, prim = scene.geometry.intersect(o, d, scene.features.spheres)
    ok = prim >= 0
    prim = prim.clamp(min=0)
    q = o + torch.where(ok, t, 0.0)[:, None] * d
    return q, prim, ok


def _area_term(x, nx_next, x_next):
    """``|cos at x_next| / |x - x_next|^2`` ``(N,)``: solid angle at ``x`` to area at ``x_next``."""
    w, d = _unit(x_next - x)
    return dot(nx_next, w).abs() / (d * d).clamp_min(1e-30)


def lens_chain_perturbation(scene, points, prims, length, gen, sigma_pixels: float,
                            multi: bool, theta=(1e-4, 0.1)):
    """The lens (``multi=False``, paths ``E S* D (D|L)``) or multi-chain (``multi=True``, paths
    ``E S* D S+ ...``) perturbation. Returns ``points, prims, valid (C,)`` and ``log_extra (C,)``,
    the multi-chain's area terms of ``log T(y -> x) - log T(x -> y)`` (the film term
    ``log p_cam(x_1) - log p_cam(y_1)`` is the caller's, from the vertex densities)."""
    c, kmax = prims.shape
    dev, dt = points.device, points.dtype
    cam = scene.camera
    delta, refl, ng = path_structure(scene, points, prims, length)
    ar = torch.arange(kmax, device=dev)
    free = ~delta & (ar[None, :] < length[:, None])
    j = torch.where(free, ar[None, :], kmax).amin(1)                 # first D (index), K if none
    succ_spec = delta.gather(1, (j + 1).clamp(max=kmax - 1)[:, None]).squeeze(1) & (j + 1 < length)
    applies = (j < length) & (succ_spec if multi else ~succ_spec)
    film, vis, _, _, _ = cam.project(points[:, 0])
    step = torch.randn(c, 2, generator=gen, device=dev, dtype=dt) * sigma_pixels / torch.tensor(
        [cam.width, cam.height], dtype=dt, device=dev)
    f2 = film + step
    valid = applies & vis & (f2 >= 0).all(1) & (f2 < 1).all(1)
    o, d = cam.generate_ray(f2.clamp(0.0, 1.0 - 1e-7))
    o = o.expand(c, 3).clone()
    n_o = torch.zeros_like(o)
    out_p, out_prim = points.clone(), prims.clone()
    extra = torch.zeros(c, dtype=torch.float64, device=dev)
    pending = torch.zeros(c, dtype=torch.bool, device=dev)          # last direction was rotated
    _, sun_end, _ = light_ends(scene, prims.gather(1, (length - 1).clamp(min=0)[:, None]).squeeze(1))
    active = valid.clone()
    for i in range(kmax):
        rows = active.nonzero().squeeze(1)
        if rows.numel() == 0:
            break
        q, qprim, ok = _hit(scene, o[rows], n_o[rows], d[rows])
        # The sun ends the path: the ray must leave the scene (its direction the new vertex).
        to_sun = sun_end[rows] & (i == length[rows] - 1)
        q = torch.where(to_sun[:, None], d[rows], q)
        qprim = torch.where(to_sun, prims[rows, i], qprim)
        ok = torch.where(to_sun, ~ok, ok & (qprim >= 0))
        nq = scene.geometry.normal(q, qprim.clamp(min=0), scene.features.spheres)
        spec = scene.materials.delta[scene.prim_material[qprim.clamp(min=0)]] & ~to_sun
        ok = ok & (spec == delta[rows, i]) & (i < length[rows])
        out_p[rows, i], out_prim[rows, i] = q, qprim
        pr = pending[rows]
        if pr.any():                      # area density of the rotated direction's vertex
            a = rows[pr]
            extra[a] += (torch.log(_area_term(points[a, i - 1], ng[a, i], points[a, i]))
                         - torch.log(_area_term(out_p[a, i - 1], nq[pr], q[pr]))).double()
            pending[a] = False
        valid[rows] &= ok
        go_on = ok & spec
        s_rows = rows[go_on]
        if s_rows.numel():                # through a specular vertex, on x's branch
            w, _, _, okw = specular_step(scene, scene.prim_material[out_prim[s_rows, i]],
                                         shading_normals(scene, q[go_on], qprim[go_on], nq[go_on]),
                                         -d[s_rows], refl[s_rows, i])
            valid[s_rows] &= okw
            o[s_rows], n_o[s_rows], d[s_rows] = q[go_on], nq[go_on], w
        # A D vertex: joined to the kept successor, or (multi-chain) rotated on into a chain.
        at_d = ok & ~spec
        rot = at_d & (i + 1 < length[rows]) & delta[rows, (i + 1) if i + 1 < kmax else i]
        r_rows = rows[rot]
        if r_rows.numel():
            if not multi:
                valid[r_rows] = False
            else:
                w_x, _ = _unit(points[r_rows, i + 1] - points[r_rows, i])
                o[r_rows], n_o[r_rows], d[r_rows] = q[rot], nq[rot], rotate(w_x, gen, *theta)
                pending[r_rows] = True
        active[rows] = go_on | (rot if multi else torch.zeros_like(rot))
        active &= valid
    return out_p, out_prim, valid, extra


def caustic_perturbation(scene, points, prims, length, gen, theta=(1e-4, 0.1)):
    """The caustic perturbation of paths ``E D S+ (D|L) ...`` (module docstring). Returns
    ``points, prims, valid (C,)`` and ``log T(y -> x) - log T(x -> y)`` ``(C,)``."""
    c, kmax = prims.shape
    dev = points.device
    delta, refl, ng = path_structure(scene, points, prims, length)
    ar = torch.arange(kmax, device=dev)
    later_free = ~delta & (ar[None, :] >= 1) & (ar[None, :] < length[:, None])
    s = torch.where(later_free, ar[None, :], kmax).amin(1)         # index of x_s
    # x_s kept as a point with a normal: not a point light or the sun.
    applies = (length >= 3) & ~delta[:, 0] & delta[:, 1] & (s < length) & (
        prims.gather(1, s.clamp(max=kmax - 1)[:, None]).squeeze(1) >= 0)
    rows_all = torch.arange(c, device=dev)
    sc = s.clamp(max=kmax - 1)
    xs, ns = points[rows_all, sc], ng[rows_all, sc]
    w_x, _ = _unit(points[rows_all, (sc - 1).clamp(min=0)] - xs)
    d = rotate(w_x, gen, *theta)
    o, n_o = xs.clone(), ns.clone()
    out_p, out_prim = points.clone(), prims.clone()
    valid = applies & (dot(ns, d) * dot(ns, w_x) > 0)              # leave on the same side
    active = valid.clone()
    for i in range(kmax - 2, -1, -1):                              # y_{s-1} down to y_1
        rows = (active & (i < s)).nonzero().squeeze(1)
        if rows.numel() == 0:
            continue
        q, qprim, ok = _hit(scene, o[rows], n_o[rows], d[rows])
        nq = scene.geometry.normal(q, qprim, scene.features.spheres)
        spec = scene.materials.delta[scene.prim_material[qprim]]
        ok = ok & (spec == delta[rows, i])
        out_p[rows, i], out_prim[rows, i] = q, qprim
        valid[rows] &= ok
        go = ok & spec
        g_rows = rows[go]
        if g_rows.numel():
            w, _, _, okw = specular_step(scene, scene.prim_material[qprim[go]],
                                         shading_normals(scene, q[go], qprim[go], nq[go]), -d[g_rows],
                                         refl[g_rows, i])
            valid[g_rows] &= okw
            o[g_rows], n_o[g_rows], d[g_rows] = q[go], nq[go], w
        active[rows] = go
        active &= valid

    def ratio_term(p, n):                  # |cos_s| / G(x_1, x_2), as a log
        w12, d12 = _unit(p[:, 1] - p[:, 0])
        g = dot(n[:, 0], w12).abs() * dot(n[:, 1], w12).abs() / (d12 * d12).clamp_min(1e-30)
        w_s, _ = _unit(p[rows_all, (sc - 1).clamp(min=0)] - p[rows_all, sc])
        cos_s = dot(n[rows_all, sc], w_s).abs()
        return torch.log(cos_s.double().clamp_min(1e-300)) - torch.log(g.double().clamp_min(1e-300))
    ny = scene.geometry.normal(out_p.reshape(-1, 3), out_prim.reshape(-1).clamp(min=0)).reshape(c, kmax, 3)
    log_t = ratio_term(out_p, ny) - ratio_term(points, ng)
    return out_p, out_prim, valid, torch.where(valid, log_t, 0.0)
