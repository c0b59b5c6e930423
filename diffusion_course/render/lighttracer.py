"""Light tracing: paths start on the emitters and splat to the camera (the course's Fig. 6b).

Every vertex of a light path is connected to the pinhole (next-event
estimation towards the sensor), which is the only way a pinhole camera can be
reached from the light side. A light path is a deterministic function of its
primary samples ``u (N, D)`` (:func:`light_dimension`): five numbers start it
on an emitter (which emitter, where, which direction), then every vertex reads
three numbers for the BSDF and one for Russian roulette.

The value of a connection is the path's ``f / p`` in the image-wide
normalization of ``camera.py``: for a vertex ``x`` with weight ``beta`` and
BSDF ``f``, ``beta f |cos_x| W(cos_theta) / |x - c|^2`` where ``W`` is the sensor
importance. So, as for camera paths, the image is ``num_pixels / N`` times the
sum of the splats in each pixel (``N`` light paths). Transport runs in
importance mode (no ``eta^2`` scaling at refraction) and, with perturbed shading
normals, with Veach's correction ``|wo.ns| |wi.ng| / (|wo.ng| |wi.ns|)``
(Veach 1997, Eq. 5.19). Delta-position lights (points) and the sun cannot be
seen directly by the pinhole, in light tracing as in path tracing. Where no
pixel sees anything but delta surfaces the image must stay black, and
:func:`light_trace` warns so (``Scene.pixels_see_only_delta``).
"""

from __future__ import annotations

import warnings

import torch

from .geometry import offset_origin, shadow_ray
from .pathtracer import sample_direction
from .sampling import coordinate_frame, dot, to_local

__all__ = ["light_trace", "light_dimension"]


def _shading_fix(wo, wi, ns, ng):
    """Veach's adjoint correction ``|wo.ns| |wi.ng| / (|wo.ng| |wi.ns|)``, ``(N, 1)``."""
    num = dot(wo, ns).abs() * dot(wi, ng).abs()
    return (num / (dot(wo, ng).abs() * dot(wi, ns).abs()).clamp_min(1e-30))[:, None]


def light_dimension(max_depth: int) -> int:
    """Number ``D`` of primary samples one light path uses."""
    return 5 + max(max_depth - 2, 0) * 4


def light_trace(scene, u: torch.Tensor, max_depth: int | None = None, rr_depth: int | None = None,
                features=None):
    """Trace one light path per row of ``u (N, D)``; connect each vertex to the camera.

    Returns ``film (S, 2)``, ``value (S, 3)`` and ``path (S,)`` (the row of ``u``
    each splat comes from): all connections that reach the film unoccluded.
    """
    max_depth = scene.max_depth if max_depth is None else max_depth
    rr_depth = scene.rr_depth if rr_depth is None else rr_depth
    feats = scene.features if features is None else features
    if u.dim() != 2 or u.shape[1] < light_dimension(max_depth):
        raise ValueError(f"u: expected shape (N, {light_dimension(max_depth)}), got {tuple(u.shape)}")
    geom, lights, mats, cam = scene.geometry, scene.lights, scene.materials, scene.camera
    if scene.pixels_see_only_delta():
        warnings.warn(f"scene {scene.name!r}: every pixel sees only delta (specular) surfaces, "
                      "which light paths cannot connect to the pinhole through: the light "
                      "tracer's image stays black; use path or path_mis", stacklevel=2)
    spheres = feats.spheres
    active_kinds = list(feats.materials) if feats.forced else None
    films, values, paths = [], [], []

    def splat(path, p, ng, film, w_cam, dist, val):
        """Keep the unoccluded connections with non-zero value (all arguments row-aligned)."""
        live = (val.amax(-1) > 0).nonzero().squeeze(1)
        if live.numel() == 0:
            return
        o, sd, tmax = shadow_ray(p[live], ng[live], cam.position.expand(live.numel(), 3),
                                 torch.zeros_like(w_cam[live]), w_cam[live], dist[live], extent=geom.extent)
        ok = (~geom.occluded(o, sd, tmax, spheres)).nonzero().squeeze(1)
        films.append(film[live][ok])
        values.append(val[live][ok])
        paths.append(path[live][ok])

    # -- emission: start on a light -------------------------------------------------
    n = u.shape[0]
    y, ny, w, beta0, beta1, is_area = lights.sample_emission(u[:, :5], feats.emitters, spheres)
    idx = torch.arange(n, device=u.device)
    if "area" in feats.emitters and max_depth >= 1:
        # The light seen directly (one segment): Le / p_A times the cosine at the light.
        a = is_area.nonzero().squeeze(1)
        film, vis, dcam, dist, cos = cam.project(y[a])
        r = vis.nonzero().squeeze(1)
        g = a[r]
        wc = -dcam[r]
        val = beta0[g] * (dot(ny[g], wc).clamp_min(0.0) * cam.importance(cos[r]) / dist[r] ** 2)[:, None]
        splat(idx[g], y[g], ny[g], film[r], wc, dist[r], val)
    o = offset_origin(y, ny, w, geom.extent)
    d, beta = w, beta1
    eta = torch.ones_like(beta[:, 0])

    for depth in range(1, max_depth):     # tracing segment `depth`; its end connects as depth + 1
        # -- intersect ------------------------------------------------------------
        t, prim = geom.intersect(o, d, spheres)
        keep = (prim >= 0).nonzero().squeeze(1)
        idx, o, d, t, prim, beta, eta = (x[keep] for x in (idx, o, d, t, prim, beta, eta))
        if idx.numel() == 0:
            break
        p = o + t[:, None] * d
        ng = geom.normal(p, prim, spheres)
        mat = scene.prim_material[prim]
        ns = scene.waves.shading_normal(mat, p, ng) if feats.normal_waves else ng
        fs, ft = coordinate_frame(ns)
        wo_w = -d                                              # towards the light side
        wo = to_local(wo_w, fs, ft, ns)

        # -- connect to the camera --------------------------------------------------
        if feats.non_delta:
            sel = (~mats.delta[mat]).nonzero().squeeze(1)
            film, vis, dcam, dist, cos = cam.project(p[sel])
            r = vis.nonzero().squeeze(1)
            g = sel[r]
            wc = -dcam[r]                                       # from the vertex to the camera
            f = mats.eval(mat[g], wo[g], to_local(wc, fs[g], ft[g], ns[g]), "importance", active_kinds)
            val = beta[g] * f * (cam.importance(cos[r]) / dist[r] ** 2)[:, None]
            if feats.normal_waves:
                val = val * _shading_fix(wo_w[g], wc, ns[g], ng[g])
            splat(idx[g], p[g], ng[g], film[r], wc, dist[r], val)
        if depth + 1 >= max_depth:
            break

        # -- BSDF sampling ----------------------------------------------------------
        ub = u[idx, 5 + (depth - 1) * 4: 5 + depth * 4]
        bs, wi_w, weight = sample_direction(
            mats, mat, wo, ub[:, 0:3], "importance", active_kinds, (fs, ft, ns), wo_w, ng,
            feats.normal_waves, adjoint=lambda a, b, ns=ns, ng=ng: _shading_fix(a, b, ns, ng))
        beta = beta * weight
        eta = eta * bs.eta

        # -- Russian roulette ---------------------------------------------------------
        bmax = beta.amax(-1)
        alive = bmax > 0
        if depth >= rr_depth:
            # Light paths carry flux, not a [0, 1] throughput: normalize by the
            # emitted weight so the survival probability is scale-free.
            q = torch.clamp(bmax / beta1[idx].amax(-1).clamp_min(1e-30), max=0.95)
            alive = alive & (ub[:, 3] < q)
            beta = beta / q.clamp_min(1e-30)[:, None]
        keep = alive.nonzero().squeeze(1)
        o = offset_origin(p[keep], ng[keep], wi_w[keep], geom.extent)
        d, idx, beta, eta = wi_w[keep], idx[keep], beta[keep], eta[keep]
        if idx.numel() == 0:
            break
    if not films:
        z = u.new_zeros(0, 2)
        return z, u.new_zeros(0, 3), torch.zeros(0, dtype=torch.long, device=u.device)
    return torch.cat(films), torch.cat(values), torch.cat(paths)
