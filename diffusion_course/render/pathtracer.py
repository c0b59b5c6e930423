"""Path tracing from the camera: BSDF sampling only, or with next-event estimation + MIS.

A camera path is a deterministic function of its primary samples
``u (N, D)`` (:func:`path_dimension` gives ``D``): ``u[:, :2]`` is the film
point, then every vertex ``k = 1 .. max_depth - 1`` reads a fixed block of
``u``: three numbers for the BSDF (lobe, direction), one for Russian roulette
and, with next-event estimation, three for the light (which emitter, where).
:func:`path_trace` returns the film points and each path's value ``f / p``
(radiance, Eq. 15 over the density of the camera technique), so the image is
``num_pixels / N`` times the sum of the values landing in each pixel. Away
from the discontinuities (edges, Russian roulette, lobe choices) the value is
differentiable in ``u``, for the primary-sample-space integrators built on top.

Layered like PBRT: ray generation, then per bounce the labelled phases
*intersect*, *emission*, *next-event estimation*, *BSDF sampling*, *Russian
roulette*, with all paths of a batch advanced together; finished paths are
compacted away so later bounces cost only what is still alive (rays that
missed everything right after the intersection, when many did: an open
scene). The primary samples may come as a :class:`~.samples.SampleStream`,
drawn a vertex's block at a time. The scene's
:class:`~.scene.Features` decide which phases exist at all.

Conventions (Mitsuba's ``path`` integrator): ``max_depth`` counts path
segments (1 = emitters seen directly), Russian roulette starts once
``rr_depth`` segments are traced, with survival ``min(max(beta) eta^2, 0.95)``;
emitters are chosen uniformly and weighted with the power heuristic.
"""

from __future__ import annotations

import torch

from .geometry import offset_origin, shadow_ray
from .mis import balance_heuristic, power_heuristic
from .samples import film_samples, sample_block
from .sampling import coordinate_frame, dot, norm, take, to_local, to_world

__all__ = ["path_trace", "path_dimension", "sample_direction", "russian_roulette"]

# Missed rays are dropped right after the intersection when fewer than this
# fraction of the rows hit something (else at the end of the bounce with the rest).
COMPACT_HITS = 0.9



def sample_direction(mats, mat, wo, u, mode, active_kinds, frame, wo_w, ng, normal_waves: bool,
                     adjoint=None):
    """Sample the BSDF at a vertex: ``(bs, wi_w, weight)``.

    ``wo: (N, 3)`` local, ``u: (N, 3)``, ``frame = (s, t, n)`` the shading frame,
    ``wo_w, ng: (N, 3)`` world direction and geometric normal. ``wi_w`` is the
    sampled world direction (unit), ``weight: (N, 3)`` the sample's weight. With
    perturbed shading normals a "reflected" ray can pass through the surface:
    directions on the other geometric side than the BSDF meant get weight 0 (no
    light leaks), and ``adjoint(wo_w, wi_w)``, when given, multiplies the rest
    (light tracing's shading-normal correction).
    """
    bs = mats.sample(mat, wo, u, mode, active_kinds)
    wi_w = to_world(bs.wi, *frame)
    wi_w = wi_w / norm(wi_w).clamp_min(1e-30)[:, None]   # keep |d| = 1 exactly
    weight = bs.weight
    if normal_waves:
        same = (dot(wi_w, ng) * dot(wo_w, ng) > 0) == (bs.wi[:, 2] * wo[:, 2] > 0)
        kept = weight if adjoint is None else weight * adjoint(wo_w, wi_w)
        weight = torch.where(same[:, None], kept, torch.zeros_like(weight))
    return bs, wi_w, weight

def russian_roulette(beta: torch.Tensor, eta: torch.Tensor, u: torch.Tensor):
    """Survival ``u < q`` and reweighted throughput ``beta / q``, ``q = min(max(beta) eta^2, 0.95)``.

    ``beta: (N, 3)``, ``eta, u: (N,)``. Dividing by ``q`` keeps the estimator
    unbiased: E[survive * beta / q] = beta.
    """
    ### BEGIN SOLUTION pathtrace.3
    q = torch.clamp(beta.amax(-1) * eta * eta, max=0.95)
    return u < q, beta / q.clamp_min(1e-30)[:, None]
    ### END SOLUTION
    #: # TODO(pathtrace.3): survive with probability q, and divide the survivors' throughput by q.
    #: raise NotImplementedError("pathtrace.3")


def _per_vertex(nee: bool) -> int:
    return 4 + (3 if nee else 0)


def path_dimension(max_depth: int, nee: bool) -> int:
    """Number ``D`` of primary samples one camera path uses."""
    return 2 + max(max_depth - 1, 0) * _per_vertex(nee)


def path_trace(scene, u: torch.Tensor, nee: bool = True, max_depth: int | None = None,
               rr_depth: int | None = None, heuristic: str = "power", features=None):
    """Trace one camera path per row of ``u (N, D)``.

    ``u`` may also be a :class:`~.samples.SampleStream`, which draws each vertex's
    block only for the paths still alive (``render`` does, for independent samples).

    Args:
        scene: a :class:`~.scene.Scene`.
        nee: next-event estimation combined with BSDF sampling by MIS
            (``False``: BSDF sampling only, emitters found by chance).
        max_depth, rr_depth: default to the scene's settings.
        heuristic: ``"power"`` or ``"balance"``.
        features: override the scene's features (``Features.everything()`` runs every code path).
    Returns:
        ``film (N, 2)`` in ``[0, 1)^2`` and ``value (N, 3)``.
    """
    max_depth = scene.max_depth if max_depth is None else max_depth
    rr_depth = scene.rr_depth if rr_depth is None else rr_depth
    feats = scene.features if features is None else features
    if u.dim() != 2 or u.shape[1] < path_dimension(max_depth, nee):
        raise ValueError(f"u: expected shape (N, {path_dimension(max_depth, nee)}), got {tuple(u.shape)}")
    mis = power_heuristic if heuristic == "power" else balance_heuristic
    geom, lights, mats = scene.geometry, scene.lights, scene.materials
    spheres = feats.spheres
    active_kinds = list(feats.materials) if feats.forced else None
    nee = nee and feats.nee and feats.non_delta
    area, sun = "area" in feats.emitters, "sun" in feats.emitters
    block = _per_vertex(nee)

    # -- ray generation ------------------------------------------------------
    n = u.shape[0]
    film = film_samples(u)
    o, d = scene.camera.generate_ray(film)
    # Accumulated as (3, N), the layout of ``sampling.vec3``, returned as its (N, 3) view.
    value_t = torch.zeros(3, n, dtype=u.dtype, device=u.device)
    idx = torch.arange(n, device=u.device)
    beta = torch.ones_like(d)
    eta = torch.ones_like(d[:, 0])
    prev_pdf = torch.ones_like(eta)
    prev_delta = torch.ones(n, dtype=torch.bool, device=u.device)   # the camera ray: no MIS
    all_rows = True                              # row i is still path i (none dropped yet)

    for depth in range(1, max_depth + 1):       # tracing segment number `depth`
        # -- intersect ----------------------------------------------------------
        t, prim = geom.intersect(o, d, spheres)
        hit = prim >= 0
        if sun:
            miss = ~hit
            le, pdf_l = lights.sun_escaped(d[miss])
            w = torch.ones_like(pdf_l)
            if nee:
                w = torch.where(prev_delta[miss], w, mis(prev_pdf[miss], pdf_l))
            value_t.index_add_(1, idx[miss], (beta[miss] * le * w[:, None]).T)
        # A few missed rays are carried with zero weight to the single compaction at
        # the end of the bounce (one gather, not two); many (an open scene) are dropped
        # here, so that the rest of the bounce runs on the hits only. Either way each
        # path's arithmetic is the same: only the rows that carry nothing go.
        hits = int(hit.sum())
        if hits == 0:
            break
        if hits < COMPACT_HITS * hit.numel():
            keep = hit.nonzero().squeeze(1)
            o, d, t, prim, idx, beta, eta, prev_pdf, prev_delta = (
                take(x, keep) for x in (o, d, t, prim, idx, beta, eta, prev_pdf, prev_delta))
            all_rows, hit = False, None
        elif hits < hit.numel():
            beta = beta * hit[:, None]          # (finite values: a product is a cheap mask)
            prim = prim.clamp(min=0)
            t = torch.where(hit, t, 0.0)
        else:
            hit = None                          # (every row hit)
        p = o + t[:, None] * d
        ng = geom.normal(p, prim, spheres)
        wo_w = -d

        # -- emission (emitters found by BSDF sampling) ------------------------------
        if area:
            # Only the few rows that hit an emitter can see emission: work on those.
            em = take(lights.emits, prim)
            em = (em if hit is None else em & hit).nonzero().squeeze(1)
            if em.numel():
                p_e, ng_e, prim_e = take(p, em), take(ng, em), take(prim, em)
                le = lights.emitted(prim_e, ng_e, take(wo_w, em))
                if nee and depth > 1:          # (the camera ray is not a MIS technique)
                    # Measured from the ray's (offset) origin, the point this segment
                    # actually left from; NEE measures from the vertex itself. The two
                    # differ only for grazing rays on curved surfaces (offset / chord).
                    pdf_l = lights.pdf_li_area(take(o, em), p_e, ng_e, prim_e)
                    w = torch.where(take(prev_delta, em), 1.0, mis(take(prev_pdf, em), pdf_l))
                    le = le * w[:, None]
                value_t.index_add_(1, take(idx, em), (take(beta, em) * le).T)
        if depth == max_depth:
            break

        mat = take(scene.prim_material, prim)
        ns = scene.waves.shading_normal(mat, p, ng) if feats.normal_waves else ng
        fs, ft = coordinate_frame(ns)
        wo = to_local(wo_w, fs, ft, ns)
        # (rows of u follow the surviving paths)
        ub = sample_block(u, 2 + (depth - 1) * block, block, None if all_rows else idx)

        # -- next-event estimation -----------------------------------------------
        if nee:
            sel, nee_kinds = None, active_kinds
            if any(mats.kinds[k].is_delta for k in mats.used) or feats.forced:
                sel = (~take(mats.delta, mat)).nonzero().squeeze(1)
                if not feats.forced:     # the rows left have the scene's non-delta kinds only
                    nee_kinds = [k for k in mats.used if not mats.kinds[k].is_delta]
            def ii(x, sel=sel):
                return x if sel is None else take(x, sel)
            pp, ngg, mm = ii(p), ii(ng), ii(mat)
            ls = lights.sample_li(pp, ii(ub[:, 4:7]), feats.emitters, spheres)
            wi_l = to_local(ls.wi, ii(fs), ii(ft), ii(ns))
            wo_l = ii(wo)
            f, pdf_bsdf = mats.eval_pdf(mm, wo_l, wi_l, "radiance", nee_kinds, exact=sel is not None)
            w = mis(ls.pdf, pdf_bsdf)
            if "point" in feats.emitters:      # a point light is reached by NEE only
                w = torch.where(ls.delta, 1.0, w)
            contrib = ii(beta) * f * ls.weight * w[:, None]
            if feats.normal_waves:
                # A light behind the geometric surface is not reachable by reflection.
                contrib = torch.where((dot(ls.wi, ngg) * dot(ii(wo_w), ngg) > 0)[:, None],
                                      contrib, torch.zeros_like(contrib))
            # Shadow rays for the rows that carry light: gathered when many carry none,
            # else traced for all rows and the rest masked (the same sums, fewer gathers).
            live = contrib.amax(-1) > 0
            n_live = int(live.sum())
            if n_live >= COMPACT_HITS * live.numel():
                origin, sd, tmax = shadow_ray(pp, ngg, ls.point, ls.normal, ls.wi, ls.dist,
                                              unbounded=sun, extent=geom.extent)
                lit = ~geom.occluded(origin, sd, tmax, spheres)
                if n_live < live.numel():
                    lit = lit & live
                value_t.index_add_(1, ii(idx), torch.where(lit[:, None], contrib, 0.0).T)
            elif n_live:
                live = live.nonzero().squeeze(1)
                origin, sd, tmax = shadow_ray(*(take(x, live) for x in (
                    pp, ngg, ls.point, ls.normal, ls.wi, ls.dist)), unbounded=sun, extent=geom.extent)
                blocked = geom.occluded(origin, sd, tmax, spheres)
                value_t.index_add_(1, take(ii(idx), live), (take(contrib, live) * (~blocked)[:, None]).T)

        # -- BSDF sampling ---------------------------------------------------------
        bs, wi_w, weight = sample_direction(mats, mat, wo, ub[:, 0:3], "radiance", active_kinds,
                                            (fs, ft, ns), wo_w, ng, feats.normal_waves)
        beta = beta * weight
        eta = eta * bs.eta
        prev_pdf, prev_delta = bs.pdf, bs.delta

        # -- Russian roulette ------------------------------------------------------
        bmax = beta.amax(-1)
        alive = bmax > 0
        if depth >= rr_depth:
            survive, beta = russian_roulette(beta, eta, ub[:, 3])
            alive = alive & survive
        n_alive = int(alive.sum())
        if n_alive == 0:
            break
        d = wi_w
        if n_alive < alive.numel():
            keep = alive.nonzero().squeeze(1)
            p, ng, d, idx, beta, eta, prev_pdf, prev_delta = (
                take(x, keep) for x in (p, ng, d, idx, beta, eta, prev_pdf, prev_delta))
            all_rows = False
        o = offset_origin(p, ng, d, geom.extent)
    return film, value_t.T
