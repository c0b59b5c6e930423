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
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from .geometry import shadow_ray
from .mis import mis_weights
from .sampling import coordinate_frame, dot, norm, to_local

__all__ = ["Path", "measurement_contribution", "technique_pdfs", "path_mis_weights",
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


def _frames(scene, path):
    """Per-vertex geometric normal and material id, ``(N, k, 3)`` and ``(N, k)``."""
    n, k, _ = path.points.shape
    flat_p, flat_prim = path.points.reshape(-1, 3), path.prims.reshape(-1)
    ng = scene.geometry.normal(flat_p, flat_prim).reshape(n, k, 3)
    return ng, scene.prim_material[path.prims]


def _bsdf(scene, mat, ng, w_a, w_b, what):
    """``eval`` (``f |cos w_b|``) or ``pdf`` at vertices with normal ``ng`` for ``wo = w_a``, ``wi = w_b``."""
    s, t = coordinate_frame(ng)
    wa, wb = to_local(w_a, s, t, ng), to_local(w_b, s, t, ng)
    if what == "eval":
        return scene.materials.eval(mat, wa, wb)
    return scene.materials.pdf(mat, wa, wb)


def _visible(scene, a, na, b, nb):
    w, d = _unit(b - a)
    o, sd, tmax = shadow_ray(a, na, b, nb, w, d, extent=scene.geometry.extent)
    return ~scene.geometry.occluded(o, sd, tmax)


def measurement_contribution(scene, path: Path) -> torch.Tensor:
    """``f(x)`` (Eq. 15) of every path, ``(N, 3)``, visibility included."""
    pts = path.points
    n, k, _ = pts.shape
    ng, mat = _frames(scene, path)
    cam = scene.camera
    x0 = cam.position.expand(n, 3)
    film, visible, dcam, dist0, cos_cam = cam.project(pts[:, 0])
    cos1 = dot(ng[:, 0], -dcam).abs()
    f = (visible & _visible(scene, pts[:, 0], ng[:, 0], x0, torch.zeros_like(x0))).to(pts.dtype)
    f = (f * cam.importance(cos_cam.clamp_min(1e-30)) * cos1 / dist0 ** 2)[:, None].expand(n, 3)
    prev = x0
    for i in range(k - 1):            # vertex x_{i+1} (index i), scattering towards x_{i+2}
        w_prev, _ = _unit(prev - pts[:, i])
        w_next, d = _unit(pts[:, i + 1] - pts[:, i])
        fs_cos = _bsdf(scene, mat[:, i], ng[:, i], w_prev, w_next, "eval")     # f_s |cos_i|
        cos_next = dot(ng[:, i + 1], -w_next).abs()
        vis = _visible(scene, pts[:, i], ng[:, i], pts[:, i + 1], ng[:, i + 1]).to(pts.dtype)
        f = f * fs_cos * (vis * cos_next / d ** 2)[:, None]
        prev = pts[:, i]
    w_back, _ = _unit(prev - pts[:, -1])
    return f * scene.lights.emitted(path.prims[:, -1], ng[:, -1], w_back)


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


def vertex_pdfs(scene, path: Path):
    """Both densities of every vertex ``x_0 .. x_k`` of paths ending on an area light.

    Returns ``p_cam, p_light, connectible``, each ``(N, k + 1)``: ``p_cam[:, i]`` the area
    density of ``x_i`` sampled from the camera side (``x_0``, the pinhole, has 1),
    ``p_light[:, i]`` from the light side (``x_k`` by area on the emitters, ``x_{k-1}`` by
    cosine-weighted emission; ``x_0`` has 0: a pinhole cannot be hit), ``connectible``
    false at delta vertices (the pinhole and the light vertex are connectible).
    """
    pts = path.points
    n, k, _ = pts.shape
    ng, mat = _frames(scene, path)
    delta = scene.materials.delta[mat]                                     # (N, k)
    cam = scene.camera
    x0 = cam.position.expand(n, 3)
    one, zero = torch.ones(n, dtype=pts.dtype, device=pts.device), torch.zeros(n, dtype=pts.dtype, device=pts.device)
    xs = [x0] + [pts[:, i] for i in range(k)]                              # x_0 .. x_k
    ns = [torch.zeros_like(x0)] + [ng[:, i] for i in range(k)]
    dl = [torch.zeros_like(one, dtype=torch.bool)] + [delta[:, i] for i in range(k)]
    _, visible, _, _, cos_cam = cam.project(pts[:, 0])
    p_cam = [one, visible.to(pts.dtype) * area_density(cam.importance(cos_cam.clamp_min(1e-30)),
                                                     x0, xs[1], ns[1])]
    for i in range(2, k + 1):          # x_i by BSDF sampling at x_{i-1}, arrived from x_{i-2}
        p_cam.append(bsdf_area_pdf(scene, mat[:, i - 2], ns[i - 1], xs[i - 1], xs[i - 2], xs[i],
                                   ns[i], dl[i - 1]))
    p_light = [None] * (k + 1)
    p_light[k] = scene.lights.prim_pdf_area[path.prims[:, -1]]
    p_light[0] = zero
    if k >= 2:
        w, _ = _unit(xs[k - 1] - xs[k])
        p_light[k - 1] = area_density(dot(ns[k], w).clamp_min(0) / math.pi, xs[k], xs[k - 1], ns[k - 1])
    for i in range(k - 2, 0, -1):      # x_i by BSDF sampling at x_{i+1}, arrived from x_{i+2}
        p_light[i] = bsdf_area_pdf(scene, mat[:, i], ns[i + 1], xs[i + 1], xs[i + 2], xs[i],
                                   ns[i], dl[i + 1])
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
        pts, ng = path.points, _frames(scene, path)[0]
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
