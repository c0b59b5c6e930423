"""Bidirectional path tracing: every way of joining a camera subpath to a light subpath.

Veach 1997, Ch. 10 (pbrt-v4's ``BDPTIntegrator`` is the behavioural reference). Each
row of ``u`` traces one camera subpath ``x_0 .. x_{t-1}`` (``x_0`` the pinhole, BSDF
sampling as in ``pathtracer.py`` without next-event estimation) and one light
subpath ``y_0 .. y_{s-1}`` (``y_0`` on an emitter, as in ``lighttracer.py``). Every
pair ``(s, t)`` with ``s + t - 1 = k <= max_depth`` is a technique for paths of
``k`` segments:

* ``s = 0``: the camera subpath itself ends on an emitter (or escapes into the sun);
* ``s >= 1, t >= 2``: ``x_{t-1}`` joined to ``y_{s-1}`` by a shadow ray, value
  ``alpha_E f(x_{t-1}) G f(y_{s-1}) alpha_L`` (``s = 1``: next-event estimation with
  the light subpath's own ``y_0``);
* ``t = 1``: ``y_{s-1}`` joined to the pinhole; the value splats where it lands on
  the film, as in light tracing.

Each value is weighted by the balance or power heuristic over all ``k + 1``
techniques of its path (Eq. 16), from the vertex densities ``p_cam, p_light`` of
``path_space.py`` and its :func:`~.path_space.strategy_weights`, the same
functions that weight given paths there. After the walks every vertex gets its
forward and reverse density, evaluated at the stored vertices with ``path_space``'s
``bsdf_area_pdf`` (so a weight is a function of the path alone, not of the ray
offsets); a join recomputes only the four densities it changes (those of its two
ends and their neighbours, as pbrt does). A technique that would join a delta vertex (mirror,
glass) gets density zero, a direction sampled at one the marker 1 (the delta
cancels between techniques): ``path_space.py`` states the convention.

Lights: area lights (position by area, cosine-weighted direction), point lights
(a delta in position: only ``s >= 1`` reaches them) and the sun (a direction in its
cone, then a point on a disk of the scene's bounding radius: the first vertex has
area density ``|cos| / (pi R^2)``, and the sun "vertex" is measured in solid angle).
Russian roulette runs on both subpaths with the path and light tracers' rules; the
densities leave it out, as ``path_space.py`` does.

Primary samples: ``u[:, :Dc]`` the camera subpath (``Dc = path_dimension(max_depth,
False)``), ``u[:, Dc:]`` the light subpath (``light_dimension(max_depth)``). The
image is ``num_pixels / N`` times the splats summed per pixel, as for every
integrator (``film.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from .geometry import offset_origin, shadow_ray
from .lights import AREA, POINT, SUN
from .lighttracer import _shading_fix, light_dimension
from .options import IntegratorOptions, choice
from .path_space import area_density, bsdf_area_pdf, bsdf_pdf, strategy_weights
from .pathtracer import path_dimension, sample_direction
from .sampling import coordinate_frame, dot, norm, to_local

__all__ = ["bdpt_trace", "bdpt_dimension", "bdpt_options", "BDPTOptions", "HEURISTICS"]

HEURISTICS = ("balance", "power")


def bdpt_dimension(max_depth: int) -> int:
    """Number ``D`` of primary samples of one camera subpath plus one light subpath."""
    return path_dimension(max_depth, False) + light_dimension(max_depth)


@dataclass(frozen=True)
class BDPTOptions(IntegratorOptions):
    """Settings of ``bdpt`` (scene file ``render.options.bdpt``, ``--option`` on the command
    line): ``heuristic``, the MIS weights over the techniques of a path, ``"power"``
    (exponent 2, Veach's recommendation) or ``"balance"``."""

    heuristic: str = "power"

    def __post_init__(self):
        choice("heuristic", self.heuristic, HEURISTICS)


def bdpt_options(heuristic: str = "power") -> dict:
    """Validated keyword arguments of :func:`bdpt_trace` for the integrator registry."""
    return {"heuristic": BDPTOptions(heuristic).heuristic}


# -- subpaths as padded tensors ------------------------------------------------------

class _Subpath:
    """Vertices of ``n`` subpaths in ``L`` padded slots, stored slot-major (slot ``j`` of every
    subpath is one contiguous ``(n, ...)`` tensor): position ``p``, geometric and shading
    normals ``ng, ns``, direction to the predecessor ``wo`` (``(L, n, 3)``), throughput
    ``alpha (L, n, 3)`` (the prefix's f / p, without the vertex's own BSDF), material and
    primitive ``(L, n)``, ``delta (L, n)``, forward and reverse area densities
    ``pfwd, prev (L, n)``, and ``length (n,)`` (slots filled)."""

    def __init__(self, n, slots, like):
        z3 = like.new_zeros(slots, n, 3)
        self.p, self.ng, self.ns, self.wo, self.alpha = (z3.clone() for _ in range(5))
        self.le = None
        self.mat = torch.zeros(slots, n, dtype=torch.long, device=like.device)
        self.prim = torch.zeros_like(self.mat)
        self.delta = torch.zeros(slots, n, dtype=torch.bool, device=like.device)
        self.pfwd, self.prev = like.new_zeros(slots, n), like.new_zeros(slots, n)
        self.length = torch.zeros(n, dtype=torch.long, device=like.device)

    def at(self, name, j, rows):
        """Field ``name`` of slot ``j`` for ``rows``: ``(m,)`` or ``(m, 3)``."""
        return getattr(self, name)[j].index_select(0, rows)

    def span(self, name, a, b, rows):
        """Field ``name`` of slots ``a .. b-1`` for ``rows``, subpath-major: ``(m, b - a[, 3])``."""
        return getattr(self, name)[a:max(a, b)].index_select(1, rows).transpose(0, 1)


def _walk(scene, feats, sub, idx, o, d, beta, u, offset, mode, rr_norm, esc=None):
    """Extend the subpaths ``idx`` from slot 1 along rays ``o, d`` until ``sub`` is full.

    ``beta (n, 3)`` the throughput carried by the rays, ``u`` the primary samples with
    bounce ``j`` at ``offset + 4 (j - 1)``; ``rr_norm (n,)`` divides ``max(beta)`` in the
    roulette (light subpaths carry flux); ``esc`` a dict receiving the sun escapes of
    camera rays (direction, throughput, radiance, the BSDF's density of the direction).
    Densities are evaluated afterwards, from the vertices (:func:`_densities`).
    """
    geom, mats, lights = scene.geometry, scene.materials, scene.lights
    spheres = feats.spheres
    active = list(feats.materials) if feats.forced else None
    area_em = "area" in feats.emitters and sub.le is not None
    slots = sub.p.shape[0]
    eta = torch.ones_like(rr_norm)
    pdf_w = torch.ones_like(rr_norm)
    for j in range(1, slots):
        # -- intersect ----------------------------------------------------------------
        t, prim = geom.intersect(o, d, spheres)
        hit = prim >= 0
        if esc is not None and not bool(hit.all()):
            m = (~hit).nonzero().squeeze(1)
            rows = idx[m]
            le, pdf_sun = lights.sun_escaped(d[m])
            esc["slot"][rows] = j
            esc["w"][rows], esc["pdf_w"][rows], esc["alpha"][rows] = d[m], pdf_w[m], beta[m]
            esc["le"][rows], esc["pdf_sun"][rows] = le, pdf_sun
        keep = hit.nonzero().squeeze(1)
        idx, o, d, t, prim, beta, pdf_w, eta, rr_norm = (
            x[keep] for x in (idx, o, d, t, prim, beta, pdf_w, eta, rr_norm))
        if idx.numel() == 0:
            break
        p = o + t[:, None] * d
        ng = geom.normal(p, prim, spheres)
        mat = scene.prim_material[prim]
        ns = scene.waves.shading_normal(mat, p, ng) if feats.normal_waves else ng
        wo_w = -d
        sub.p[j][idx], sub.ng[j][idx], sub.ns[j][idx], sub.wo[j][idx] = p, ng, ns, wo_w
        sub.alpha[j][idx], sub.mat[j][idx], sub.prim[j][idx] = beta, mat, prim
        delta = mats.delta[mat]
        sub.delta[j][idx] = delta
        sub.length[idx] = j + 1
        if area_em:
            sub.le[j][idx] = lights.emitted(prim, ng, wo_w)
        if j == slots - 1:
            break

        # -- BSDF sampling -------------------------------------------------------------
        fs, ft = coordinate_frame(ns)
        wo = to_local(wo_w, fs, ft, ns)
        ub = u[idx, offset + 4 * (j - 1): offset + 4 * j]
        adjoint = None
        if mode == "importance" and feats.normal_waves:
            def adjoint(a, b, ns=ns, ng=ng):
                return _shading_fix(a, b, ns, ng)
        bs, wi_w, weight = sample_direction(mats, mat, wo, ub[:, 0:3], mode, active,
                                            (fs, ft, ns), wo_w, ng, feats.normal_waves, adjoint)
        if esc is not None:
            pdf_w = torch.where(delta, torch.ones_like(bs.pdf), bs.pdf)
        beta = beta * weight
        eta = eta * bs.eta if mode == "radiance" else eta

        # -- Russian roulette -----------------------------------------------------------
        bmax = beta.amax(-1)
        alive = bmax > 0
        if j >= scene.rr_depth:
            q = torch.clamp(bmax * eta * eta / rr_norm, max=0.95)
            alive = alive & (ub[:, 3] < q)
            beta = beta / q.clamp_min(1e-30)[:, None]
        keep = alive.nonzero().squeeze(1)
        idx, p, ng, wi_w, beta, pdf_w, eta, rr_norm = (
            x[keep] for x in (idx, p, ng, wi_w, beta, pdf_w, eta, rr_norm))
        if idx.numel() == 0:
            break
        o, d = offset_origin(p, ng, wi_w, scene.geometry.extent), wi_w


def _emitter_tables(lights, dtype, device):
    """Per emitter: the density of its first vertex (area: ``1 / (count area)``, point:
    ``1 / count``, sun: the solid-angle density of its cone) and its ``L`` or ``I``."""
    p0, le0 = [], []
    for e in range(lights.count):
        kind, loc = int(lights.kind[e]), int(lights.local[e])
        if kind == AREA:
            p0.append(1.0 / (lights.count * float(lights.emitter_area[loc])))
            le0.append(lights.area_radiance[loc])
        elif kind == POINT:
            p0.append(1.0 / lights.count)
            le0.append(lights.point_intensity[loc])
        else:
            p0.append(1.0 / (lights.count * 2.0 * math.pi * (1.0 - float(lights.sun_cos_max[loc]))))
            le0.append(lights.sun_radiance[loc])
    return (torch.tensor(p0, dtype=dtype, device=device),
            torch.stack(le0).to(dtype=dtype, device=device))


# -- the two walks -------------------------------------------------------------------------

def _camera_subpaths(scene, feats, u, max_depth):
    cam = scene.camera
    n = u.shape[0]
    sub = _Subpath(n, max_depth + 1, u)
    if "area" in feats.emitters:
        sub.le = u.new_zeros(max_depth + 1, n, 3)
    esc = None
    if "sun" in feats.emitters:
        esc = {"slot": torch.full((n,), -1, dtype=torch.long, device=u.device),
               "w": u.new_zeros(n, 3), "pdf_w": u.new_zeros(n), "alpha": u.new_zeros(n, 3),
               "le": u.new_zeros(n, 3), "pdf_sun": u.new_zeros(n)}
    o, d = cam.generate_ray(u[:, :2])
    sub.p[0] = cam.position
    sub.alpha[0] = 1.0
    sub.pfwd[0] = 1.0
    sub.length[:] = 1
    idx = torch.arange(n, device=u.device)
    _walk(scene, feats, sub, idx, o, d, torch.ones_like(d), u, 2, "radiance",
          torch.ones_like(d[:, 0]), esc=esc)
    return sub, esc


def _light_subpaths(scene, feats, u, max_depth):
    lights = scene.lights
    n = u.shape[0]
    sub = _Subpath(n, max(max_depth, 1), u)
    y, ny, w, _, beta1, _ = lights.sample_emission(u[:, :5], feats.emitters, feats.spheres)
    e, _ = lights._choose(u[:, 0])
    kind = lights.kind[e]
    p0_table, le_table = _emitter_tables(lights, u.dtype, u.device)
    p0, le0 = p0_table[e], le_table[e]
    sub.p[0], sub.ng[0], sub.ns[0], sub.wo[0] = y, ny, ny, w   # wo: where light goes
    sub.alpha[0] = (1.0 / p0)[:, None]
    sub.pfwd[0] = p0
    sub.length[:] = 1
    if sub.p.shape[0] > 1:
        idx = torch.arange(n, device=u.device)
        _walk(scene, feats, sub, idx, offset_origin(y, ny, w, scene.geometry.extent), w, beta1, u, 5, "importance",
              beta1.amax(-1).clamp_min(1e-30))
    return sub, kind, le0


def _light_prims(scene, feats, u):
    """The primitive of each light subpath's ``y_0``: the emitter's primitive on area lights,
    ``-1 - e`` for a point light or the sun ``e`` (``path_space.light_ends``)."""
    lights = scene.lights
    e, u0 = lights._choose(u[:, 0])
    if lights.n_area == 0:
        return -1 - e
    loc = lights.local[e].clamp(max=max(lights.n_area - 1, 0))
    prim, _, _ = lights._area_point(loc.to(u.dtype), u0, u[:, 1:3], feats.spheres)
    return torch.where(lights.kind[e] == AREA, prim, -1 - e)


def _sun_emitter(lights, w):
    """The emitter index ``(N,)`` of the sun whose cone holds each direction ``w (N, 3)``
    (the first sun where none does)."""
    e = torch.full((w.shape[0],), lights.n_area + lights.n_point, dtype=torch.long, device=w.device)
    for i in range(lights.n_sun - 1, -1, -1):       # suns are few: a loop over lights
        to_sun = -lights.sun_direction[i]
        cr = torch.linalg.cross(w, to_sun.expand_as(w), dim=-1)
        inside = (dot(w, to_sun) > 0) & (dot(cr, cr) <= lights.sun_sin2[i])
        e = torch.where(inside, lights.n_area + lights.n_point + i, e)
    return e


def _densities(scene, sub, first, last_to_light=None):
    """Fill ``pfwd[:, 1:]`` and ``prev`` from the stored vertices, with ``path_space``'s
    densities: ``first(rows)`` gives ``pfwd[:, 1]``, ``last_to_light(pdf_w, rows)`` converts the
    BSDF density of ``y_0`` seen from ``y_1`` (light subpaths; ``None``: the pinhole, 0)."""
    slots = sub.p.shape[0]
    if slots > 1:
        rows = (sub.length > 1).nonzero().squeeze(1)
        sub.pfwd[1][rows] = first(rows)
    for j in range(1, slots):
        # x_{j+1} sampled at x_j (forward) and x_{j-1} sampled at x_j (reverse).
        rows = (sub.length > j + 1).nonzero().squeeze(1)
        if rows.numel() == 0:
            break
        m, nj, pj, dj = sub.at("mat", j, rows), sub.at("ns", j, rows), sub.at("p", j, rows), sub.at("delta", j, rows)
        pa, pb = sub.at("p", j - 1, rows), sub.at("p", j + 1, rows)
        sub.pfwd[j + 1][rows] = bsdf_area_pdf(scene, m, nj, pj, pa, pb, sub.at("ng", j + 1, rows), dj)
        if j > 1:
            sub.prev[j - 1][rows] = bsdf_area_pdf(scene, m, nj, pj, pb, pa, sub.at("ng", j - 1, rows), dj)
        elif last_to_light is not None:
            pw = bsdf_pdf(scene, m, nj, pj, pb, pa, dj)
            sub.prev[0][rows] = torch.where(dj, pw, last_to_light(pw, pj, rows))


# -- joins ------------------------------------------------------------------------------------

class _Join:
    """Light-vertex conversions for one scene (only the emitter kinds it has)."""

    def __init__(self, scene, feats, kind, prim0=None):
        self.feats, self.kind = feats, kind
        self.radius2 = scene.lights.bounds[1] ** 2
        # Two-sided area lights pick their side by a coin flip: half the cosine density.
        self.half = None if prim0 is None else scene.lights.prim_two_sided[prim0.clamp(min=0)] & (prim0 >= 0)

    def to_light_vertex(self, pdf_w, z, y0, ny0, rows):
        """Density of ``y_0`` sampled by the BSDF at ``z`` (solid angle ``pdf_w``): area on area
        lights, solid angle for the sun, zero for points."""
        a = area_density(pdf_w, z, y0, ny0)
        k = self.kind[rows]
        if "sun" in self.feats.emitters:
            a = torch.where(k == SUN, pdf_w, a)
        if "point" in self.feats.emitters:
            a = torch.where(k == POINT, 0.0, a)
        return a

    def from_light_vertex(self, y0, ny0, w_sun, x, nx, rows):
        """Area density of ``x`` as the first vertex after ``y_0``: cosine-weighted emission,
        uniform for points, ``|cos| / (pi R^2)`` for the sun."""
        w, _ = _unit(x - y0)
        cos = dot(ny0, w)
        if self.half is not None:     # either face, each with probability 1/2
            cos = torch.where(self.half[rows], 0.5 * cos.abs(), cos)
        a = area_density(cos.clamp_min(0) / math.pi, y0, x, nx)
        k = self.kind[rows]
        if "point" in self.feats.emitters:
            a = torch.where(k == POINT, area_density(torch.full_like(a, 0.25 / math.pi), y0, x, nx), a)
        if "sun" in self.feats.emitters:
            a = torch.where(k == SUN, dot(nx, w_sun).abs() / (math.pi * self.radius2), a)
        return a


def _unit(v):
    d = norm(v)
    return v / d.clamp_min(1e-30)[:, None], d


def _mis(p_cam, p_light, conn, s, heuristic):
    """Weight ``(n,)`` of technique ``s`` from the joined path's vertex densities, each a list
    of ``(n, m)`` pieces laid out ``x_0 .. x_k`` (``path_space.strategy_weights``)."""
    conn = torch.cat(conn, 1)
    conn[:, -1] = True                                  # the light vertex is connectible
    return strategy_weights(torch.cat(p_cam, 1), torch.cat(p_light, 1), conn, heuristic)[:, s]


def _col(x):
    return x[:, None]


def bdpt_trace(scene, u: torch.Tensor, heuristic: str = "power", max_depth: int | None = None,
               features=None, only: tuple | None = None, record: list | None = None,
               technique: torch.Tensor | None = None):
    """Trace one camera and one light subpath per row of ``u (N, D)`` and join them all ways.

    Args:
        scene: a :class:`~.scene.Scene`.
        heuristic: ``"power"`` or ``"balance"`` (the MIS weights over the techniques).
        max_depth: defaults to the scene's.
        features: override the scene's features.
        only: ``(s, t)`` runs that technique alone, unweighted (a test of each technique).
        record: a list that receives one dict per technique (``s, t, rows (n,), weight (n,),
            value (n, 3)`` unweighted, ``points (n, k, 3), prims (n, k)`` of ``x_1 .. x_k``; a
            point light or the sun as ``x_k`` has primitive ``-1 - e`` and, for the sun, the
            direction towards it as its point: ``path_space.light_ends``).
        technique: ``(N, 2)`` integer ``(s, t)`` per row: each row runs that one technique,
            MIS-weighted (multiplexed MLT's target, ``mmlt.py``); a row makes at most one splat.
    Returns:
        ``film (S, 2)``, ``value (S, 3)``, ``path (S,)`` (the row of ``u`` of each splat).
    """
    bdpt_options(heuristic)
    max_depth = scene.max_depth if max_depth is None else max_depth
    if not isinstance(max_depth, int) or max_depth < 1:
        raise ValueError(f"max_depth: expected a positive integer, got {max_depth!r}")
    dim = bdpt_dimension(max_depth)
    if u.dim() != 2 or u.shape[1] < dim:
        raise ValueError(f"u: expected shape (N, {dim}), got {tuple(u.shape)}")
    if technique is not None and (technique.shape != (u.shape[0], 2) or technique.is_floating_point()):
        raise ValueError(f"technique: expected an integer tensor of shape ({u.shape[0]}, 2), got "
                         f"{technique.dtype} {tuple(technique.shape)}")
    feats = scene.features if features is None else features
    lights = scene.lights
    spheres, sun = feats.spheres, "sun" in feats.emitters
    active = list(feats.materials) if feats.forced else None
    dc = path_dimension(max_depth, False)
    cam, esc = _camera_subpaths(scene, feats, u, max_depth)
    lgt, kind, le0 = _light_subpaths(scene, feats, u[:, dc:], max_depth)
    two = lights.two_sided and "area" in feats.emitters
    if record is not None or two:
        lgt.prim[0] = _light_prims(scene, feats, u[:, dc:])
    join = _Join(scene, feats, kind, lgt.prim[0] if two else None)
    camera = scene.camera
    _densities(scene, cam, lambda r: area_density(
        camera.importance(dot(_unit(cam.at("p", 1, r) - camera.position)[0], camera.forward).clamp_min(1e-30)),
        camera.position, cam.at("p", 1, r), cam.at("ng", 1, r)))
    _densities(scene, lgt, lambda r: join.from_light_vertex(lgt.at("p", 0, r), lgt.at("ng", 0, r), lgt.at("wo", 0, r),
                                                           lgt.at("p", 1, r), lgt.at("ng", 1, r), r),
               lambda pw, y1, r: join.to_light_vertex(pw, y1, lgt.at("p", 0, r), lgt.at("ng", 0, r), r))
    rec_p = None
    if record is not None:
        # Recorded paths store the sun's direction (towards it) as its vertex, not the disk point.
        rec_p = lgt.p
        if sun:
            rec_p = lgt.p.clone()
            rec_p[0] = torch.where((kind == SUN)[:, None], -lgt.wo[0], lgt.p[0])
    films, values, paths = [], [], []

    def emit(rows, film, val, s, t, w, rec=True, end=None):
        if record is not None and rec:
            lp = rec_p[0:s].index_select(1, rows).transpose(0, 1)
            pts = [cam.span("p", 1, t, rows), lp.flip(1)] + ([end[0][:, None]] if end else [])
            prm = [cam.span("prim", 1, t, rows), lgt.span("prim", 0, s, rows).flip(1)] + (
                [end[1][:, None]] if end else [])
            # (A sun escape's direction is the camera subpath's last vertex: t counts it.)
            record.append({"s": s, "t": t + (end is not None), "rows": rows, "weight": w, "value": val,
                           "points": torch.cat(pts, 1), "prims": torch.cat(prm, 1)})
        v = val if only is not None else val * w[:, None]
        live = (v.amax(-1) > 0).nonzero().squeeze(1)
        films.append(film[live])
        values.append(v[live])
        paths.append(rows[live])

    for k in range(1, max_depth + 1):
        for s in range(0, k + 1):
            t = k + 1 - s
            if only is not None and (s, t) != tuple(only):
                continue
            pick = None
            if technique is not None:       # only the rows that chose (s, t)
                pick = (technique[:, 0] == s) & (technique[:, 1] == t)
                if not bool(pick.any()):
                    continue
            if s == 0:
                if cam.le is not None:
                    _emission(cam, lights, u, k, heuristic, emit, pick)
                if sun:
                    _sun_escape(cam, esc, u, k, heuristic, emit, join.radius2, pick, lights)
                continue
            ok = (cam.length >= t) & (lgt.length >= s)
            if pick is not None:
                ok = ok & pick
            if t >= 2:
                ok = ok & ~cam.delta[t - 1]
            if s >= 2:
                ok = ok & ~lgt.delta[s - 1]
            elif t == 1:
                ok = ok & (kind == AREA)          # a point or the sun is never seen directly
            rows = ok.nonzero().squeeze(1)
            if rows.numel() == 0:
                continue
            _connect(scene, feats, active, cam, lgt, join, le0, u, rows, s, t, heuristic, emit,
                     spheres, sun)
    if not films:
        return u.new_zeros(0, 2), u.new_zeros(0, 3), torch.zeros(0, dtype=torch.long, device=u.device)
    return torch.cat(films), torch.cat(values), torch.cat(paths)


def _emission(cam, lights, u, k, heuristic, emit, pick=None):
    """Technique ``s = 0``: camera subpaths whose vertex ``x_k`` is on an area light
    (``pick (N,)``: only those rows)."""
    ok = (cam.length > k) & (cam.le[k].amax(-1) > 0)
    rows = (ok if pick is None else ok & pick).nonzero().squeeze(1)
    if rows.numel() == 0:
        return
    xk, nk, xp, np_ = cam.at("p", k, rows), cam.at("ng", k, rows), cam.at("p", k - 1, rows), cam.at("ng", k - 1, rows)
    w_back, _ = _unit(xp - xk)
    cos = dot(nk, w_back)
    if lights.two_sided:       # a two-sided light emits on the side a coin flip chose: half
        cos = torch.where(lights.prim_two_sided[cam.at("prim", k, rows)], 0.5 * cos.abs(), cos)
    emit_pdf = area_density(cos.clamp_min(0) / math.pi, xk, xp, np_)
    one = torch.ones_like(rows, dtype=torch.bool)[:, None]
    w = _mis([cam.span("pfwd", 0, k + 1, rows)],
             [cam.span("prev", 0, k - 1, rows), _col(emit_pdf), _col(lights.prim_pdf_area[cam.at("prim", k, rows)])],
             [one, ~cam.span("delta", 1, k + 1, rows)], 0, heuristic)
    emit(rows, u[rows, :2], cam.at("alpha", k, rows) * cam.at("le", k, rows), 0, k + 1, w)


def _sun_escape(cam, esc, u, k, heuristic, emit, radius2, pick=None, lights=None):
    """Technique ``s = 0`` for the sun: camera rays that leave the scene after ``x_{k-1}``
    (the sun "vertex" ``x_k`` is a direction, its densities solid-angle ones; recorded as the
    direction with primitive ``-1 - e``)."""
    ok = (esc["slot"] == k) & (esc["le"].amax(-1) > 0)
    rows = (ok if pick is None else ok & pick).nonzero().squeeze(1)
    if rows.numel() == 0:
        return
    val = esc["alpha"][rows] * esc["le"][rows]
    w_sun = esc["w"][rows]
    end = (w_sun, -1 - _sun_emitter(lights, w_sun))
    if k == 1:                 # the pinhole cannot be joined to the sun: the only technique
        emit(rows, u[rows, :2], val, 0, 1, torch.ones_like(val[:, 0]), end=end)
        return
    one = torch.ones_like(rows, dtype=torch.bool)[:, None]
    disk = dot(cam.at("ng", k - 1, rows), w_sun).abs() / (math.pi * radius2)
    w = _mis([cam.span("pfwd", 0, k, rows), _col(esc["pdf_w"][rows])],
             [cam.span("prev", 0, k - 1, rows), _col(disk), _col(esc["pdf_sun"][rows])],
             [one, ~cam.span("delta", 1, k, rows), one], 0, heuristic)
    emit(rows, u[rows, :2], val, 0, k, w, end=end)


def _connect(scene, feats, active, cam, lgt, join, le0, u, rows, s, t, heuristic, emit, spheres, sun):
    """Techniques ``s >= 1``: join ``x_{t-1}`` (or the pinhole) to ``y_{s-1}`` (or the light)."""
    mats, camera = scene.materials, scene.camera
    n = rows.numel()
    kind = join.kind[rows]
    y, ny, yns, ywo = lgt.at("p", s - 1, rows), lgt.at("ng", s - 1, rows), lgt.at("ns", s - 1, rows), lgt.at("wo", s - 1, rows)
    new = {}
    if t == 1:
        # -- the pinhole: splat where y lands on the film ------------------------------------
        film, vis, w_zy, d, cos = camera.project(y)           # w_zy: from the pinhole to y
        imp = camera.importance(cos.clamp_min(1e-30)) * vis
        f_e = imp[:, None].expand(n, 3)          # W; the light side carries 1 / d^2
        z, nz = camera.position.expand(n, 3), torch.zeros_like(y)
        new["cam_t"] = area_density(imp, z, y, ny)
        new["light_t1"] = torch.zeros_like(d)
        alpha_e = torch.ones_like(y)
    else:
        z, nz, zns = cam.at("p", t - 1, rows), cam.at("ng", t - 1, rows), cam.at("ns", t - 1, rows)
        # Directions to the neighbours from the vertices (not the offset rays), as path_space.py.
        zwo, mz = _unit(cam.at("p", t - 2, rows) - z)[0], cam.at("mat", t - 1, rows)
        alpha_e = cam.at("alpha", t - 1, rows)
        film = u[rows, :2]
        if s == 1 and sun:
            is_sun = kind == SUN
            w_zy, d = _unit(y - z)
            w_zy = torch.where(is_sun[:, None], -ywo, w_zy)
            d = torch.where(is_sun, torch.inf, d)
        else:
            w_zy, d = _unit(y - z)
        fs, ft = coordinate_frame(zns)
        wo_l, wi_l = to_local(zwo, fs, ft, zns), to_local(w_zy, fs, ft, zns)
        f_e = mats.eval(mz, wo_l, wi_l, "radiance", active)
        pz = mats.pdf(mz, wo_l, wi_l, active)
        if s == 1:
            new["cam_t"] = join.to_light_vertex(pz, z, y, ny, rows)
        else:
            new["cam_t"] = area_density(pz, z, y, ny)
        # x_{t-2} as sampled from x_{t-1} arriving from y.
        pr = mats.pdf(mz, wi_l, wo_l, active)
        new["light_t2"] = area_density(pr, z, cam.at("p", t - 2, rows), cam.at("ng", t - 2, rows))
    if s == 1:
        # -- y_0 on the light: its emission towards z -------------------------------------
        w_yz = -w_zy
        f_l = le0[rows] * lgt.at("alpha", 0, rows)
        cos_y = dot(ny, w_yz)
        if join.half is not None:     # a two-sided light emits towards z from either face
            cos_y = torch.where(join.half[rows], cos_y.abs(), cos_y)
        geo = cos_y.clamp_min(0) / (d * d).clamp_min(1e-30)
        if "point" in feats.emitters:
            geo = torch.where(kind == POINT, 1.0 / (d * d).clamp_min(1e-30), geo)
        if sun:
            geo = torch.where(kind == SUN, 1.0, geo)
        f_l = f_l * geo[:, None]
        if t >= 2:
            new["light_t1"] = join.from_light_vertex(y, ny, ywo, z, nz, rows)
    else:
        # -- y_{s-1} on a surface: its BSDF from y_{s-2} towards z --------------------------
        w_yz = -w_zy
        my = lgt.at("mat", s - 1, rows)
        ywo = _unit(lgt.at("p", s - 2, rows) - y)[0]
        fs, ft = coordinate_frame(yns)
        wo_l, wi_l = to_local(ywo, fs, ft, yns), to_local(w_yz, fs, ft, yns)
        f_l = mats.eval(my, wo_l, wi_l, "importance", active) * lgt.at("alpha", s - 1, rows)
        if feats.normal_waves:
            f_l = f_l * _shading_fix(ywo, w_yz, yns, ny)
        f_l = f_l / (d * d).clamp_min(1e-30)[:, None]
        if t >= 2:
            new["light_t1"] = area_density(mats.pdf(my, wo_l, wi_l, active), y, z, nz)
        # y_{s-2} as sampled from y_{s-1} arriving from z.
        pr = mats.pdf(my, wi_l, wo_l, active)
        y2, n2 = lgt.at("p", s - 2, rows), lgt.at("ng", s - 2, rows)
        new["cam_t1"] = join.to_light_vertex(pr, y, y2, n2, rows) if s == 2 else area_density(pr, y, y2, n2)
    val = alpha_e * f_e * f_l
    # -- visibility -------------------------------------------------------------------------
    live = (val.amax(-1) > 0).nonzero().squeeze(1)
    if live.numel():
        o, sd, tmax = shadow_ray(z[live], nz[live], y[live], ny[live], w_zy[live], d[live],
                                 unbounded=sun, extent=scene.geometry.extent)
        blocked = scene.geometry.occluded(o, sd, tmax, spheres)
        val[live] = val[live] * (~blocked)[:, None]
    one = torch.ones_like(rows, dtype=torch.bool)[:, None]
    p_cam = [cam.span("pfwd", 0, t, rows), _col(new["cam_t"])]
    p_light = [cam.span("prev", 0, max(t - 2, 0), rows)] + ([_col(new["light_t2"])] if t >= 2 else [])
    p_light += [_col(new.get("light_t1", torch.zeros_like(d))), lgt.span("pfwd", 0, s, rows).flip(1)]
    if s >= 2:
        p_cam += [_col(new["cam_t1"]), lgt.span("prev", 0, s - 2, rows).flip(1)]
    w = _mis(p_cam, p_light, [one, ~cam.span("delta", 1, t, rows), (~lgt.span("delta", 0, s, rows)).flip(1)], s, heuristic)
    emit(rows, film, val, s, t, w)
