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

Densities leave out Russian roulette (a constant factor per technique at a
given depth) and are zero where a technique cannot make the path (delta
vertices, NEE on a length-1 path). ``mis_weights`` (``mis.py``) turns them into
balance or power weights that sum to one. This module is for teaching and
testing: it evaluates given paths, it does not trace them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from .geometry import shadow_ray
from .mis import mis_weights
from .sampling import coordinate_frame, dot, norm, to_local

__all__ = ["Path", "measurement_contribution", "technique_pdfs", "path_mis_weights"]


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


def _camera_chain(scene, path, ng, mat, upto):
    """Area density of ``x_1 .. x_upto`` by camera + BSDF sampling, ``(N,)``."""
    pts = path.points
    n = pts.shape[0]
    cam = scene.camera
    _, visible, dcam, dist0, cos_cam = cam.project(pts[:, 0])
    p = visible.to(pts.dtype) * cam.importance(cos_cam.clamp_min(1e-30)) * dot(ng[:, 0], -dcam).abs() / dist0 ** 2
    prev = cam.position.expand(n, 3)
    for i in range(upto - 1):
        w_prev, _ = _unit(prev - pts[:, i])
        w_next, d = _unit(pts[:, i + 1] - pts[:, i])
        pw = _bsdf(scene, mat[:, i], ng[:, i], w_prev, w_next, "pdf")
        p = p * pw * dot(ng[:, i + 1], -w_next).abs() / d ** 2
        prev = pts[:, i]
    return p


def technique_pdfs(scene, path: Path) -> dict[str, torch.Tensor]:
    """Area-measure densities ``{"camera", "nee", "light"}: (N,)`` of sampling each path."""
    pts = path.points
    n, k, _ = pts.shape
    ng, mat = _frames(scene, path)
    p_cam = _camera_chain(scene, path, ng, mat, k)
    p_area = scene.lights.prim_pdf_area[path.prims[:, -1]]
    if k >= 2:
        p_nee = _camera_chain(scene, path, ng, mat, k - 1) * scene.lights.pdf_nee_area(
            pts[:, -2], pts[:, -1], ng[:, -1], path.prims[:, -1])
    else:
        p_nee = torch.zeros(n, dtype=pts.dtype, device=pts.device)
    # Light tracing: x_k by area, cosine-weighted emission towards x_{k-1}, then BSDF sampling.
    p_lt = p_area.clone()
    if k >= 2:
        w, d = _unit(pts[:, -2] - pts[:, -1])
        p_lt = p_lt * dot(ng[:, -1], w).clamp_min(0) / math.pi * dot(ng[:, -2], -w).abs() / d ** 2
        for i in range(k - 2, 0, -1):         # at x_{i+1} (index i), sample towards x_i (index i - 1)
            w_light, _ = _unit(pts[:, i + 1] - pts[:, i])
            w_next, d = _unit(pts[:, i - 1] - pts[:, i])
            pw = _bsdf(scene, mat[:, i], ng[:, i], w_light, w_next, "pdf")
            p_lt = p_lt * pw * dot(ng[:, i - 1], -w_next).abs() / d ** 2
    # The camera connection from x_1 needs x_1 non-delta (a delta BSDF cannot be evaluated).
    p_lt = torch.where(scene.materials.delta[mat[:, 0]], torch.zeros_like(p_lt), p_lt)
    if k >= 2:
        p_nee = torch.where(scene.materials.delta[mat[:, -2]], torch.zeros_like(p_nee), p_nee)
    return {"camera": p_cam, "nee": p_nee, "light": p_lt}


def path_mis_weights(pdfs: dict, counts: dict | None = None, heuristic: str = "balance"):
    """MIS weights ``{name: (N,)}`` from :func:`technique_pdfs` (Eq. 16); ``counts`` are the
    numbers of paths each technique traces (default equal)."""
    names = list(pdfs)
    c = None if counts is None else [counts[nm] for nm in names]
    w = mis_weights(torch.stack([pdfs[nm] for nm in names]), c, heuristic)
    return dict(zip(names, w))
