"""Integrators as uniform functions of primary samples, the film, and the relative MSE.

Every integrator here is ``fn(scene, u) -> (film (S, 2), value (S, 3), path (S,))``
with ``u (N, D)`` uniform in ``[0, 1)^D`` and ``D = dimension(scene)``: the
image is ``num_pixels / N`` times the sum of the values splatted into each
pixel (box filter). Path tracing makes one splat per path; light tracing up to
``max_depth`` per path, bidirectional path tracing one per technique that
carries light (its ``t = 1`` techniques land where the light path meets the film).
This is the contract the Markov-chain integrators (``pssmlt``, ``mala_pss``,
``hmc_pss``, ``mmlt``) build on: they choose ``u`` differently, by chains of the
core's kernels (``pssmlt.py``), and keep the rest. Path-space MLT (``mlt``) walks
paths, not primary samples, and runs its own loop (``mlt.py``). An integrator's
settings are a class of ``options.py``'s family, named in the registry.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import partial
from typing import Callable

import torch

from diffusion_course.errors import did_you_mean

from .bdpt import BDPTOptions, bdpt_dimension, bdpt_options, bdpt_trace
from .lighttracer import light_dimension, light_trace
from .mlt import MLTOptions, mlt_render
from .mmlt import MMLTOptions, MMLTTarget, mmlt_dimension, mmlt_trace
from .pathtracer import path_dimension, path_trace
from .pss_kernels import MCMCOptions, hmc_schedule, mala_schedule, pssmlt_schedule

__all__ = ["Integrator", "INTEGRATORS", "get_integrator", "bdpt_integrator", "splat",
           "relative_mse", "stratified_film"]


@dataclass(frozen=True)
class Integrator:
    """A named estimator: ``trace(scene, u, features)`` and ``dimension(scene)``; ``camera``
    says whether its paths start at the camera (film point ``u[:, :2]``, stratified per pixel).
    ``markov``, for the Markov-chain integrators, maps ``pss_kernels.MCMCOptions`` to the
    schedule of core kernels that chooses ``u`` (``pssmlt.py`` runs it; they splat where
    their chains land instead of filling passes of independent ``u``); their ``trace`` is
    the integrand the chains sample, ``path_mis``'s. ``options``: the class of its settings
    (``options.py``; ``None``: it takes none); ``bind(options)``: the integrator that uses
    them (``None``: ``markov`` or ``loop`` take them); ``loop``: an integrator with a render
    loop of its own (path-space MLT), called as ``loop(scene, spp=, seconds=, seed=,
    options=, reference=, interval=, progress=)``. ``streams``: ``trace`` also takes a
    :class:`~.samples.SampleStream` (blocks of ``u`` drawn as the paths read them)."""

    name: str
    trace: Callable
    dimension: Callable
    camera: bool
    markov: Callable | None = None
    target: Callable | None = None   # (scene, features) -> the chains' target; None: PSSTarget
    options: type | None = None
    bind: Callable | None = None
    loop: Callable | None = None
    streams: bool = False


def _pt(nee):
    def trace(scene, u, features=None):
        film, value = path_trace(scene, u, nee=nee, features=features)
        return film, value, torch.arange(u.shape[0], device=film.device)
    return trace


def bdpt_integrator(heuristic: str = "power") -> Integrator:
    """Bidirectional path tracing (``bdpt.py``) with the ``"power"`` or ``"balance"`` heuristic
    (used as it is: the scene's ``render.options.bdpt`` does not apply to it)."""
    opts = bdpt_options(heuristic)

    def trace(scene, u, features=None):
        return bdpt_trace(scene, u, features=features, **opts)
    return Integrator("bdpt", trace, lambda s: bdpt_dimension(s.max_depth), True, options=BDPTOptions)


def _mmlt_integrator(heuristic: str = "power") -> Integrator:
    def trace(scene, u, features=None):
        return mmlt_trace(scene, u, features, heuristic)
    return Integrator("mmlt", trace, lambda s: mmlt_dimension(s.max_depth), True, pssmlt_schedule,
                      partial(MMLTTarget, heuristic=heuristic), MMLTOptions,
                      lambda o: _mmlt_integrator(o.heuristic))


INTEGRATORS = {
    "path": Integrator("path", _pt(False), lambda s: path_dimension(s.max_depth, False), True,
                       streams=True),
    "path_mis": Integrator("path_mis", _pt(True), lambda s: path_dimension(s.max_depth, True), True,
                           streams=True),
    "light": Integrator("light", lambda s, u, features=None: light_trace(s, u, features=features),
                        lambda s: light_dimension(s.max_depth), False),
    "bdpt": replace(bdpt_integrator(), bind=lambda o: replace(bdpt_integrator(o.heuristic), bind=None)),
    **{name: Integrator(name, _pt(True), lambda s: path_dimension(s.max_depth, True), True, build,
                        options=MCMCOptions)
       for name, build in (("pssmlt", pssmlt_schedule), ("mala_pss", mala_schedule),
                           ("hmc_pss", hmc_schedule))},
    "mmlt": _mmlt_integrator(),
    # Its trace is BDPT's, the estimator its bootstrap uses; the chains run in ``mlt_render``.
    "mlt": Integrator("mlt", bdpt_integrator().trace, lambda s: bdpt_dimension(s.max_depth), True,
                      options=MLTOptions, loop=mlt_render),
}


def get_integrator(name) -> Integrator:
    """The integrator called ``name`` (``path``, ``path_mis``, ``light``, ``bdpt``; Markov
    chains in primary sample space: ``pssmlt``, ``mala_pss``, ``hmc_pss``, ``mmlt``; in path
    space: ``mlt``); an
    :class:`Integrator` (e.g. ``bdpt_integrator(heuristic="balance")``) is returned as it is."""
    if isinstance(name, Integrator):
        return name
    if name not in INTEGRATORS:
        raise ValueError(f"integrator: expected one of {sorted(INTEGRATORS)}, got {name!r}"
                         f"{did_you_mean(name, INTEGRATORS)}")
    return INTEGRATORS[name]


def stratified_film(camera, spp: int, generator: torch.Generator, device=None, dtype=torch.float32):
    """Film points ``(spp * num_pixels, 2)``: ``spp`` jittered samples in every pixel."""
    w, h = camera.width, camera.height
    jitter = torch.rand(spp * w * h, 2, generator=generator, device=device, dtype=dtype)
    # Pixel (x, y) of row k is (k % w, (k // w) % h): broadcast, not integer division.
    x = torch.arange(w, device=device, dtype=dtype)
    y = torch.arange(h, device=device, dtype=dtype)[:, None]
    s = ((x + jitter[:, 0].view(spp, h, w)) / w).reshape(-1)
    t = ((y + jitter[:, 1].view(spp, h, w)) / h).reshape(-1)
    return torch.stack([s, t.clamp(max=1.0 - 1e-7)], -1).clamp(max=1.0 - 1e-7)


def splat(accum: torch.Tensor, camera, film: torch.Tensor, value: torch.Tensor) -> torch.Tensor:
    """Add ``value (S, 3)`` into ``accum (H * W, 3)`` at the pixels of ``film (S, 2)``."""
    return accum.index_add_(0, camera.pixel_index(film), value)


def relative_mse(image: torch.Tensor, reference: torch.Tensor) -> float:
    """``mean((img - ref)^2 / (ref^2 + 1e-2))`` over pixels and channels (DESIGN.md)."""
    if image.shape != reference.shape:
        raise ValueError(f"reference: shape {tuple(reference.shape)} differs from the image's "
                         f"{tuple(image.shape)}")
    ref = reference.to(image)
    return float(((image - ref) ** 2 / (ref ** 2 + 1e-2)).mean())
