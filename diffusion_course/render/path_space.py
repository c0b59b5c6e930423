"""Path space made explicit: f(x), the techniques' area densities p_i(x), MIS weights.

The course's Eqs. 11-16 (Veach 1997, Ch. 8): a pixel value is an integral over
paths ``x = (x_0, x_1, ..., x_k)``, ``x_0`` the pinhole, ``x_1 .. x_k`` surface
points in area measure, ``x_k`` on an emitter,

    I = int f(x) d mu(x),
    f(x) = Le(x_k -> x_{k-1}) G(x_k, x_{k-1})
           prod_{i=1}^{k-1} f_s(x_{i+1} -> x_i -> x_{i-1}) G(x_i, x_{i-1}) ... W(x_1 -> x_0),

with ``G(a, b) = V(a, b) |cos_a| |cos_b| / |a - b|^2``. For the pinhole the
sensor term ``W G(x_1, x_0)`` is ``cos_{x_1} / (A cos^3 theta |x_1 - x_0|^2)``
with ``A`` the film area at distance 1 (``camera.py``): normalized to the whole
film, so ``f / p`` is what integrators splat and the image is
``num_pixels / N`` times the splats summed per pixel.

Three techniques sample such a path, each with its density in area measure:

* ``"camera"``: ``x_1`` from the film, ``x_2 .. x_k`` by BSDF sampling (path tracing);
* ``"nee"``: as ``"camera"`` up to ``x_{k-1}``, then ``x_k`` by light sampling;
* ``"light"``: ``x_k`` on the light, a cosine-weighted direction to ``x_{k-1}``,
  BSDF sampling down to ``x_1``, connected to the pinhole (light tracing).

All three are members of one family (Veach 1997, Sec. 10.2): the technique
``(s, t)`` samples the ``t`` vertices ``x_0 .. x_{t-1}`` from the camera and the
``s = k + 1 - t`` vertices ``x_k .. x_t`` from a light, and joins ``x_{t-1}`` to
``x_t``. Its density is a product of *vertex densities*,

    p_s(x) = prod_{i < t} p_cam(x_i) * prod_{i >= t} p_light(x_i),

``p_cam(x_i)`` the area density of ``x_i`` sampled from ``x_{i-1}`` (coming from
``x_{i-2}``), ``p_light(x_i)`` that of ``x_i`` sampled from ``x_{i+1}`` (coming from
``x_{i+2}``). ``"camera"`` is ``s = 0``, ``"nee"`` ``s = 1``, ``"light"`` ``s = k``.
:func:`vertex_pdfs` evaluates both densities of every vertex of a given path,
:func:`strategy_pdfs` multiplies them into the ``k + 1`` technique densities and
:func:`strategy_weights` into their MIS weights; bidirectional path tracing
(``bdpt.py``) takes its weights from the same two functions.

Delta vertices (mirror, glass). A direction sampled at a delta vertex has a
delta density; it appears once in every technique that can make the path, so
it cancels from the weights and is written as the marker 1 (as pbrt does). A
technique that would join a delta vertex to anything has density zero: a delta
BSDF cannot be evaluated at a given pair of directions. Densities leave out
Russian roulette (a constant factor per technique at a given depth) and are zero
where a technique cannot make the path (NEE on a length-1 path has the
light-tracing technique's density: it is the same technique). ``mis_weights``
(``mis.py``) turns them into balance or power weights that sum to one. This
module evaluates given paths, it does not trace them; ``measurement_contribution``
is zero on paths with delta vertices (their ``f`` is a distribution).

Lights. ``x_k`` lies on an area light, or is a point light or the sun, stored
with primitive ``-1 - e`` (``e`` the emitter's index, :func:`light_ends`): a
point light's position is a delta in position (its ``p_light`` is the
probability of choosing it, its ``p_cam`` zero: no ray hits it, and ``f`` has
``I / d^2`` with no cosine at the light); the sun's vertex is the direction
towards it, measured in solid angle at ``x_{k-1}`` (``f`` has its radiance and
no ``1 / d^2``; ``p_light`` its cone's density, ``p_cam`` the BSDF's solid-angle
density, and the vertex after it a point on a disk of the scene's bounding
radius, as light tracing draws it). A two-sided area light emits on both faces;
a light subpath picks the face by a coin flip, so its emission density is half
the cosine density on either face (:func:`emission_pdf`).

Shading normals. Where a scene perturbs normals (normal waves), BSDFs are
evaluated and their densities taken about the shading normal, geometry terms
and area conversions about the geometric one, and ``f`` is zero where the
shading frame puts a direction on the other geometric side: the path tracer's
``f`` exactly (``pathtracer.sample_direction``). BDPT's light subpaths carry
Veach's adjoint correction so that they estimate the same ``f``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from .geometry import shadow_ray
from .lights import POINT, SUN
from .mis import mis_weights
from .sampling import coordinate_frame, dot, norm, to_local

__all__ = ["Path", "measurement_contribution", "technique_pdfs", "path_mis_weights", "light_ends",
           "shading_normals", "emission", "emission_pdf", "light_vertex_pdf",
           "area_density", "bsdf_pdf", "bsdf_area_pdf", "vertex_pdfs", "strategy_pdfs", "strategy_weights"]


@dataclass
class Path:
    """``N`` paths of ``k`` surface vertices: ``points (N, k, 3)`` (``x_1 .. x_k``, ``x_k`` on
    an emitter) and ``prims (N, k)`` the primitive of each vertex. ``x_0`` is the pinhole."""

    points: torch.Tensor
    prims: torch.Tensor


def _unit(v):
    d = norm(v)
    return v / d.clamp_min(1e-30)[..., None], d


def light_ends(scene, prims_last):
    """What ends each path: ``point (N,)``, ``sun (N,)`` bools and the emitter index ``e (N,)``
    (into ``scene.lights``) of the delta and distant lights, stored as primitive ``-1 - e``;
    rows with a primitive (``prims_last >= 0``) end on an area light."""
    lights = scene.lights
    neg = prims_last < 0
    e = (-1 - prims_last).clamp(0, max(lights.count - 1, 0))
    kind = lights.kind[e]
    return neg & (kind == POINT), neg & (kind == SUN), e


def shading_normals(scene, points, prims, ng):
    """The normals BSDFs are evaluated about, ``(N, 3)``: perturbed by the scene's normal waves
    as the path and light tracers do, else the geometric ``ng``."""
    if not scene.features.normal_waves:
        return ng
    return scene.waves.shading_normal(scene.prim_material[prims.clamp(min=0)], points, ng)


def _frames(scene, path):
    """Per vertex: geometric and shading normals ``(N, k, 3)`` (zero at a point or sun end),
    the material id ``(N, k)`` and whether the vertex is specular ``(N, k)``."""
    n, k, _ = path.points.shape
    flat_p, flat_prim = path.points.reshape(-1, 3), path.prims.reshape(-1)
    surf = flat_prim >= 0
    prim = flat_prim.clamp(min=0)
    ng = torch.where(surf[:, None], scene.geometry.normal(flat_p, prim), 0.0)
    ns = torch.where(surf[:, None], shading_normals(scene, flat_p, prim, ng), 0.0)
    mat = scene.prim_material[prim]
    delta = scene.materials.delta[mat] & surf
    return ng.reshape(n, k, 3), ns.reshape(n, k, 3), mat.reshape(n, k), delta.reshape(n, k)


def _bsdf(scene, mat, n, w_a, w_b, what, ng=None):
    """``eval`` (``f |cos w_b|``) or ``pdf`` at vertices with shading normal ``n`` for ``wo = w_a``,
    ``wi = w_b``. With the geometric normal ``ng`` (perturbed shading normals), ``eval`` is zero
    where ``w_b`` leaves on another geometric side than the shading frame says, as the path
    tracer's weight is (``pathtracer.sample_direction``)."""
    s, t = coordinate_frame(n)
    wa, wb = to_local(w_a, s, t, n), to_local(w_b, s, t, n)
    if what == "eval":
        f = scene.materials.eval(mat, wa, wb)
        if ng is not None:
            same = (dot(w_b, ng) * dot(w_a, ng) > 0) == (wa[:, 2] * wb[:, 2] > 0)
            f = torch.where(same[:, None], f, 0.0)
        return f
    return scene.materials.pdf(mat, wa, wb)


def _visible(scene, a, na, b, nb):
    w, d = _unit(b - a)
    o, sd, tmax = shadow_ray(a, na, b, nb, w, d, extent=scene.geometry.extent)
    return ~scene.geometry.occluded(o, sd, tmax)


def _edge(scene, a, na, b, nb, point, sun):
    """The edge from ``a`` to the next vertex ``b``: unit direction ``w (N, 3)``, the factor
    ``|cos_b| / d^2`` (``1 / d^2`` at a point light, 1 towards the sun, where ``b`` is the
    direction to it) and visibility ``(N,)`` float."""
    w, d = _unit(b - a)
    w = torch.where(sun[:, None], b, w)
    d = torch.where(sun, torch.inf, d)
    g = torch.where(point, 1.0 / (d * d).clamp_min(1e-30), dot(nb, -w).abs() / (d * d).clamp_min(1e-30))
    g = torch.where(sun, 1.0, g)
    o, sd, tmax = shadow_ray(a, na, torch.where(sun[:, None], a, b), nb, w, d,
                             unbounded=bool(sun.any()), extent=scene.geometry.extent)
    return w, g, (~scene.geometry.occluded(o, sd, tmax)).to(a.dtype)


def _sun_radiance(lights, e, w):
    """Radiance ``(N, 3)`` of sun emitters ``e (N,)`` seen along directions ``w (N, 3)`` (zero
    outside their cones)."""
    si = (lights.local[e]).clamp(0, max(lights.n_sun - 1, 0))
    to_sun = -lights.sun_direction[si]
    cr = torch.linalg.cross(w, to_sun, dim=-1)
    inside = (dot(w, to_sun) > 0) & (dot(cr, cr) <= lights.sun_sin2[si])
    return lights.sun_radiance[si] * inside[:, None]


def emission(scene, path: Path, x_prev: torch.Tensor, ng_last: torch.Tensor):
    """What the last vertex sends back along the path, ``(N, 3)``: radiance towards ``x_prev``
    (area lights; two-sided ones on both sides), the intensity ``I`` of a point light, the
    sun's radiance along the stored direction."""
    lights = scene.lights
    last, prim = path.points[:, -1], path.prims[:, -1]
    point, sun, e = light_ends(scene, prim)
    w_back, _ = _unit(x_prev - last)
    le = lights.emitted(prim.clamp(min=0), ng_last, w_back)
    if lights.n_point:
        li = lights.local[e].clamp(0, lights.n_point - 1)
        le = torch.where(point[:, None], lights.point_intensity[li], le)
    if lights.n_sun:
        le = torch.where(sun[:, None], _sun_radiance(lights, e, last), le)
    return le


def _contribution(scene, path: Path, delta_terms=None) -> torch.Tensor:
    """``f`` of every path, ``(N, 3)``: Eq. 15, or with ``delta_terms(mat, ns, w_prev, w_next) ->
    (rho, lobe)`` the generalized contribution of ``path_specular.py`` (delta weights at
    specular vertices, no geometry term after them, zero where a specular vertex is followed by
    a point light: that vertex would have to be determined onto the light's position)."""
    pts = path.points
    n, k, _ = pts.shape
    ng, ns, mat, delta = _frames(scene, path)
    point, sun, _ = light_ends(scene, path.prims[:, -1])
    none = torch.zeros_like(point)
    waves = scene.features.normal_waves
    cam = scene.camera
    x0 = cam.position.expand(n, 3)
    first = pts[:, 0]
    sun1 = sun if k == 1 else none
    film, visible, dcam, dist0, cos_cam = cam.project(torch.where(sun1[:, None], x0 + first, first))
    _, g0, vis0 = _edge(scene, first, ng[:, 0], x0, torch.zeros_like(x0), none, none)
    g0 = torch.where(sun1, 1.0, dot(ng[:, 0], -dcam).abs() / (dist0 * dist0).clamp_min(1e-30))
    if k == 1 and scene.lights.n_sun and bool(sun.any()):   # the pinhole sees the sun: along the ray
        _, _, vs = _edge(scene, x0, torch.zeros_like(x0), first, ng[:, 0], none, sun)
        vis0 = torch.where(sun, vs, vis0)
    # Off the film the importance is zero (not evaluated: behind the pinhole it overflows).
    imp = torch.where(visible, cam.importance(cos_cam.clamp_min(1e-6)), 0.0)
    f = (vis0 * imp * g0)[:, None].expand(n, 3)
    prev = x0
    for i in range(k - 1):            # vertex x_{i+1} (index i), scattering towards x_{i+2}
        end = i == k - 2
        w_prev, _ = _unit(prev - pts[:, i])
        w_next, g, vis = _edge(scene, pts[:, i], ng[:, i], pts[:, i + 1], ng[:, i + 1],
                               point if end else none, sun if end else none)
        fs = _bsdf(scene, mat[:, i], ns[:, i], w_prev, w_next, "eval", ng[:, i] if waves else None)
        if delta_terms is not None and bool(delta[:, i].any()):
            rows = delta[:, i].nonzero().squeeze(1)
            rho, _ = delta_terms(scene, mat[rows, i], ns[rows, i], w_prev[rows], w_next[rows])
            if waves:            # the shading frame's side must be the geometric one (as above)
                a_, b_, n_, m_ = w_prev[rows], w_next[rows], ng[rows, i], ns[rows, i]
                same = (dot(a_, n_) * dot(b_, n_) > 0) == (dot(a_, m_) * dot(b_, m_) > 0)
                rho = torch.where(same[:, None], rho, 0.0)
            fs = fs.clone()
            fs[rows] = rho
            g = torch.where(delta[:, i], vis, g * vis)   # no geometry term after a specular vertex
            if end:
                g = torch.where(delta[:, i] & point, 0.0, g)
        else:
            g = g * vis
        f = f * fs * g[:, None]
        prev = pts[:, i]
    return f * emission(scene, path, prev, ng[:, -1])


def measurement_contribution(scene, path: Path) -> torch.Tensor:
    """``f(x)`` (Eq. 15) of every path, ``(N, 3)``, visibility included. The last vertex is on
    an area light, or is a point light (primitive ``-1 - e``, its position stored) or the sun
    (the direction towards it stored; the sun "vertex" is measured in solid angle at ``x_{k-1}``).
    BSDFs are evaluated about the shading normals, as the path tracer does."""
    return _contribution(scene, path)


def area_density(pdf_w, x_from, x_to, n_to):
    """A solid-angle density at ``x_from`` of the direction to ``x_to`` as an area density
    at ``x_to`` (normal ``n_to``): ``p_w |cos_to| / |x_to - x_from|^2``. All ``(N,)`` / ``(N, 3)``."""
    w, d = _unit(x_to - x_from)
    return pdf_w * dot(n_to, w).abs() / (d * d).clamp_min(1e-30)


def bsdf_pdf(scene, mat, n, x, x_prev, x_next, delta):
    """Solid-angle density at ``x`` (material ``mat``, frame normal ``n``) of the direction to
    ``x_next`` for a path arriving from ``x_prev``: the marker 1 where ``delta`` (see the module
    docstring). ``(N,)``."""
    w_prev, _ = _unit(x_prev - x)
    w_next, _ = _unit(x_next - x)
    p = _bsdf(scene, mat, n, w_prev, w_next, "pdf")
    return torch.where(delta, torch.ones_like(p), p)


def bsdf_area_pdf(scene, mat, n, x, x_prev, x_next, n_next, delta):
    """:func:`bsdf_pdf` as an area density at ``x_next`` (normal ``n_next``). ``(N,)``."""
    p = bsdf_pdf(scene, mat, n, x, x_prev, x_next, delta)
    return torch.where(delta, p, area_density(p, x, x_next, n_next))


def emission_pdf(scene, prims, x_light, n_light, x, n_x):
    """Area density at ``x`` (normal ``n_x``) of the first vertex after the light vertex
    ``x_light`` (normal ``n_light``, primitive ``prims``): cosine-weighted emission from an area
    light -- half of it on each side of a two-sided one, whose side is a coin flip
    (``Lights.sample_emission``) -- uniform directions from a point light, and from the sun
    (``x_light`` its direction) a point uniform on a disk of the scene's bounding radius,
    ``|cos| / (pi R^2)``. ``(N,)``."""
    lights = scene.lights
    point, sun, _ = light_ends(scene, prims)
    w, _ = _unit(x - x_light)
    cos = dot(n_light, w)
    if lights.two_sided:
        two = lights.prim_two_sided[prims.clamp(min=0)] & (prims >= 0)
        cos = torch.where(two, 0.5 * cos.abs(), cos)
    p = area_density(cos.clamp_min(0) / math.pi, x_light, x, n_x)
    if lights.n_point:
        p = torch.where(point, area_density(torch.full_like(p, 0.25 / math.pi), x_light, x, n_x), p)
    if lights.n_sun:
        p = torch.where(sun, dot(n_x, x_light).abs() / (math.pi * lights.bounds[1] ** 2), p)
    return p


def light_vertex_pdf(scene, prims):
    """Density ``(N,)`` of the light vertex as a light subpath starts: by area on area lights
    (``P(emitter) / area``), ``P(emitter)`` for a point light (a delta in position), and
    ``P(emitter) / (2 pi (1 - cos alpha))`` in solid angle for the sun's direction."""
    lights = scene.lights
    point, sun, e = light_ends(scene, prims)
    p = lights.prim_pdf_area[prims.clamp(min=0)]
    if lights.n_point:
        p = torch.where(point, lights.select_pdf[e], p)
    if lights.n_sun:
        si = lights.local[e].clamp(0, lights.n_sun - 1)
        p = torch.where(sun, lights.select_pdf[e] / (2.0 * math.pi * lights.sun_h[si]), p)
    return p


def vertex_pdfs(scene, path: Path):
    """Both densities of every vertex ``x_0 .. x_k`` of paths ending on a light.

    Returns ``p_cam, p_light, connectible``, each ``(N, k + 1)``: ``p_cam[:, i]`` the area
    density of ``x_i`` sampled from the camera side (``x_0``, the pinhole, has 1),
    ``p_light[:, i]`` from the light side (``x_k`` by :func:`light_vertex_pdf`, ``x_{k-1}`` by
    :func:`emission_pdf`; ``x_0`` has 0: a pinhole cannot be hit), ``connectible``
    false at delta vertices (the pinhole and the light vertex are connectible). A point light
    cannot be hit (``p_cam`` 0); the sun's direction is hit with the BSDF's solid-angle density.
    BSDF densities are about the shading normals, area conversions about the geometric ones.
    """
    pts = path.points
    n, k, _ = pts.shape
    ng, ns, mat, delta = _frames(scene, path)
    point, sun, _ = light_ends(scene, path.prims[:, -1])
    cam = scene.camera
    x0 = cam.position.expand(n, 3)
    one, zero = torch.ones(n, dtype=pts.dtype, device=pts.device), torch.zeros(n, dtype=pts.dtype, device=pts.device)
    xs = [x0] + [pts[:, i] for i in range(k)]                              # x_0 .. x_k
    # Towards the sun the BSDF only needs a direction: a point one unit along it.
    xs_dir = xs[:k] + [torch.where(sun[:, None], xs[k - 1] + pts[:, -1], xs[k])]
    gs = [torch.zeros_like(x0)] + [ng[:, i] for i in range(k)]
    sh = [torch.zeros_like(x0)] + [ns[:, i] for i in range(k)]
    dl = [torch.zeros_like(one, dtype=torch.bool)] + [delta[:, i] for i in range(k)]
    sun1 = sun if k == 1 else torch.zeros_like(sun)
    _, visible, _, _, cos_cam = cam.project(torch.where(sun1[:, None], x0 + pts[:, 0], pts[:, 0]))
    imp = torch.where(visible, cam.importance(cos_cam.clamp_min(1e-6)), 0.0)
    p_cam = [one, torch.where(sun1, imp, area_density(imp, x0, xs[1], gs[1]))]
    for i in range(2, k + 1):          # x_i by BSDF sampling at x_{i-1}, arrived from x_{i-2}
        p = bsdf_area_pdf(scene, mat[:, i - 2], sh[i - 1], xs[i - 1], xs[i - 2], xs_dir[i], gs[i], dl[i - 1])
        if i == k and (scene.lights.n_point or scene.lights.n_sun):     # only where the scene has them
            p = torch.where(point, 0.0, torch.where(
                sun, bsdf_pdf(scene, mat[:, i - 2], sh[i - 1], xs[i - 1], xs[i - 2], xs_dir[i], dl[i - 1]), p))
        p_cam.append(p)
    p_light = [None] * (k + 1)
    p_light[k] = light_vertex_pdf(scene, path.prims[:, -1])
    p_light[0] = zero
    if k >= 2:
        p_light[k - 1] = emission_pdf(scene, path.prims[:, -1], xs[k], gs[k], xs[k - 1], gs[k - 1])
    for i in range(k - 2, 0, -1):      # x_i by BSDF sampling at x_{i+1}, arrived from x_{i+2}
        p_light[i] = bsdf_area_pdf(scene, mat[:, i], sh[i + 1], xs[i + 1], xs_dir[i + 2], xs[i],
                                   gs[i], dl[i + 1])
    conn = torch.stack([~d for d in dl], 1)
    conn[:, k] = True
    return torch.stack(p_cam, 1), torch.stack(p_light, 1), conn


def strategy_pdfs(p_cam, p_light, connectible):
    """Densities ``(N, k + 1)`` of the techniques ``s = 0 .. k`` (``s`` light vertices,
    ``t = k + 1 - s`` camera vertices) from :func:`vertex_pdfs`-style ``(N, k + 1)`` inputs:
    ``prod_{i < t} p_cam[i] prod_{i >= t} p_light[i]``, zero where ``s >= 1`` would join a
    vertex that is not connectible. Computed in float64 (products of ``k`` densities)."""
    pc, pl = p_cam.double(), p_light.double()
    # Column s holds t = k + 1 - s: reversed columns, so slices do what gathers would.
    pre = torch.cumprod(pc, 1).flip(1)                                # pre[:, s] = prod_{i < t}
    suf = torch.cumprod(pl[:, 1:].flip(1), 1)                         # suf[:, s - 1] = prod_{i >= t}
    p = torch.cat([pre[:, :1], pre[:, 1:] * suf], 1)
    # s >= 1 joins x_{t-1} to x_t: both must be connectible.
    c = connectible.flip(1)                                           # c[:, s] is vertex k - s
    joins = c[:, 1:] & c[:, :-1]
    return torch.cat([p[:, :1], torch.where(joins, p[:, 1:], 0.0)], 1)


def strategy_weights(p_cam, p_light, connectible, heuristic: str = "power"):
    """MIS weights ``(N, k + 1)`` of the techniques ``s = 0 .. k`` (Eq. 16, one sample of
    each technique per path), in the dtype of ``p_cam``; rows sum to one wherever some
    technique can make the path."""
    p = strategy_pdfs(p_cam, p_light, connectible)
    p = p / p.amax(1, keepdim=True).clamp_min(1e-300)       # scale-free: no overflow in mis_weights
    return mis_weights(p.T, None, heuristic).T.to(p_cam.dtype)


def technique_pdfs(scene, path: Path) -> dict[str, torch.Tensor]:
    """Area-measure densities ``{"camera", "nee", "light"}: (N,)`` of sampling each path
    (the techniques ``s = 0``, ``1`` and ``k`` of :func:`strategy_pdfs`)."""
    k = path.points.shape[1]
    p_cam, p_light, conn = vertex_pdfs(scene, path)
    p = strategy_pdfs(p_cam, p_light, conn).to(path.points.dtype)
    if k >= 2:
        # NEE picks x_k with the light's own sampling (solid angle for spheres seen from
        # outside), not by area as a light subpath starts: its x_k density differs.
        pts, ng = path.points, _frames(scene, path)[0]     # (area lights: NEE's own density)
        p_light = p_light.clone()
        p_light[:, k] = scene.lights.pdf_nee_area(pts[:, -2], pts[:, -1], ng[:, -1], path.prims[:, -1])
        p_nee = strategy_pdfs(p_cam, p_light, conn)[:, 1].to(pts.dtype)
    else:
        p_nee = torch.zeros_like(p[:, 0])
    return {"camera": p[:, 0], "nee": p_nee, "light": p[:, k]}


def path_mis_weights(pdfs: dict, counts: dict | None = None, heuristic: str = "balance"):
    """MIS weights ``{name: (N,)}`` from :func:`technique_pdfs` (Eq. 16); ``counts`` are the
    numbers of paths each technique traces (default equal)."""
    names = list(pdfs)
    c = None if counts is None else [counts[nm] for nm in names]
    w = mis_weights(torch.stack([pdfs[nm] for nm in names]), c, heuristic)
    return dict(zip(names, w))
