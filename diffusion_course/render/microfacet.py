"""Fresnel equations and the GGX (Trowbridge-Reitz) microfacet distribution.

Everything is in the local shading frame (``+z`` is the normal) and follows
Mitsuba 3's conventions, so that our materials and its ``dielectric`` and
``roughconductor`` plugins describe the same surfaces:

* :func:`fresnel_dielectric` returns the reflectance together with the signed
  cosine of the transmitted direction and both relative indices;
* :func:`fresnel_conductor` is the exact unpolarized conductor reflectance for a
  complex index ``eta + i k`` (per colour channel);
* GGX with the separable Smith shadowing ``G = G1(wi) G1(wo)`` and sampling of
  the *visible* normals (Heitz 2018, "Sampling the GGX distribution of visible
  normals"), whose density is ``G1(wo) D(m) max(0, wo.m) / wo_z``.

Shapes: directions ``(N, 3)``, scalars ``(N,)``, colours ``(N, 3)``.
"""

from __future__ import annotations

import math

import torch

from .sampling import dot, norm, vec3

__all__ = [
    "fresnel_dielectric", "fresnel_conductor", "reflect", "refract",
    "ggx_d", "ggx_g1", "ggx_sample_visible", "ggx_pdf_visible",
]


def fresnel_dielectric(cos_i: torch.Tensor, eta: float | torch.Tensor):
    """Unpolarized Fresnel reflectance at a smooth dielectric interface.

    ``cos_i``: ``(N,)`` cosine of the incident direction with the normal (its
    sign says which side it comes from: positive = outside). ``eta``: interior
    over exterior index. Returns ``(F, cos_t, eta_it, eta_ti)``: ``F`` in
    [0, 1] (1 under total internal reflection), ``cos_t`` signed opposite to
    ``cos_i``, and the relative indices across the interface.
    """
    eta = torch.as_tensor(eta, dtype=cos_i.dtype, device=cos_i.device)
    outside = cos_i >= 0
    eta_it = torch.where(outside, eta, 1.0 / eta)
    eta_ti = 1.0 / eta_it
    cos_t_sqr = 1.0 - (1.0 - cos_i * cos_i) * eta_ti * eta_ti   # Snell: sin_t = eta_ti sin_i
    ci = cos_i.abs()
    ct = torch.sqrt(torch.clamp(cos_t_sqr, min=0.0))
    a_s = (ci - eta_it * ct) / (ci + eta_it * ct)
    a_p = (ct - eta_it * ci) / (ct + eta_it * ci)
    f = 0.5 * (a_s * a_s + a_p * a_p)
    f = torch.where(eta == 1.0, torch.zeros_like(f), f)
    f = torch.where((ci == 0) & (eta != 1.0), torch.ones_like(f), f)
    f = torch.where(cos_t_sqr <= 0, torch.ones_like(f), f)     # total internal reflection
    cos_t = -torch.copysign(ct, cos_i)
    return f, cos_t, eta_it, eta_ti


def fresnel_conductor(cos_i: torch.Tensor, eta: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
    """Unpolarized reflectance of a conductor with complex index ``eta + i k``.

    ``cos_i``: ``(N,)`` (only its magnitude matters), ``eta, k``: ``(N, 3)``.
    Returns ``(N, 3)``. ``eta = 0, k = 1`` gives a perfect reflector (``F = 1``).
    """
    c2 = (cos_i * cos_i)[:, None]
    s2 = 1.0 - c2
    s4 = s2 * s2
    temp1 = eta * eta - k * k - s2
    a2pb2 = torch.sqrt(torch.clamp(temp1 * temp1 + 4.0 * k * k * eta * eta, min=0.0))
    a = torch.sqrt(torch.clamp(0.5 * (a2pb2 + temp1), min=0.0))
    term1 = a2pb2 + c2
    term2 = 2.0 * cos_i.abs()[:, None] * a
    r_s = (term1 - term2) / (term1 + term2)
    term3 = a2pb2 * c2 + s4
    term4 = term2 * s2
    r_p = r_s * (term3 - term4) / (term3 + term4)
    return 0.5 * (r_s + r_p)


def reflect(w: torch.Tensor, m: torch.Tensor | None = None) -> torch.Tensor:
    """Mirror ``w`` about ``m`` (about ``+z`` when ``m`` is None). ``(N, 3)``."""
    if m is None:
        return vec3(-w[:, 0], -w[:, 1], w[:, 2])
    return 2.0 * dot(w, m)[:, None] * m - w


def refract(w: torch.Tensor, cos_t: torch.Tensor, eta_ti: torch.Tensor) -> torch.Tensor:
    """Refract ``w`` through the ``z = 0`` interface, given the signed ``cos_t`` from Fresnel."""
    return vec3(-eta_ti * w[:, 0], -eta_ti * w[:, 1], cos_t)


def ggx_d(m: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
    """GGX normal distribution ``D(m) = 1 / (pi a^2 cos^4 (1 + tan^2 / a^2)^2)``; ``(N,)``."""
    a2 = alpha * alpha
    cos2 = m[:, 2] * m[:, 2]
    denom = cos2 * (a2 - 1.0) + 1.0
    d = a2 / (math.pi * denom * denom)
    return torch.where(m[:, 2] > 0, d, torch.zeros_like(d))


def ggx_g1(w: torch.Tensor, m: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
    """Smith masking ``G1(w, m) = 2 / (1 + sqrt(1 + a^2 tan^2 theta))``, zero on the wrong side."""
    cos2 = w[:, 2] * w[:, 2]
    tan2 = torch.clamp(1.0 - cos2, min=0.0) / cos2.clamp_min(1e-30)
    g = 2.0 / (1.0 + torch.sqrt(1.0 + alpha * alpha * tan2))
    ok = (dot(w, m) * w[:, 2]) > 0
    return torch.where(ok, g, torch.zeros_like(g))


def ggx_sample_visible(wo: torch.Tensor, alpha: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """A microfacet normal ``m`` from the visible-normal distribution of ``wo`` (Heitz 2018).

    ``wo``: ``(N, 3)`` with ``wo_z > 0``; ``alpha``: ``(N,)``; ``u``: ``(N, 2)``.
    Stretch ``wo`` to the unit-roughness configuration, sample the projected
    hemisphere there, and unstretch.
    """
    a = alpha[:, None]
    vh = vec3(a[:, 0] * wo[:, 0], a[:, 0] * wo[:, 1], wo[:, 2])
    vh = vh / norm(vh)[:, None]
    lensq = vh[:, 0] ** 2 + vh[:, 1] ** 2
    safe = lensq > 1e-20
    inv = torch.rsqrt(lensq.clamp_min(1e-20))
    t1 = torch.where(safe[:, None], vec3(-vh[:, 1] * inv, vh[:, 0] * inv, torch.zeros_like(inv)),
                     torch.tensor([1.0, 0.0, 0.0], dtype=wo.dtype, device=wo.device))
    t2 = torch.linalg.cross(vh, t1)
    r = torch.sqrt(u[:, 0])
    phi = 2.0 * math.pi * u[:, 1]
    p1 = r * torch.cos(phi)
    p2 = r * torch.sin(phi)
    s = 0.5 * (1.0 + vh[:, 2])
    p2 = (1.0 - s) * torch.sqrt(torch.clamp(1.0 - p1 * p1, min=0.0)) + s * p2
    p3 = torch.sqrt(torch.clamp(1.0 - p1 * p1 - p2 * p2, min=0.0))
    nh = p1[:, None] * t1 + p2[:, None] * t2 + p3[:, None] * vh
    m = vec3(a[:, 0] * nh[:, 0], a[:, 0] * nh[:, 1], torch.clamp(nh[:, 2], min=0.0))
    return m / norm(m).clamp_min(1e-30)[:, None]


def ggx_pdf_visible(wo: torch.Tensor, m: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
    """Density of :func:`ggx_sample_visible` over normals: ``G1(wo) D(m) max(0, wo.m) / wo_z``."""
    wom = dot(wo, m)
    val = ggx_g1(wo, m, alpha) * ggx_d(m, alpha) * torch.clamp(wom, min=0.0) / wo[:, 2].abs()
    return torch.where(wo[:, 2] > 0, val, torch.zeros_like(val))
