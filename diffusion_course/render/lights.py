"""Emitters: diffuse area lights on any shape, point lights and a distant sun.

One emitter is chosen with probability proportional to its power (a CDF over
the emitters, searched once per row), then sampled on its own terms:

* an **area light** emits radiance ``L`` from the front side of its
  primitives (power ``pi L A``); next-event estimation draws a point uniformly
  by area over the emitter (primitive chosen by area) -- except on a sphere
  seen from outside, where it draws a direction uniformly in the cone the
  sphere subtends (solid-angle sampling: only the visible cap, and no
  ``d^2 / cos`` factor to blow up near the silhouette);
* a **point light** of intensity ``I`` (W/sr) is a delta in position (power ``4 pi I``);
* the **sun** has radiance ``L = E / (pi sin^2 alpha)`` inside a cone of
  half-angle ``alpha`` around its direction, which makes its irradiance on a
  plane facing it ``E`` (power ``E pi R^2`` through the scene's bounding disk);
  a direction is drawn uniformly in the cone.

Power is measured by the channel mean. Choosing by power puts the samples
where the light is: with one bright and one dim light the variance drops
(tested), and a scene with one emitter is unchanged (probability one).

``sample_li`` serves next-event estimation (densities in solid angle at the
receiving point); ``pdf_li_area`` gives the same density for a direction found
by BSDF sampling, for multiple importance sampling; ``pdf_nee_area`` its area
measure form (for path-space densities). ``sample_emission`` starts
light-tracing paths (points by area: ``prim_pdf_area``). Shapes: points
``(N, 3)``, ``u`` ``(N, k)``. Code for a kind of emitter or shape a scene lacks
never runs: no sphere point is drawn when no emitter is a sphere.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from .sampling import (
    coordinate_frame,
    dot,
    square_to_cosine_hemisphere,
    square_to_uniform_sphere,
    take,
    to_world,
    vec3,
)

__all__ = ["Lights", "LightSample"]

AREA, POINT, SUN = 0, 1, 2


@dataclass
class LightSample:
    """``wi (N, 3)`` unit direction towards the light, ``dist (N,)`` (``inf`` for the sun),
    ``point, normal (N, 3)`` the light point and its normal (zero normal off area lights),
    ``weight (N, 3)`` = incident radiance / pdf (0 if the light faces away), ``pdf (N,)``
    solid-angle density (0 for a point light), ``delta (N,)`` bool."""

    wi: torch.Tensor
    dist: torch.Tensor
    point: torch.Tensor
    normal: torch.Tensor
    weight: torch.Tensor
    pdf: torch.Tensor
    delta: torch.Tensor

    def fields(self):
        return (self.wi, self.dist, self.point, self.normal, self.weight, self.pdf, self.delta)


class Lights:
    """All emitters of a scene.

    Args:
        geometry: the scene's :class:`~.geometry.Geometry`.
        area_prims: list (one entry per area light) of primitive-id tensors.
        area_radiance: ``(n_area, 3)``.
        point_position, point_intensity: ``(n_point, 3)``.
        sun_direction (direction light travels, unit), sun_radiance: ``(n_sun, 3)``;
        sun_cos_max: ``(n_sun,)``; bounds: (center (3,), radius) of the scene;
        sun_sin2: ``(n_sun,)`` the squared sine of each sun's half-angle, for small
        suns whose ``1 - cos`` float32 cannot hold (default: from ``sun_cos_max``);
        area_two_sided: ``n_area`` bools, area lights that emit from both sides (default none).

    Attributes beyond the arguments: ``select_pdf (count,)`` the probability of
    choosing each emitter (area lights, then points, then suns), ``power (count,)``.
    """

    def __init__(self, geometry, area_prims, area_radiance, point_position, point_intensity,
                 sun_direction, sun_radiance, sun_cos_max, bounds, sun_sin2=None,
                 area_two_sided=None):
        self.geometry = geometry
        dev, dt = geometry.origin.device, geometry.origin.dtype
        self.n_area, self.n_point, self.n_sun = len(area_prims), len(point_position), len(sun_direction)
        self.count = self.n_area + self.n_point + self.n_sun
        self.kind = torch.tensor([AREA] * self.n_area + [POINT] * self.n_point + [SUN] * self.n_sun,
                                 dtype=torch.long, device=dev)
        self.local = torch.cat([torch.arange(n, device=dev) for n in
                                (self.n_area, self.n_point, self.n_sun)]).long()
        self.bounds = bounds
        ptot = geometry.num_primitives
        self.emitter_area = torch.stack([geometry.areas[ids].sum() for ids in area_prims]) \
            if area_prims else torch.zeros(0, dtype=dt, device=dev)
        two = torch.tensor([bool(x) for x in (area_two_sided or [False] * self.n_area)],
                           dtype=torch.bool, device=dev).reshape(-1)
        self.two_sided = bool(two.any())                   # any emits from both sides
        # -- power, by which emitters are chosen (set_selection) --------------------
        mean = lambda x: x.mean(-1) if x.numel() else x.new_zeros(0)      # noqa: E731
        self.power = torch.cat([
            math.pi * mean(area_radiance) * self.emitter_area * (1.0 + two.to(dt)),
            4.0 * math.pi * mean(point_intensity),
            mean(sun_radiance) * math.pi * self._sun_cone(sun_cos_max, sun_sin2)[0]
            * math.pi * bounds[1] ** 2])
        # -- area lights ----------------------------------------------------------
        self.prim_radiance = torch.zeros(ptot, 3, dtype=dt, device=dev)
        self.prim_two_sided = torch.zeros(ptot, dtype=torch.bool, device=dev)
        self.area_radiance = area_radiance
        self._area_prim_lists = list(area_prims)
        cdf, prims = [], []
        for e, ids in enumerate(area_prims):
            areas = geometry.areas[ids]
            self.prim_radiance[ids] = area_radiance[e]
            self.prim_two_sided[ids] = two[e]
            # Global CDF: emitter e's primitives cover (e, e + 1], so one
            # searchsorted on e + u finds the primitive of the chosen emitter.
            cdf.append(e + torch.cumsum(areas, 0) / self.emitter_area[e])
            prims.append(ids)
        self.emits = (self.prim_radiance > 0).any(-1)          # (P_total,) bool
        self.area_cdf = torch.cat(cdf) if cdf else torch.zeros(0, dtype=dt, device=dev)
        self.area_prims = torch.cat(prims) if prims else torch.zeros(0, dtype=torch.long, device=dev)
        if self.n_area:
            self.area_cdf[torch.cumsum(torch.tensor([len(i) for i in area_prims]), 0) - 1] = \
                torch.arange(1, self.n_area + 1, dtype=dt, device=dev)   # exact ends
        # Which shape kinds the area lights use: only those are ever sampled.
        self.area_spheres = bool((self.area_prims >= geometry.num_planar).any())
        self.area_planar = bool((self.area_prims < geometry.num_planar).any())
        self.point_position, self.point_intensity = point_position, point_intensity
        self.sun_direction, self.sun_radiance, self.sun_cos_max = sun_direction, sun_radiance, sun_cos_max
        self.sun_sin2, self.sun_h = self._sun_cone(sun_cos_max, sun_sin2)
        self.set_selection(self.power)

    def set_selection(self, weights: torch.Tensor) -> None:
        """Choose emitters with probability proportional to ``weights (count,)`` (the
        default is their power; ``torch.ones(count)`` is Mitsuba's uniform choice)."""
        dev, dt = self.geometry.origin.device, self.geometry.origin.dtype
        if weights.shape != (self.count,) or not bool((weights >= 0).all()):
            raise ValueError(f"weights: expected {self.count} non-negative numbers, got {weights!r}")
        if self.count and not bool(weights.sum() > 0):
            weights = torch.ones_like(weights)              # all black: any choice is right
        self.select_pdf = (weights / weights.sum()).to(dt) if self.count else weights.to(dt)
        self.select_cdf = torch.cumsum(self.select_pdf, 0)
        if self.count:
            self.select_cdf[-1] = 1.0                          # exact end
        self.area_select = self.select_pdf[:self.n_area]
        self.point_select = self.select_pdf[self.n_area:self.n_area + self.n_point]
        self.sun_select = self.select_pdf[self.n_area + self.n_point:]
        # Inverse selection probabilities, multiplied in (exactly 1 for a lone emitter).
        self.point_inv_select = 1.0 / self.point_select
        self.sun_inv_select = 1.0 / self.sun_select
        self.area_over_select = self.emitter_area / self.area_select   # area / P(emitter)
        ptot = self.geometry.num_primitives
        self.prim_pdf_area = torch.zeros(ptot, dtype=dt, device=dev)  # P(emitter) / its area
        self.prim_select = torch.zeros(ptot, dtype=dt, device=dev)    # P(its emitter)
        for e, ids in enumerate(self._area_prim_lists):
            self.prim_pdf_area[ids] = self.area_select[e] / self.emitter_area[e]
            self.prim_select[ids] = self.area_select[e]

    @staticmethod
    def _sun_cone(cos_max, sin2):
        """``sin^2`` and ``1 - cos`` (as ``sin^2 / (1 + cos)``, accurate for tiny cones)."""
        if sin2 is None:
            sin2 = (1.0 - cos_max * cos_max).clamp_min(0.0)
        return sin2, sin2 / (1.0 + cos_max)

    # -- choosing an emitter -------------------------------------------------
    def _choose(self, u0):
        """Emitter index ``(N,)`` chosen by power from ``u0`` uniform, and ``u0`` re-used
        (rescaled to ``[0, 1)`` within the chosen emitter's interval of the CDF)."""
        if self.count == 1:
            return torch.zeros_like(u0, dtype=torch.long), u0.clamp(0.0, 1.0 - 1e-7)
        e = torch.searchsorted(self.select_cdf, u0.contiguous(), right=True).clamp(max=self.count - 1)
        lo = take(self.select_cdf, e) - take(self.select_pdf, e)
        return e, ((u0 - lo) / take(self.select_pdf, e).clamp_min(1e-30)).clamp(0.0, 1.0 - 1e-7)

    def _area_point(self, e_local, u_prim, u_pos, spheres):
        prim = take(self.area_prims, torch.searchsorted(self.area_cdf, e_local + u_prim).clamp(
            max=len(self.area_prims) - 1))
        y, ny = self.geometry.sample_point(prim, u_pos, spheres and self.area_spheres,
                                           planar=self.area_planar)
        return prim, y, ny

    def _sphere_cone(self, p, prim):
        """The cone a sphere light subtends from ``p``: unit axis ``(N, 3)`` towards the
        center, distance to the center, ``sin^2`` of the half-angle, ``1 - cos`` of it
        (computed as ``sin^2 / (1 + cos)``: accurate for small, far spheres) and whether
        ``p`` is outside (elsewhere: area sampling)."""
        g = self.geometry
        si = (prim - g.num_planar).clamp(0, max(g.num_spheres - 1, 0))
        c, r = take(g.center, si), take(g.radius, si)
        v = c - p
        dc = torch.sqrt(dot(v, v))
        outside = dc > r * (1.0 + 1e-4)
        sin2 = (r / dc.clamp_min(1e-30)) ** 2
        cos_max = torch.sqrt((1.0 - sin2).clamp_min(0.0))
        return v / dc.clamp_min(1e-30)[:, None], dc, sin2, sin2 / (1.0 + cos_max), outside, c, r, si

    # -- next-event estimation --------------------------------------------------
    def _li_area(self, p, loc, u0, u, spheres) -> LightSample:
        """NEE towards a point drawn on area light ``loc`` (every row an area light)."""
        li = loc.clamp(max=max(self.n_area - 1, 0))
        prim, y, ny = self._area_point(loc.to(p.dtype), u0, u, spheres)
        cone = None
        if spheres and self.area_spheres:
            # Spheres seen from outside: a direction uniform in the subtended cone.
            axis, _, sin2, h, outside, c, r, si = self._sphere_cone(p, prim)
            cone = (prim >= self.geometry.num_planar) & outside
            sa = u[:, 0] * h                            # 1 - cos(theta), uniform in solid angle
            sin2_t = sa * (2.0 - sa)
            cos_t = 1.0 - sa
            # The near hit's angle alpha at the center, from the triangle (p, c, y):
            # sin(angle at y) = sin(theta) / sin(theta_max), that angle obtuse.
            cos_a = sin2_t / sin2.sqrt().clamp_min(1e-30) \
                + cos_t * torch.sqrt((1.0 - sin2_t / sin2.clamp_min(1e-30)).clamp_min(0.0))
            sin_a = torch.sqrt((1.0 - cos_a * cos_a).clamp_min(0.0))
            fs, ft = coordinate_frame(axis)
            phi = 2.0 * math.pi * u[:, 1]
            n_out = to_world(vec3(sin_a * torch.cos(phi), sin_a * torch.sin(phi), -cos_a), fs, ft, axis)
            y = torch.where(cone[:, None], c + r[:, None] * n_out, y)
            flip = take(self.geometry.sphere_flip, si)[:, None]
            ny = torch.where(cone[:, None], torch.where(flip, -n_out, n_out), ny)
        v = y - p
        d2 = dot(v, v)
        d = torch.sqrt(d2.clamp_min(1e-30))
        w = v / d.clamp_min(1e-30)[:, None]
        cos_l = -dot(ny, w)
        facing = cos_l > 0
        if self.two_sided:
            facing = facing | (take(self.prim_two_sided, prim) & (cos_l < 0))
            cos_l = cos_l.abs()
        # Area density P(emitter) / area turned into solid angle: * d^2 / cos (clamped: finite).
        # Rows facing away divide by 1, not 1e-30: a finite gradient for autograd (0 weight anyway).
        pdf_w = d2 / (take(self.area_over_select, li) * torch.where(facing, cos_l, 1.0).clamp_min(1e-30))
        if cone is not None:
            pdf_w = torch.where(cone, take(self.area_select, li) / (2.0 * math.pi * h.clamp_min(1e-30)),
                                pdf_w)
        weight = take(self.area_radiance, li) * (facing / pdf_w)[:, None]
        pdf = pdf_w * facing
        return LightSample(w, d, y, ny, weight, pdf, torch.zeros_like(facing))

    def _li_point(self, p, loc) -> LightSample:
        li = loc.clamp(max=max(self.n_point - 1, 0))
        y = take(self.point_position, li)
        v = y - p
        d2 = dot(v, v)
        d = torch.sqrt(d2.clamp_min(1e-30))
        weight = take(self.point_intensity, li) * (take(self.point_inv_select, li) / d2)[:, None]
        return LightSample(v / d[:, None], d, y, torch.zeros_like(p), weight,
                           torch.zeros_like(d), torch.ones_like(d, dtype=torch.bool))

    def _li_sun(self, p, loc, u) -> LightSample:
        si = loc.clamp(max=max(self.n_sun - 1, 0))
        w, pdf_w = self._sun_direction(si, u)
        pdf = torch.as_tensor(pdf_w, dtype=p.dtype, device=p.device).expand(p.shape[0])
        return LightSample(w, torch.full_like(p[:, 0], torch.inf), p, torch.zeros_like(p),
                           take(self.sun_radiance, si) / pdf[:, None], pdf,
                           torch.zeros_like(pdf, dtype=torch.bool))

    def sample_li(self, p: torch.Tensor, u: torch.Tensor, kinds, spheres=True) -> LightSample:
        """A direction from ``p (N, 3)`` to a light with ``u (N, 3)``; ``kinds``: emitter kinds
        present (``"area"``, ``"point"``, ``"sun"``)."""
        e, u0 = self._choose(u[:, 0])
        loc = take(self.local, e)
        parts = []                        # (kind, its sample for every row) per kind present
        if "area" in kinds and self.n_area:
            parts.append((AREA, self.n_area, self._li_area(p, loc, u0, u[:, 1:], spheres)))
        if "point" in kinds and self.n_point:
            parts.append((POINT, self.n_point, self._li_point(p, loc)))
        if "sun" in kinds and self.n_sun:
            parts.append((SUN, self.n_sun, self._li_sun(p, loc, u[:, 1:])))
        if len(parts) == 1 and parts[0][1] == self.count:
            return parts[0][2]            # one kind of emitter: no selection to merge
        # Several kinds: each row takes the sample of the kind it chose.
        kind = take(self.kind, e)
        out = LightSample(torch.zeros_like(p), torch.full_like(p[:, 0], torch.inf), p,
                          torch.zeros_like(p), torch.zeros_like(p), torch.zeros_like(p[:, 0]),
                          torch.zeros_like(p[:, 0], dtype=torch.bool))
        for k, _, ls in parts:
            m = kind == k
            out = LightSample(*(torch.where(m[:, None] if new.dim() == 2 else m, new, old)
                                for new, old in zip(ls.fields(), out.fields())))
        return out

    def _sun_direction(self, si, u):
        """Direction towards the sun, uniform in its cone, and its density (with selection)."""
        to_sun = -take(self.sun_direction, si)
        s, t = coordinate_frame(to_sun)
        h = take(self.sun_h, si)                      # 1 - cos of the half-angle
        sa = u[:, 0] * h                              # 1 - cos(theta), uniform in solid angle
        r = torch.sqrt(sa * (2.0 - sa))               # sin(theta), accurate near the axis
        phi = 2.0 * math.pi * u[:, 1]
        local = vec3(r * torch.cos(phi), r * torch.sin(phi), 1.0 - sa)
        pdf = 1.0 / (take(self.sun_inv_select, si) * (2.0 * math.pi) * h)   # (N,)
        return to_world(local, s, t, to_sun), pdf

    # -- densities and emission for directions found by BSDF sampling -----------
    def pdf_li_area(self, p_prev, y, ny, prim) -> torch.Tensor:
        """Solid-angle density ``(N,)`` with which :meth:`sample_li` from ``p_prev`` picks
        ``y`` on ``prim`` (all ``(N, 3)`` / ``(N,)``)."""
        v = y - p_prev
        d2 = dot(v, v)
        cos_l = (-dot(ny, v) / torch.sqrt(d2.clamp_min(1e-30))).abs()
        pdf = take(self.prim_pdf_area, prim) * d2 / cos_l.clamp_min(1e-30)
        if self.area_spheres:
            _, _, _, h, outside, *_ = self._sphere_cone(p_prev, prim)
            cone = (prim >= self.geometry.num_planar) & outside
            pdf = torch.where(cone, take(self.prim_select, prim) / (2.0 * math.pi * h.clamp_min(1e-30)), pdf)
        return pdf

    def pdf_nee_area(self, p_prev, y, ny, prim) -> torch.Tensor:
        """Area density ``(N,)`` with which :meth:`sample_li` from ``p_prev`` picks ``y`` on
        ``prim``: :meth:`pdf_li_area` times ``|cos_y| / d^2`` (for path-space densities)."""
        if not self.area_spheres:
            return take(self.prim_pdf_area, prim)
        v = y - p_prev
        d2 = dot(v, v)
        cos_l = (-dot(ny, v) / torch.sqrt(d2.clamp_min(1e-30))).abs()
        return self.pdf_li_area(p_prev, y, ny, prim) * cos_l / d2.clamp_min(1e-30)

    def emitted(self, prim, ny, wo) -> torch.Tensor:
        """Radiance ``(N, 3)`` leaving ``prim`` towards ``wo`` (front side only, unless
        the light is two-sided)."""
        cos = dot(ny, wo)
        if self.two_sided:
            return take(self.prim_radiance, prim) * ((cos > 0) | (
                take(self.prim_two_sided, prim) & (cos < 0)))[:, None]
        return take(self.prim_radiance, prim) * (cos > 0)[:, None]

    def sun_escaped(self, d: torch.Tensor):
        """Sun radiance ``(N, 3)`` seen along escaping directions ``d``, and the NEE density ``(N,)``."""
        le = torch.zeros_like(d)
        pdf = torch.zeros_like(d[:, 0])
        for i in range(self.n_sun):   # a scene has one or two suns: a loop over lights, not rays
            to_sun = -self.sun_direction[i]
            # Inside the cone by the sine (|d x s|^2 <= sin^2): a cosine near 1 has no digits left.
            cr = torch.linalg.cross(d, to_sun.expand_as(d), dim=-1)
            inside = (dot(d, to_sun) > 0) & (dot(cr, cr) <= self.sun_sin2[i])
            le = le + torch.where(inside[:, None], self.sun_radiance[i], torch.zeros_like(le))
            inv = float(self.sun_inv_select[i])
            pdf = pdf + inside.to(d.dtype) / (inv * 2.0 * math.pi * float(self.sun_h[i]))
        return le, pdf

    # -- light tracing -------------------------------------------------------
    def sample_emission(self, u: torch.Tensor, kinds, spheres=True):
        """Start of light paths from ``u (N, 5)``.

        Returns ``y (N, 3)``, ``ny (N, 3)`` (zero for points and the sun), ``w (N, 3)``
        the direction, ``beta0 (N, 3)`` the weight of the vertex on the light
        (``L / p_A`` for area lights: radiance over position density), ``beta1 (N, 3)``
        the weight after choosing the direction (flux per sample), and ``is_area (N,)``.
        A two-sided light picks its side with probability 1/2 (from ``u[:, 3]``, reused):
        ``ny`` is that side's normal, and both weights double.
        """
        n = u.shape[0]
        e, u0 = self._choose(u[:, 0])
        kind, loc = self.kind[e], self.local[e]
        y = torch.zeros(n, 3, dtype=u.dtype, device=u.device)
        ny, w, beta0, beta1 = torch.zeros_like(y), torch.zeros_like(y), torch.zeros_like(y), torch.zeros_like(y)
        if "area" in kinds and self.n_area:
            li = loc.clamp(max=max(self.n_area - 1, 0))
            prim, ya, na = self._area_point(li.to(u.dtype), u0, u[:, 1:3], spheres)
            ud = u[:, 3:5]
            b0 = self.area_radiance[li] * self.area_over_select[li][:, None]
            if self.two_sided:
                two = take(self.prim_two_sided, prim)
                back = two & (ud[:, 0] < 0.5)
                x = torch.where(ud[:, 0] < 0.5, 2.0 * ud[:, 0], 2.0 * ud[:, 0] - 1.0)
                ud = torch.stack([torch.where(two, x.clamp(max=1.0 - 1e-7), ud[:, 0]), ud[:, 1]], -1)
                na = torch.where(back[:, None], -na, na)
                b0 = b0 * (1.0 + two.to(u.dtype))[:, None]       # the side's probability 1/2
            s, t = coordinate_frame(na)
            wa = to_world(square_to_cosine_hemisphere(ud), s, t, na)
            m = (kind == AREA)[:, None]
            y, ny, w = torch.where(m, ya, y), torch.where(m, na, ny), torch.where(m, wa, w)
            beta0 = torch.where(m, b0, beta0)
            beta1 = torch.where(m, b0 * math.pi, beta1)     # L cos / (p_A cos/pi)
        if "point" in kinds and self.n_point:
            li = loc.clamp(max=max(self.n_point - 1, 0))
            m = (kind == POINT)[:, None]
            y = torch.where(m, self.point_position[li], y)
            w = torch.where(m, square_to_uniform_sphere(u[:, 3:5]), w)
            beta1 = torch.where(m, self.point_intensity[li] * (4.0 * math.pi * self.point_inv_select[li])[:, None], beta1)
        if "sun" in kinds and self.n_sun:
            si = loc.clamp(max=max(self.n_sun - 1, 0))
            to_sun, pdf_w = self._sun_direction(si, u[:, 3:5])
            center, radius = self.bounds
            s, t = coordinate_frame(to_sun)
            # A disk of the scene's bounding radius, facing the sun, outside the scene.
            r = radius * torch.sqrt(u[:, 1])
            phi = 2.0 * math.pi * u[:, 2]
            disk = vec3(r * torch.cos(phi), r * torch.sin(phi), torch.full_like(r, radius))
            m = (kind == SUN)[:, None]
            y = torch.where(m, to_world(disk, s, t, to_sun) + center, y)
            w = torch.where(m, -to_sun, w)
            beta1 = torch.where(m, self.sun_radiance[si] * (math.pi * radius ** 2 / pdf_w)[:, None], beta1)
        return y, ny, w, beta0, beta1, kind == AREA
