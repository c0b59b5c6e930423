"""Materials (BSDFs): each offers ``sample``, ``eval`` and ``pdf`` in the local frame.

Conventions (Mitsuba 3's, so scenes can be compared with it):

* ``wo`` points away from the surface towards the previous vertex, ``wi`` is the
  sampled direction (towards the next vertex), both unit, in the local shading
  frame where ``+z`` is the normal;
* ``sample(idx, wo, u, mode) -> BSDFSample`` with ``weight = f |cos wi| / pdf``,
  so that nobody divides by a pdf on the hot path; ``u`` is ``(N, 3)``: one
  number to choose a lobe, two for the direction;
* ``eval`` returns ``f |cos wi|`` and ``pdf`` the solid-angle density, both zero
  for delta lobes (a mirror or a smooth interface is only reached by sampling);
* diffuse, mirror and rough conductor are one-sided (black from behind); the
  smooth dielectric is two-sided, with the outside index 1;
* ``mode`` is ``"radiance"`` for paths from the camera and ``"importance"`` for
  paths from the lights: refraction scales radiance by ``eta_ti^2`` but not
  importance (Veach 1997, Sec. 5.2: the non-symmetric BSDF of refraction).

A material class holds the parameters of every material of its kind as
tensors, indexed by ``idx`` ``(N,)``. :class:`MaterialTable` maps a scene's
material ids to (kind, index) and runs only the kinds it is asked for.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from .microfacet import (
    fresnel_conductor,
    fresnel_dielectric,
    ggx_d,
    ggx_g1,
    ggx_pdf_visible,
    ggx_sample_visible,
    reflect,
    refract,
)
from .sampling import cosine_hemisphere_pdf, dot, norm, square_to_cosine_hemisphere, take

__all__ = ["BSDFSample", "Diffuse", "Mirror", "Dielectric", "RoughConductor",
           "MaterialTable", "KINDS"]


@dataclass
class BSDFSample:
    """A sampled direction. ``wi (N, 3)``, ``weight (N, 3)`` = f cos / pdf (0 if invalid),
    ``pdf (N,)`` (for delta lobes the lobe probability), ``delta (N,)`` bool,
    ``eta (N,)`` relative index crossed (1 for a reflection)."""

    wi: torch.Tensor
    weight: torch.Tensor
    pdf: torch.Tensor
    delta: torch.Tensor
    eta: torch.Tensor

    def fields(self):
        return (self.wi, self.weight, self.pdf, self.delta, self.eta)


def _valid(x: torch.Tensor, ok: torch.Tensor) -> torch.Tensor:
    return torch.where(ok[:, None] if x.dim() == 2 else ok, x, torch.zeros_like(x))


class Diffuse:
    """Lambertian reflector, ``f = R / pi``, cosine-weighted sampling (weight = R)."""

    kind = "diffuse"
    is_delta = False

    def __init__(self, reflectance: torch.Tensor):
        self.reflectance = reflectance                  # (K, 3)

    def sample(self, idx, wo, u, mode="radiance"):
        wi = square_to_cosine_hemisphere(u[:, 1:])
        # All values are finite here, so multiplying by the mask is a cheap where().
        ok = ((wo[:, 2] > 0) & (wi[:, 2] > 0)).to(wo.dtype)
        one = torch.ones_like(wo[:, 0])
        return BSDFSample(wi, take(self.reflectance, idx) * ok[:, None], cosine_hemisphere_pdf(wi) * ok,
                          torch.zeros_like(ok, dtype=torch.bool), one)

    def eval(self, idx, wo, wi, mode="radiance"):
        ok = ((wo[:, 2] > 0) & (wi[:, 2] > 0)).to(wo.dtype)
        return take(self.reflectance, idx) * (wi[:, 2] * ok / math.pi)[:, None]

    def pdf(self, idx, wo, wi):
        ok = ((wo[:, 2] > 0) & (wi[:, 2] > 0)).to(wo.dtype)
        return cosine_hemisphere_pdf(wi) * ok

    def eval_pdf(self, idx, wo, wi, mode="radiance"):
        # f cos = R cos / pi = R * pdf: one mask and one density for both.
        pdf = self.pdf(idx, wo, wi)
        return take(self.reflectance, idx) * pdf[:, None], pdf


class _Delta:
    """A delta BSDF (mirror, smooth dielectric): only ``sample`` can find its directions,
    so its value and density at any given pair of directions are zero."""

    is_delta = True

    def eval(self, idx, wo, wi, mode="radiance"):
        return torch.zeros_like(wo)

    def pdf(self, idx, wo, wi):
        return torch.zeros_like(wo[:, 0])

    def eval_pdf(self, idx, wo, wi, mode="radiance"):
        return self.eval(idx, wo, wi, mode), self.pdf(idx, wo, wi)


class Mirror(_Delta):
    """Perfect specular reflector with reflectance ``R`` (a delta BSDF)."""

    kind = "mirror"

    def __init__(self, reflectance: torch.Tensor):
        self.reflectance = reflectance                  # (K, 3)

    def sample(self, idx, wo, u, mode="radiance"):
        ok = wo[:, 2] > 0
        one = torch.ones_like(wo[:, 0])
        return BSDFSample(reflect(wo), _valid(take(self.reflectance, idx), ok), _valid(one, ok),
                          torch.ones_like(ok), one)


class Dielectric(_Delta):
    """Smooth interface of interior index ``ior`` (exterior 1): Fresnel-weighted choice
    between reflection and refraction; total internal reflection where Snell has no root."""

    kind = "dielectric"

    def __init__(self, ior: torch.Tensor):
        self.ior = ior                                  # (K,)

    def sample(self, idx, wo, u, mode="radiance"):
        f, cos_t, eta_it, eta_ti = fresnel_dielectric(wo[:, 2], take(self.ior, idx))
        choose_r = u[:, 0] < f
        wi = torch.where(choose_r[:, None], reflect(wo), refract(wo, cos_t, eta_ti))
        # Choosing each lobe with its Fresnel probability makes the weight 1,
        # except for the radiance scaling across the interface (eta_ti^2).
        scale = eta_ti * eta_ti if mode == "radiance" else torch.ones_like(eta_ti)
        w = torch.where(choose_r, torch.ones_like(f), scale)
        pdf = torch.where(choose_r, f, 1.0 - f)
        eta = torch.where(choose_r, torch.ones_like(f), eta_it)
        return BSDFSample(wi, w[:, None].expand(-1, 3).clone(), pdf, torch.ones_like(choose_r), eta)


class RoughConductor:
    """GGX microfacet conductor (Mitsuba's ``roughconductor``, visible-normal sampling).

    ``f = R F(wi.m) D(m) G1(wi) G1(wo) / (4 cos_o cos_i)``, ``m = (wi + wo)/|.|``.
    Parameters: ``alpha (K,)``, ``eta, k (K, 3)`` complex index, ``reflectance (K, 3)``.
    """

    kind = "roughconductor"
    is_delta = False

    def __init__(self, alpha, eta, k, reflectance):
        self.alpha, self.eta, self.k, self.reflectance = alpha, eta, k, reflectance

    def _f_cos(self, idx, wo, wi, m):
        a = take(self.alpha, idx)
        fr = fresnel_conductor(dot(wi, m), take(self.eta, idx), take(self.k, idx))
        fr = fr * take(self.reflectance, idx)
        val = ggx_d(m, a) * ggx_g1(wi, m, a) * ggx_g1(wo, m, a) / (4.0 * wo[:, 2].clamp_min(1e-30))
        return fr * val[:, None]

    def sample(self, idx, wo, u, mode="radiance"):
        a = take(self.alpha, idx)
        wo_up = torch.where((wo[:, 2] > 0)[:, None], wo,
                            torch.tensor([0.0, 0.0, 1.0], dtype=wo.dtype, device=wo.device))
        m = ggx_sample_visible(wo_up, a, u[:, 1:])
        wi = reflect(wo, m)
        ok = (wo[:, 2] > 0) & (wi[:, 2] > 0)
        # weight = f cos / pdf = F R G1(wi): D and G1(wo) cancel (Heitz 2018, Eq. 19).
        fr = fresnel_conductor(dot(wi, m), take(self.eta, idx), take(self.k, idx))
        fr = fr * take(self.reflectance, idx)
        weight = fr * ggx_g1(wi, m, a)[:, None]
        pdf = ggx_pdf_visible(wo_up, m, a) / (4.0 * dot(wo, m).abs().clamp_min(1e-30))
        one = torch.ones_like(a)
        return BSDFSample(wi, _valid(weight, ok), _valid(pdf, ok), torch.zeros_like(ok), one)

    def eval(self, idx, wo, wi, mode="radiance"):
        ok = (wo[:, 2] > 0) & (wi[:, 2] > 0)
        m = wo + wi
        m = m / norm(m).clamp_min(1e-30)[:, None]
        return _valid(self._f_cos(idx, wo, wi, m), ok)

    def pdf(self, idx, wo, wi):
        ok = (wo[:, 2] > 0) & (wi[:, 2] > 0)
        m = wo + wi
        m = m / norm(m).clamp_min(1e-30)[:, None]
        # Jacobian of the reflection map: dw_m / dw_i = 1 / (4 |wo.m|).
        val = ggx_pdf_visible(wo, m, take(self.alpha, idx)) / (4.0 * dot(wo, m).abs().clamp_min(1e-30))
        return _valid(val, ok)

    def eval_pdf(self, idx, wo, wi, mode="radiance"):
        return self.eval(idx, wo, wi, mode), self.pdf(idx, wo, wi)


# Kinds in a fixed order; the scene loader maps the names of scene files to these.
KINDS = (Diffuse, Mirror, Dielectric, RoughConductor)


def _scatter(n, parts, like):
    """Assemble per-kind results ``[(rows, tuple_of_tensors)]`` into ``n`` rows."""
    # Vectors come out in the layout of ``sampling.vec3`` ((N, 3) views of (3, N)
    # storage), written along the long axis, as the per-kind results were.
    outs = None
    for rows, vals in parts:
        if outs is None:
            outs = [torch.zeros(v.shape[1:] + (n,), dtype=v.dtype, device=v.device).movedim(-1, 0)
                    for v in vals]
        for o, v in zip(outs, vals):
            o.movedim(0, -1).index_copy_(o.dim() - 1, rows, v.movedim(0, -1))
    return outs


class MaterialTable:
    """A scene's materials: ``kind_of (M,)`` and ``index_of (M,)`` map a material id to
    one of ``kinds`` (instances of the classes in :data:`KINDS`) and its row there.

    ``active`` lists the kinds to run (by default those the scene uses); when
    it holds one kind, calls go straight to it with no masking.
    """

    def __init__(self, kinds: dict[str, object], kind_of: torch.Tensor, index_of: torch.Tensor,
                 names: list[str]):
        self.kinds, self.kind_of, self.index_of, self.names = kinds, kind_of, index_of, names
        self.order = [c.kind for c in KINDS]
        used = set(kind_of.tolist())
        self.used = [k for i, k in enumerate(self.order) if i in used]
        self.delta = torch.tensor([KINDS[int(k)].is_delta for k in kind_of.tolist()],
                                  dtype=torch.bool, device=kind_of.device)
        # Row of every material in the first used kind's table (0 for the other kinds'
        # materials): that kind samples every row, the others overwrite theirs (:meth:`sample`).
        if self.used:
            first = self.order.index(self.used[0])
            self._first_index = torch.where(kind_of == first, index_of, 0)

    def _run(self, method, mat, args, active, n_rows, exact=False):
        active = self.used if active is None else active
        if len(active) == 1 and (exact or active == self.used):
            fn = getattr(self.kinds[active[0]], method)
            return fn(take(self.index_of, mat), *args)
        parts, kind = [], take(self.kind_of, mat)
        for name in active:
            rows = (kind == self.order.index(name)).nonzero().squeeze(1)
            fn = getattr(self.kinds[name], method)
            sub = [take(a, rows) if isinstance(a, torch.Tensor) else a for a in args]
            res = fn(take(self.index_of, take(mat, rows)), *sub)
            parts.append((rows, res.fields() if isinstance(res, BSDFSample)
                          else res if isinstance(res, tuple) else (res,)))
        return parts

    def sample(self, mat, wo, u, mode="radiance", active=None) -> BSDFSample:
        """Sample every row's material. ``mat (N,)`` ids, ``wo (N, 3)``, ``u (N, 3)``."""
        if active is None and len(self.used) > 1:
            return self._sample_first_everywhere(mat, wo, u, mode)
        res = self._run("sample", mat, (wo, u, mode), active, wo.shape[0])
        if isinstance(res, BSDFSample):
            return res
        return BSDFSample(*_scatter(wo.shape[0], res, wo))

    def _sample_first_everywhere(self, mat, wo, u, mode):
        """Several kinds: the first (in :data:`KINDS` order; diffuse where there is one, the
        cheapest and usually the commonest) samples every row, and each other kind samples
        its own rows and writes them over. Cheaper than gathering and scattering every kind
        (one gather, selection and scatter fewer), and each row's result is the same: its
        kind's arithmetic on its own row (sampling is elementwise)."""
        out = list(self.kinds[self.used[0]].sample(take(self._first_index, mat), wo, u, mode).fields())
        kind = take(self.kind_of, mat)
        for name in self.used[1:]:
            rows = (kind == self.order.index(name)).nonzero().squeeze(1)
            if rows.numel() == 0:
                continue
            res = self.kinds[name].sample(take(self.index_of, take(mat, rows)), take(wo, rows),
                                          take(u, rows), mode).fields()
            # Written along the rays' axis (vectors are (N, 3) views of (3, N), ``sampling.vec3``);
            # out of place, so that autograd sees plain operations.
            out = [o.movedim(0, -1).index_copy(o.dim() - 1, rows, v.to(o.dtype).movedim(0, -1)).movedim(-1, 0)
                   for o, v in zip(out, res)]
        return BSDFSample(*out)

    def eval(self, mat, wo, wi, mode="radiance", active=None) -> torch.Tensor:
        """``f |cos wi|`` per row, ``(N, 3)``."""
        res = self._run("eval", mat, (wo, wi, mode), active, wo.shape[0])
        return res if isinstance(res, torch.Tensor) else _scatter(wo.shape[0], res, wo)[0]

    def pdf(self, mat, wo, wi, active=None) -> torch.Tensor:
        """Solid-angle density of sampling ``wi`` given ``wo``, ``(N,)``."""
        res = self._run("pdf", mat, (wo, wi), active, wo.shape[0])
        return res if isinstance(res, torch.Tensor) else _scatter(wo.shape[0], res, wo)[0]

    def eval_pdf(self, mat, wo, wi, mode="radiance", active=None, exact=False):
        """``eval`` and ``pdf`` together (they share masks and densities): ``(N, 3), (N,)``.
        ``exact``: every row's kind is in ``active`` (with one kind: no dispatch at all)."""
        res = self._run("eval_pdf", mat, (wo, wi, mode), active, wo.shape[0], exact)
        return res if isinstance(res, tuple) else tuple(_scatter(wo.shape[0], res, wo))
