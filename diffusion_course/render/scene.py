"""The compiled scene: packed geometry, materials, lights and camera, and its features.

A :class:`Scene` is what integrators take. It is built by the loader
(``loader.py``) from a scene file, or directly from objects. On construction
it inspects itself once and records its :class:`Features` (which material
kinds, emitter kinds, shape kinds and normal perturbations occur), so that
integrators run only the code paths the scene needs (the course's "only what
the scene needs"); ``Features.everything()`` forces them all on, for
comparison. Not about parsing files.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import torch

from .sampling import dot, norm, vec3

__all__ = ["Features", "Scene", "NormalWaves"]


@dataclass(frozen=True)
class Features:
    """What a scene contains, i.e. what code an integrator must run."""

    materials: tuple[str, ...] = ()        # kinds, e.g. ("diffuse", "dielectric")
    emitters: tuple[str, ...] = ()         # subset of ("area", "point", "sun")
    spheres: bool = False
    normal_waves: bool = False
    forced: bool = field(default=False, compare=False)

    @property
    def nee(self) -> bool:
        """Whether there is anything to sample for next-event estimation."""
        return bool(self.emitters)

    @property
    def non_delta(self) -> bool:
        return any(k in self.materials for k in ("diffuse", "roughconductor"))

    @staticmethod
    def everything() -> "Features":
        """Every feature on: the generic code path, for measuring what pruning saves."""
        return Features(("diffuse", "mirror", "dielectric", "roughconductor"),
                        ("area", "point", "sun"), True, True, True)

    def describe(self) -> str:
        return ", ".join(f"{f.name}={getattr(self, f.name)}" for f in fields(self))


class NormalWaves:
    """Shading-normal perturbation by a sum of plane waves (a wavy water surface).

    The height field ``h(p) = sum_j a_j sin(k_j . p + phi_j)`` (``k_j`` a world
    wave vector of length ``2 pi / wavelength`` tangent to the surface) tilts
    the normal to ``normalize(n - grad_t h)``, ``grad_t`` its tangential part;
    the surface itself stays flat. Per material: ``amplitude (M, J)``,
    ``wavevector (M, J, 3)``, ``phase (M, J)`` (zero amplitude = no waves).
    """

    def __init__(self, amplitude, wavevector, phase):
        self.amplitude, self.wavevector, self.phase = amplitude, wavevector, phase

    def shading_normal(self, mat: torch.Tensor, p: torch.Tensor, ng: torch.Tensor) -> torch.Tensor:
        """Perturbed unit normals ``(N, 3)`` for materials ``mat (N,)`` at ``p, ng (N, 3)``."""
        # (J, N) blocks, rays along the long axis (the layout of ``sampling.vec3``);
        # the sums run in the order of the (N, J, 3) reductions they replace, so
        # the normals are the same bit for bit.
        a, ph = (x.T.index_select(1, mat) for x in (self.amplitude, self.phase))   # (J, N)
        k = [self.wavevector[:, :, c].T.index_select(1, mat) for c in range(3)]    # (J, N) each
        arg = k[0] * p[:, 0] + k[1] * p[:, 1] + k[2] * p[:, 2] + ph
        amp = a * torch.cos(arg)
        grad = vec3(*((amp * kc).sum(0) for kc in k))                              # (N, 3)
        grad_t = grad - dot(grad, ng)[:, None] * ng
        ns = ng - grad_t
        return ns / norm(ns)[:, None]


class Scene:
    """Everything integrators need, as tensors on one device.

    Attributes: ``geometry`` (:class:`~.geometry.Geometry`), ``materials``
    (:class:`~.materials.MaterialTable`), ``prim_material (P,)`` material id per
    primitive, ``lights`` (:class:`~.lights.Lights`), ``camera``
    (:class:`~.camera.PinholeCamera`), ``waves`` (:class:`NormalWaves` or None),
    ``features`` (:class:`Features`), ``max_depth``, ``rr_depth``, ``name``, ``options``
    (``{integrator: settings object}`` from the scene file's ``render.options``; empty: the
    integrators' defaults).
    """

    def __init__(self, geometry, materials, prim_material, lights, camera, waves=None,
                 max_depth=8, rr_depth=5, name="scene"):
        self.geometry, self.materials, self.prim_material = geometry, materials, prim_material
        self.lights, self.camera, self.waves = lights, camera, waves
        self.max_depth, self.rr_depth, self.name = max_depth, rr_depth, name
        self.options = {}
        if waves is None:     # flat everywhere: only a forced run ever evaluates it
            m = prim_material.max().item() + 1 if prim_material.numel() else 1
            z = torch.zeros(m, 1, dtype=geometry.origin.dtype, device=geometry.origin.device)
            waves = NormalWaves(z, torch.zeros(m, 1, 3, dtype=z.dtype, device=z.device), z)
        self.waves = waves
        emitters = tuple(k for k, n in (("area", lights.n_area), ("point", lights.n_point),
                                        ("sun", lights.n_sun)) if n)
        has_waves = bool((waves.amplitude[prim_material.unique()] != 0).any())
        self.features = Features(tuple(materials.used), emitters, geometry.num_spheres > 0, has_waves)

    def pixels_see_only_delta(self) -> bool:
        """Whether no pixel centre sees a non-delta surface or an emitter directly.

        Then light tracing can reach no pixel (a pinhole is reached from a light
        path only through a connection at a non-delta vertex, or from an emitter
        seen directly): its image is black, however many paths it traces. One
        camera ray per pixel, traced once and remembered.
        """
        if getattr(self, "_only_delta", None) is None:
            cam = self.camera
            i = torch.arange(cam.num_pixels, device=self.device)
            film = torch.stack([((i % cam.width).to(self.dtype) + 0.5) / cam.width,
                                ((i // cam.width).to(self.dtype) + 0.5) / cam.height], -1)
            o, d = cam.generate_ray(film)
            _, prim = self.geometry.intersect(o, d, self.features.spheres)
            hit = prim[prim >= 0]
            seen = (~self.materials.delta[self.prim_material[hit]]) | self.lights.emits[hit]
            self._only_delta = not bool(seen.any())
        return self._only_delta

    @property
    def device(self):
        return self.geometry.origin.device

    @property
    def dtype(self):
        return self.geometry.origin.dtype
