"""Path-space mutations of Metropolis light transport, with their transition densities.

Veach & Guibas 1997 (the course's Fig. 7). A chain's state is a path
``x_1 .. x_k`` (``x_0`` the pinhole, ``x_k`` on a light: an area light, or a point
light or the sun as ``path_space.light_ends`` stores them) stored padded:
``points (C, K, 3)``, ``prims (C, K)``, ``length (C,)``. Each mutation returns
the proposed paths and ``log T(y -> x) - log T(x -> y)``, so that the
Metropolis ratio ``f(y) T(y -> x) / (f(x) T(x -> y))`` is exact; all
densities are in the area-product measure and come from
``path_space.vertex_pdfs`` (the densities BDPT weights with).

* **Bidirectional mutation.** Keep ``x_0 .. x_l``, delete the ``d`` vertices after
  ``x_l``, insert ``n`` new ones: ``t'`` traced from ``x_l`` by BSDF sampling (from
  the camera when ``l = 0``), ``s' = n - t'`` traced back from the kept suffix (from
  a new light vertex when the suffix is empty), then joined. ``l`` is uniform in
  ``0 .. k``, ``d`` uniform in ``0 .. min(D, k - l)``, ``n`` uniform over
  ``{d - 1, d, d + 1}`` within the depth limits (never ``d = n = 0``, never above
  ``D``) and ``t'`` uniform in ``0 .. n``. ``T(x -> y)`` sums the densities of
  every split ``t'`` that makes ``y`` (Veach 1997, Sec. 11.4.2). A new light vertex
  is drawn as a light subpath starts (by area on area lights, a point light with its
  selection probability, the sun's direction in its cone) and the vertex after it by
  emission (``path_space.emission_pdf``); nothing is inserted after a point light or
  the sun, and a camera-side step that ends ``y`` may leave the scene towards the sun.
  Directions are sampled about the shading normals, as the path tracer does.
* **Lens perturbation.** Move ``x_1``'s film point by a Gaussian step of
  ``sigma`` pixels and re-trace the camera ray; the rest is kept. The step is
  symmetric on the film, so ``T(y -> x) / T(x -> y) = p_1(x_1) / p_1(y_1)`` with
  ``p_1`` the camera ray's area density.

Specular vertices (mirrors, glass): densities and ``f`` are those of the measure
``mu~`` of ``path_specular.py``. The camera side of a bidirectional mutation traces
through specular vertices (a determined vertex has its branch probability); a split
that would join at a specular vertex, trace the light side through one, or re-trace
the vertices before a kept specular vertex has density zero (:func:`split_allowed`):
it is never proposed (the chain stays) and never counted in ``T``. The lens
perturbation here moves ``x_1`` only (paths ``E D (D|L)``); the perturbations through
specular chains are ``mlt_chains.py``'s. Shapes: ``C`` chains, ``K = max_depth``.
"""

from __future__ import annotations

import math

import torch

from .bdpt import _light_prims, _sun_emitter
from .geometry import offset_origin
from .path_space import Path, emission_pdf, light_ends, light_vertex_pdf, shading_normals
from .path_specular import generalized_vertex_pdfs
from .sampling import (
    coordinate_frame,
    dot,
    norm,
    square_to_cosine_hemisphere,
    square_to_uniform_sphere,
    to_local,
    to_world,
    vec3,
)

__all__ = ["by_length", "path_pdfs", "path_densities", "split_allowed", "bidirectional_mutation", "bidirectional_log_t",
           "lens_perturbation"]


def _unit(v):
    d = norm(v)
    return v / d.clamp_min(1e-30)[:, None], d


def by_length(length, fn, out_shapes, dtype):
    """Apply ``fn(rows, k)`` to the rows of each path length ``k`` and scatter the results
    into zero tensors of shapes ``out_shapes`` (a loop over lengths, not chains)."""
    outs = [torch.zeros(s, dtype=dtype, device=length.device) for s in out_shapes]
    for k in torch.unique(length).tolist():
        if k < 1:
            continue
        rows = (length == k).nonzero().squeeze(1)
        for o, v in zip(outs, fn(rows, k)):
            o[rows, :v.shape[1]] = v.to(dtype) if v.dim() == 2 else v.to(dtype)[:, None]
    return outs


def path_densities(scene, points, prims, length):
    """``p_cam, p_light (C, K + 1)`` and ``connectible (C, K + 1)`` of padded paths (ones and
    true past the end), in the measure of ``path_specular.py``: ``p_cam`` after a specular
    vertex is the probability of its branch."""
    c, kmax = prims.shape

    def fn(rows, k):
        pc, pl, conn = generalized_vertex_pdfs(scene, Path(points[rows, :k], prims[rows, :k]))
        pad = torch.ones(len(rows), kmax - k, dtype=pc.dtype, device=pc.device)
        return torch.cat([pc, pad], 1), torch.cat([pl, pad], 1), torch.cat([conn.to(pc.dtype), pad], 1)
    pc, pl, conn = by_length(length, fn, [(c, kmax + 1)] * 3, torch.float64)
    conn[length == 0] = 1.0
    return pc, pl, conn > 0.5


def path_pdfs(scene, points, prims, length):
    """``p_cam, p_light (C, K + 1)`` of :func:`path_densities`."""
    return path_densities(scene, points, prims, length)[:2]


def split_allowed(conn_to, l, n, k_to, width):
    """``(C, width)``: which splits ``t' = 0 .. width - 1`` of a bidirectional mutation can make
    ``y`` (connectibility ``conn_to (C, K + 1)``, length ``k_to``) in the measure of
    ``path_specular.py``: the joined pair ``y_J, y_{J+1}`` (``J = l + t'``), every light-side
    vertex and the kept vertex they were traced from, ``y_J .. y_{min(l + n + 1, k_to)}``, are
    non-specular. A split with no join (it reaches the light from the camera) always can."""
    bad = torch.cat([torch.zeros_like(conn_to[:, :1], dtype=torch.long), (~conn_to).long().cumsum(1)], 1)
    t = torch.arange(width, device=l.device)[None, :]
    lo = (l[:, None] + t).clamp(max=conn_to.shape[1] - 1)
    hi = torch.minimum(l + n + 1, k_to)[:, None].expand_as(lo).clamp(max=conn_to.shape[1] - 1)
    count = bad.gather(1, hi + 1) - bad.gather(1, lo)
    return count == 0


# -- bidirectional mutation --------------------------------------------------------------------

def _insert_counts(d, k, max_delete, max_depth):
    """Candidates ``n = d - 1, d, d + 1`` as ``(C, 3)`` and which are allowed."""
    n = d[:, None] + torch.tensor([-1, 0, 1], device=d.device)
    k_new = k[:, None] - d[:, None] + n
    ok = (n >= 0) & (n <= max_delete) & (k_new >= 1) & (k_new <= max_depth) & ~((d[:, None] == 0) & (n == 0))
    return n, ok


def bidirectional_log_t(pc_to, pl_to, k_from, l, d, n, max_delete, max_depth, conn_to=None):
    """``log T(x -> y)`` ``(C,)`` of the move deleting ``d`` vertices after ``x_l`` of ``x``
    (length ``k_from``) and inserting ``n``; ``pc_to, pl_to (C, K + 1)`` are ``y``'s vertex
    densities (the new vertices are ``y_{l+1} .. y_{l+n}``); ``conn_to (C, K + 1)``, where given,
    drops the splits :func:`split_allowed` rules out (paths with specular vertices)."""
    dt = pc_to.dtype
    log_pd = -torch.log((k_from + 1).to(dt)) - torch.log((torch.minimum(
        torch.full_like(k_from, max_delete), k_from - l) + 1).to(dt))
    _, ok = _insert_counts(d, k_from, max_delete, max_depth)
    log_pn = -torch.log(ok.sum(1).clamp_min(1).to(dt))
    width = max_delete + 2
    j = torch.arange(1, width, device=l.device)                                  # new vertex j
    idx = (l[:, None] + j).clamp(max=pc_to.shape[1] - 1)
    new = j[None, :] <= n[:, None]
    pc = torch.where(new, pc_to.gather(1, idx), torch.ones_like(idx, dtype=dt))
    pl = torch.where(new, pl_to.gather(1, idx), torch.ones_like(idx, dtype=dt))
    one = torch.ones_like(pc[:, :1])
    cam = torch.cumprod(torch.cat([one, pc], 1), 1)                      # cam[:, t] = prod_{j <= t}
    light = torch.cumprod(torch.cat([one, pl.flip(1)], 1), 1).flip(1)    # light[:, t] = prod_{j > t}
    t = torch.arange(width, device=l.device)
    use = t[None, :] <= n[:, None]
    if conn_to is not None:
        use = use & split_allowed(conn_to, l, n, k_from - d + n, width)
    split = torch.where(use, cam * light, torch.zeros_like(cam)).sum(1)
    return log_pd + log_pn + torch.log(split / (n + 1).to(dt))


def _trace(scene, o, d):
    """Nearest hits ``(point, prim, ok)`` of rays ``o, d`` ``(m, 3)``."""
    t, prim = scene.geometry.intersect(o, d, scene.features.spheres)
    ok = prim >= 0
    t = torch.where(ok, t, 0.0)
    return o + t[:, None] * d, prim.clamp(min=0), ok


def _bsdf_step(scene, p, prim, w_from, u, to_sun=None):
    """Sample a direction at surface points ``p`` (arrived along ``-w_from``) about the shading
    normal, as the path tracer does, and trace it. ``to_sun (m,)``: rows whose ray may leave
    the scene, ending the path on the sun (the vertex is then the direction, its primitive
    ``-1 - e``). Returns ``q, qprim, ok, pdf_w, wi, escaped``."""
    prim = prim.clamp(min=0)             # a light end is never scattered from (those rows are invalid)
    ng = scene.geometry.normal(p, prim, scene.features.spheres)
    ns = shading_normals(scene, p, prim, ng)
    s, t = coordinate_frame(ns)
    mat = scene.prim_material[prim]
    bs = scene.materials.sample(mat, to_local(w_from, s, t, ns), u, "radiance")
    wi = to_world(bs.wi, s, t, ns)
    wi = wi / norm(wi).clamp_min(1e-30)[:, None]
    q, qprim, ok = _trace(scene, offset_origin(p, ng, wi, scene.geometry.extent), wi)
    escaped = torch.zeros_like(ok)
    if to_sun is not None:
        escaped = to_sun & ~ok
        q = torch.where(escaped[:, None], wi, q)
        qprim = torch.where(escaped, -1 - _sun_emitter(scene.lights, wi), qprim)
        ok = ok | escaped
    return q, qprim, ok & (bs.pdf > 0), bs.pdf, wi, escaped


def _area(pdf_w, p, q, qprim, scene):
    nq = scene.geometry.normal(q, qprim.clamp(min=0), scene.features.spheres)
    w, dist = _unit(q - p)
    return pdf_w * dot(nq, w).abs() / (dist * dist).clamp_min(1e-30)


def _emit_from(scene, y, yprim, u):
    """The vertex after a light vertex ``y`` (primitive ``yprim``; for the sun ``y`` is its
    direction), as a light subpath draws it from ``u (m, 5)``: cosine-weighted from an area
    light (on a face chosen by ``u[:, 2]`` if the light is two-sided), uniform directions from
    a point light, parallel rays through a disk of the scene's bounding radius from the sun.
    Returns ``q, qprim, ok`` and its area density (``path_space.emission_pdf``)."""
    lights = scene.lights
    point, sun, _ = light_ends(scene, yprim)
    surf = yprim >= 0
    ny = torch.where(surf[:, None], scene.geometry.normal(y, yprim.clamp(min=0), scene.features.spheres), 0.0)
    if lights.two_sided:
        back = lights.prim_two_sided[yprim.clamp(min=0)] & surf & (u[:, 2] < 0.5)
        ny = torch.where(back[:, None], -ny, ny)
    s_, t_ = coordinate_frame(ny)
    w = to_world(square_to_cosine_hemisphere(u[:, 3:5]), s_, t_, ny)
    o = offset_origin(y, ny, w, scene.geometry.extent)
    if lights.n_point:
        w = torch.where(point[:, None], square_to_uniform_sphere(u[:, 3:5]), w)
        o = torch.where(point[:, None], y, o)
    if lights.n_sun:
        center, radius = lights.bounds
        fs, ft = coordinate_frame(y)
        r = radius * torch.sqrt(u[:, 3])
        phi = 2.0 * math.pi * u[:, 4]
        disk = to_world(vec3(r * torch.cos(phi), r * torch.sin(phi), torch.full_like(r, radius)), fs, ft, y)
        w = torch.where(sun[:, None], -y, w)
        o = torch.where(sun[:, None], disk + center, o)
    q, qprim, ok = _trace(scene, o, w)
    nq = scene.geometry.normal(q, qprim, scene.features.spheres)
    return q, qprim, ok, emission_pdf(scene, yprim, y, ny, q, nq).double()


def bidirectional_mutation(scene, points, prims, length, gen, max_delete: int, max_depth: int):
    """Propose ``y`` from ``x`` by the bidirectional mutation.

    Returns ``points, prims, length`` of ``y`` (``(C, K, 3)``, ``(C, K)``, ``(C,)``), ``valid
    (C,)`` (false where a traced ray left the scene), the choices ``(l, d, n, t')`` and
    the log area density of the generated vertices as sampled along the split ``t'`` (for
    tests: it is the ``t'`` term of :func:`bidirectional_log_t`).
    """
    c, kmax, _ = points.shape
    dev, dt = points.device, points.dtype
    cam, lights = scene.camera, scene.lights
    k = length
    r = torch.rand(c, 4, generator=gen, device=dev, dtype=torch.float64)
    l = (r[:, 0] * (k + 1)).long().clamp(max=k)
    dmax = torch.minimum(torch.full_like(k, max_delete), k - l)
    d = (r[:, 1] * (dmax + 1)).long().clamp(max=dmax)
    cand, ok = _insert_counts(d, k, max_delete, max_depth)
    pick = (r[:, 2] * ok.sum(1)).long().clamp(max=ok.sum(1) - 1)
    order = torch.cumsum(ok.long(), 1) - 1
    n = torch.where(ok & (order == pick[:, None]), cand, 0).sum(1)
    tc = (r[:, 3] * (n + 1)).long().clamp(max=n)                      # t': camera-side count
    sc = n - tc
    m = l + d + 1                                                     # suffix starts at x_m
    k_new = k - d + n
    width = max_delete + 1
    u = torch.rand(c, 2 * width, 5, generator=gen, device=dev, dtype=dt)
    new_p = points.new_zeros(c, width + 1, 3)                         # new vertex j at slot j
    new_prim = prims.new_zeros(c, width + 1)
    valid = torch.ones(c, dtype=torch.bool, device=dev)
    log_gen = torch.zeros(c, dtype=torch.float64, device=dev)
    x0 = cam.position.expand(c, 3)
    point_end, sun_end, _ = light_ends(scene, prims.gather(1, (k - 1).clamp(min=0)[:, None]).squeeze(1))
    # Nothing is inserted after a point light or the sun: they end every path.
    valid &= ~((l == k) & (point_end | sun_end))
    # With a sun, the camera side's last new vertex may leave the scene towards it when it
    # ends y (no kept suffix and no light side).
    sun_last = (m > k) & (sc == 0) if "sun" in scene.features.emitters else None

    def vertex(i):          # x_i of the current paths (x_0 the pinhole), (C, 3) and prims
        ii = (i - 1).clamp(0, kmax - 1)
        p = points.gather(1, ii[:, None, None].expand(c, 1, 3)).squeeze(1)
        return torch.where((i == 0)[:, None], x0, p), prims.gather(1, ii[:, None]).squeeze(1)

    # -- camera side: t' vertices after x_l -------------------------------------------
    cur, cur_prim = vertex(l)
    prev, _ = vertex(l - 1)
    at_pinhole = l == 0
    for j in range(1, width + 1):
        rows = (tc >= j).nonzero().squeeze(1)
        if rows.numel() == 0:
            break
        uj = u[rows, j - 1]
        pin = at_pinhole[rows]
        q = torch.zeros(len(rows), 3, dtype=dt, device=dev)
        qprim = torch.zeros(len(rows), dtype=torch.long, device=dev)
        okj = torch.zeros(len(rows), dtype=torch.bool, device=dev)
        pa = torch.zeros(len(rows), dtype=torch.float64, device=dev)
        a = pin.nonzero().squeeze(1)
        ends = None if sun_last is None else sun_last[rows] & (tc[rows] == j)
        if a.numel():                                     # a camera ray through a uniform film point
            o, dirs = cam.generate_ray(uj[a, :2])
            qa, pra, oka = _trace(scene, o, dirs)
            imp = cam.importance(dot(dirs, cam.forward).clamp_min(1e-30))
            pa_a = _area(imp, o, qa, pra, scene).double()
            if ends is not None:                          # the pinhole sees the sun
                esc = ends[a] & ~oka
                qa = torch.where(esc[:, None], dirs, qa)
                pra = torch.where(esc, -1 - _sun_emitter(scene.lights, dirs), pra)
                oka, pa_a = oka | esc, torch.where(esc, imp.double(), pa_a)
            q[a], qprim[a], okj[a], pa[a] = qa, pra, oka, pa_a
        b = (~pin).nonzero().squeeze(1)
        if b.numel():
            w_from, _ = _unit(prev[rows[b]] - cur[rows[b]])
            qb, prb, okb, pdf_w, _, esc = _bsdf_step(scene, cur[rows[b]], cur_prim[rows[b]], w_from,
                                                     uj[b, 2:5], None if ends is None else ends[b])
            q[b], qprim[b], okj[b] = qb, prb, okb
            pa[b] = torch.where(esc, pdf_w.double(), _area(pdf_w, cur[rows[b]], qb, prb, scene).double())
        new_p[rows, j], new_prim[rows, j] = q, qprim
        valid[rows] &= okj
        log_gen[rows] += torch.log(pa)
        prev[rows], cur[rows], cur_prim[rows] = cur[rows], q, qprim
        at_pinhole[rows] = False

    # -- light side: s' vertices before x_m, traced backwards ---------------------------
    cur, cur_prim = vertex(m.clamp(max=kmax))
    nxt, nxt_prim = vertex((m + 1).clamp(max=kmax))
    empty = m > k                                     # no suffix: start on a new light vertex
    on_light = (m == k) & ~empty                      # x_m is the light vertex: emit from it
    for j in range(1, width + 1):
        rows = (sc >= j).nonzero().squeeze(1)
        if rows.numel() == 0:
            break
        slot = (l + n + 1 - j)[rows] - l[rows]            # y_{l+n+1-j} is new vertex number slot
        uj = u[rows, width + j - 1]
        q = torch.zeros(len(rows), 3, dtype=dt, device=dev)
        qprim = torch.zeros(len(rows), dtype=torch.long, device=dev)
        okj = torch.ones(len(rows), dtype=torch.bool, device=dev)
        pa = torch.zeros(len(rows), dtype=torch.float64, device=dev)
        e = empty[rows]
        a = e.nonzero().squeeze(1)
        if a.numel():                 # a new light vertex, as a light subpath starts (by area on area lights)
            y, _, w0, _, _, _ = lights.sample_emission(uj[a], scene.features.emitters, scene.features.spheres)
            pr = _light_prims(scene, scene.features, uj[a])
            _, sun_a, _ = light_ends(scene, pr)
            y = torch.where(sun_a[:, None], -w0, y)       # the sun's vertex: the direction to it
            q[a], qprim[a], pa[a] = y, pr, light_vertex_pdf(scene, pr).double()
        em = on_light[rows] & ~e
        b = em.nonzero().squeeze(1)
        if b.numel():                                     # emission from the light vertex x_m
            qb, qpb, okb, pab = _emit_from(scene, cur[rows[b]], cur_prim[rows[b]], uj[b])
            q[b], qprim[b], okj[b], pa[b] = qb, qpb, okb, pab
        g = (~em & ~e).nonzero().squeeze(1)
        if g.numel():                                     # BSDF sampling at x_m, arrived from x_{m+1}
            _, sun_g, _ = light_ends(scene, nxt_prim[rows[g]])
            w_from = torch.where(sun_g[:, None], nxt[rows[g]], _unit(nxt[rows[g]] - cur[rows[g]])[0])
            qg, prg, okg, pdf_w, _, _ = _bsdf_step(scene, cur[rows[g]], cur_prim[rows[g]], w_from, uj[g, 2:5])
            q[g], qprim[g], okj[g] = qg, prg, okg
            pa[g] = _area(pdf_w, cur[rows[g]], qg, prg, scene).double()
        new_p[rows, slot], new_prim[rows, slot] = q, qprim
        valid[rows] &= okj
        log_gen[rows] += torch.log(pa)
        nxt[rows], nxt_prim[rows] = cur[rows], cur_prim[rows]
        cur[rows], cur_prim[rows] = q, qprim
        on_light[rows] = e                  # after a new light vertex: emission from it
        empty[rows] = False

    # -- assemble y: x_1 .. x_l, the n new vertices, x_m .. x_k --------------------------
    i = torch.arange(1, kmax + 1, device=dev)[None, :].expand(c, kmax)   # y_i at slot i - 1
    from_new = (i > l[:, None]) & (i <= (l + n)[:, None])
    src_old = torch.where(i <= l[:, None], i, i - n[:, None] + d[:, None]).clamp(1, kmax) - 1
    src_new = (i - l[:, None]).clamp(0, width)
    out_p = torch.where(from_new[..., None], new_p.gather(1, src_new[..., None].expand(c, kmax, 3)),
                        points.gather(1, src_old[..., None].expand(c, kmax, 3)))
    out_prim = torch.where(from_new, new_prim.gather(1, src_new), prims.gather(1, src_old))
    live = i <= k_new[:, None]
    out_p = torch.where(live[..., None], out_p, 0.0)
    out_prim = torch.where(live, out_prim, 0)
    # A zero-length edge: a camera-side step from a specular vertex re-traces the kept edge
    # and lands exactly on the vertex after it (a mirror direction hits the same point).
    # Such a y has a vertex determined by its neighbour, outside the measure (its f and
    # densities are 0 / 0): not a proposal.
    same = (out_p[:, 1:] == out_p[:, :-1]).all(-1) & live[:, 1:]
    valid = valid & ~same.any(1)
    return out_p, out_prim, k_new, valid, (l, d, n, tc), log_gen


# -- lens perturbation ---------------------------------------------------------------------------

def lens_perturbation(scene, points, prims, length, gen, sigma_pixels: float):
    """Propose ``y`` by moving ``x_1``'s film point ``N(0, sigma^2)`` pixels and re-tracing it.

    Returns ``points, prims, valid (C,)`` (``length`` is unchanged). ``log T(y -> x) -
    log T(x -> y)`` is ``log p_cam(x_1) - log p_cam(y_1)`` (see the module docstring).
    """
    cam = scene.camera
    c = points.shape[0]
    film, vis, _, _, _ = cam.project(points[:, 0])
    step = torch.randn(c, 2, generator=gen, device=points.device, dtype=points.dtype)
    step = step * sigma_pixels / torch.tensor([cam.width, cam.height], dtype=points.dtype,
                                              device=points.device)
    f2 = film + step
    inside = vis & (f2 >= 0).all(1) & (f2 < 1).all(1)
    o, d = cam.generate_ray(f2.clamp(0.0, 1.0 - 1e-7))
    q, qprim, ok = _trace(scene, o, d)
    out_p, out_prim = points.clone(), prims.clone()
    out_p[:, 0], out_prim[:, 0] = q, qprim
    return out_p, out_prim, inside & ok & (length >= 1) & (prims[:, 0] >= 0)
