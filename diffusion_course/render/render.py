"""Progressive rendering with error against time: the loop behind ``dcourse render``.

:func:`render` draws batches of primary samples, runs an integrator on them
and accumulates the film, for a number of samples per pixel or a wall-clock
budget; given a reference image it records the relative MSE at regular
wall-clock intervals. For camera integrators one pass puts one jittered
sample in every pixel; for light tracing one pass traces ``num_pixels``
light paths (the same number of paths). Not about files (see ``imageio.py``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import torch

from .film import get_integrator, relative_mse, splat, stratified_film

__all__ = ["RenderResult", "render"]


@dataclass
class RenderResult:
    """``image (H, W, 3)`` float32, samples per pixel (paths per pixel), paths traced,
    wall-clock and process CPU seconds, and the error curve as a list of
    ``{"seconds", "spp", "rel_mse"}``."""

    image: torch.Tensor
    spp: int
    paths: int
    seconds: float
    curve: list = field(default_factory=list)
    cpu_seconds: float = float("nan")

    @property
    def paths_per_second(self) -> float:
        return self.paths / max(self.seconds, 1e-12)

    @property
    def paths_per_cpu_second(self) -> float:
        """Throughput per CPU-second (all threads): robust to a machine shared with others."""
        return self.paths / max(self.cpu_seconds, 1e-12)


def render(scene, integrator: str = "path_mis", spp: int | None = None,
           seconds: float | None = None, seed: int = 0, reference: torch.Tensor | None = None,
           interval: float = 1.0, batch_paths: int = 1 << 16, features=None,
           progress: bool = False) -> RenderResult:
    """Render ``scene`` with ``integrator`` for ``spp`` passes or ``seconds`` of wall time.

    ``reference (H, W, 3)``: if given, the relative MSE is recorded every
    ``interval`` seconds (and at the end). ``batch_paths``: paths traced per
    call (memory vs. overhead). ``features``: override the scene's features.
    Deterministic for a given ``seed`` and ``spp``.
    """
    if (spp is None) == (seconds is None):
        raise ValueError("render: give exactly one of spp or seconds")
    if spp is not None and (not isinstance(spp, int) or spp < 1):
        raise ValueError(f"spp: expected a positive integer, got {spp!r}")
    if seconds is not None and not seconds > 0:
        raise ValueError(f"seconds: expected a positive number, got {seconds!r}")
    integ = get_integrator(integrator)
    cam = scene.camera
    npix = cam.num_pixels
    dev, dt = scene.device, scene.dtype
    gen = torch.Generator(device=dev).manual_seed(seed)
    dim = integ.dimension(scene)
    accum = torch.zeros(npix, 3, dtype=torch.float64, device=dev)
    # Passes per batch: several for small images, so that every batch is a
    # full wave of about ``batch_paths`` paths (small waves pay torch's per-call
    # overhead); a time budget is therefore kept to within one batch.
    per_pass = max(1, batch_paths // npix)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=spp if spp else None, unit="spp", desc=f"{scene.name}/{integrator}")
    curve, done, paths = [], 0, 0
    start = time.perf_counter()
    cpu_start = time.process_time()
    next_eval = interval
    with torch.no_grad():
        while True:
            k = per_pass if spp is None else min(per_pass, spp - done)
            n = k * npix
            u = torch.rand(n, dim, generator=gen, device=dev, dtype=dt)
            if integ.camera:
                u[:, :2] = stratified_film(cam, k, gen, dev, dt)
            for chunk in u.split(batch_paths):
                film, value, _ = integ.trace(scene, chunk, features=features)
                splat(accum, cam, film, value.to(accum.dtype))
            done += k
            paths += n
            if bar is not None:
                bar.update(k)
            elapsed = time.perf_counter() - start
            finished = (spp is not None and done >= spp) or (seconds is not None and elapsed >= seconds)
            if reference is not None and (elapsed >= next_eval or finished):
                img = (accum / done).reshape(cam.height, cam.width, 3).float()
                curve.append({"seconds": elapsed, "spp": done,
                              "rel_mse": relative_mse(img, reference)})
                next_eval = elapsed + interval
            if finished:
                break
    if bar is not None:
        bar.close()
    seconds_used = time.perf_counter() - start
    image = (accum / done).reshape(cam.height, cam.width, 3).float()
    return RenderResult(image, done, paths, seconds_used, curve, time.process_time() - cpu_start)
