"""Progressive rendering with error against time: the loop behind ``dcourse render``.

:func:`render` cuts the work into *waves* of primary samples, runs an
integrator on each and accumulates the film, for a number of samples per
pixel or a wall-clock budget; given a reference image it records the relative
MSE at regular wall-clock intervals. For camera integrators one pass puts one
jittered sample in every pixel; for light tracing one pass traces
``num_pixels`` light paths (the same number of paths). A wave is a few passes,
about ``batch_paths`` paths. Not about files (see ``imageio.py``).

Parallelism is over whole waves, each rendered with torch's intra-op
threading at one (``waves.py`` says why, and how): ``workers`` waves at a
time, each with its own seed and film, added into the image in wave order,
so any number of workers gives a bitwise-equal image (tested). Under a time
budget the image is always waves ``0 .. m-1`` -- the same image as ``spp =
m * passes per wave`` -- and the budget is kept to within about one wave.
On other devices than the CPU, ``workers`` defaults to 1.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import torch

from .film import get_integrator, relative_mse
from .options import resolve_options
from .waves import render_wave, waves_in_order

__all__ = ["RenderResult", "render"]


@dataclass
class RenderResult:
    """``image (H, W, 3)`` float32, samples per pixel (paths per pixel), paths traced,
    wall-clock and process CPU seconds, the error curve as a list of
    ``{"seconds", "spp", "rel_mse"}``, the number of workers used, and an integrator's
    own statistics (``stats``; Markov-chain integrators: normalization, acceptance)."""

    image: torch.Tensor
    spp: int
    paths: int
    seconds: float
    curve: list = field(default_factory=list)
    cpu_seconds: float = float("nan")
    workers: int = 1
    stats: dict = field(default_factory=dict)

    @property
    def paths_per_second(self) -> float:
        return self.paths / max(self.seconds, 1e-12)

    @property
    def paths_per_cpu_second(self) -> float:
        """Throughput per CPU-second (all threads): robust to a machine shared with others."""
        return self.paths / max(self.cpu_seconds, 1e-12)


def _cpu_seconds() -> float:
    """CPU seconds of this process and of its finished (forked) workers."""
    try:
        import resource
    except ImportError:                          # no resource module: this process only
        return time.process_time()
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + kids.ru_utime + kids.ru_stime


def _point(accum, done, cam, reference, elapsed) -> dict:
    img = (accum / done).reshape(cam.height, cam.width, 3).float()
    return {"seconds": elapsed, "spp": done, "rel_mse": relative_mse(img, reference)}



def render(scene, integrator: str = "path_mis", spp: int | None = None,
           seconds: float | None = None, seed: int = 0, reference: torch.Tensor | None = None,
           interval: float = 1.0, batch_paths: int = 1 << 16, features=None,
           progress: bool = False, workers: int | None = None, options=None) -> RenderResult:
    """Render ``scene`` with ``integrator`` for ``spp`` passes or ``seconds`` of wall time.

    ``reference (H, W, 3)``: if given, the relative MSE is recorded every
    ``interval`` seconds (and at the end). ``batch_paths``: paths per wave and
    per integrator call (memory vs. overhead). ``features``: override the
    scene's features. ``workers``: waves rendered at a time (forked processes
    on the CPU, threads elsewhere; default ``torch.get_num_threads()`` on the
    CPU, 1 elsewhere); torch's intra-op thread count is 1 while rendering and
    restored afterwards. CPU seconds include the forked workers'.
    Deterministic for a given ``seed`` and ``spp``, whatever ``workers`` is.

    ``options``: the integrator's settings (``options.py``): ``None`` for the scene file's
    ``render.options.<integrator>`` (else the defaults), a mapping of overrides over those, or
    a settings object (``bdpt``: ``BDPTOptions``; ``pssmlt``, ``mala_pss``, ``hmc_pss``:
    ``MCMCOptions``; ``mmlt``: ``MMLTOptions``; ``mlt``: ``MLTOptions``). An integrator
    without settings (``path``, ``path_mis``, ``light``) ignores a settings object and
    refuses settings given by name.

    Markov-chain integrators in primary sample space (``pssmlt``, ``mala_pss``, ``hmc_pss``, ``mmlt``)
    run in ``pssmlt.render_markov`` (one process, ``workers`` ignored);
    ``integrator="mlt"`` runs path-space Metropolis light transport (``mlt.py``), ``spp``
    mutations per pixel.
    """
    integ = get_integrator(integrator)
    opts = resolve_options(integ, options, scene)
    if integ.bind is not None:
        integ = integ.bind(opts)
    if integ.loop is not None:             # Markov chains in path space: their own loop (mlt.py)
        return integ.loop(scene, spp=spp, seconds=seconds, seed=seed, options=opts,
                          reference=reference, interval=interval, progress=progress)
    if (spp is None) == (seconds is None):
        raise ValueError("render: give exactly one of spp or seconds")
    if spp is not None and (not isinstance(spp, int) or spp < 1):
        raise ValueError(f"spp: expected a positive integer, got {spp!r}")
    if seconds is not None and not seconds > 0:
        raise ValueError(f"seconds: expected a positive number, got {seconds!r}")
    if not isinstance(batch_paths, int) or batch_paths < 1:
        raise ValueError(f"batch_paths: expected a positive integer, got {batch_paths!r}")
    cpu = scene.device.type == "cpu"
    if workers is None:
        workers = torch.get_num_threads() if cpu else 1
    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
        raise ValueError(f"workers: expected a positive integer, got {workers!r}")
    if integ.markov is not None:                 # chains splat where they land: their own loop
        from .pssmlt import render_markov
        return render_markov(scene, integ, spp, seconds, seed, reference, interval, batch_paths,
                             features, progress, opts)
    cam = scene.camera
    npix = cam.num_pixels
    accum = torch.zeros(npix, 3, dtype=torch.float64, device=scene.device)
    # Passes per wave: several for small images, so that every wave is a full
    # batch of about ``batch_paths`` paths (small waves pay torch's per-call overhead).
    per_pass = max(1, batch_paths // npix)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=spp if spp else None, unit="spp", desc=f"{scene.name}/{integ.name}")

    def passes(wave):
        """Passes in wave ``wave``: full waves, the last one cut at ``spp``; 0 after it."""
        return per_pass if spp is None else max(0, min(per_pass, spp - wave * per_pass))

    def job(wave, k):
        return render_wave(scene, integ, wave, k, seed, batch_paths, features)

    curve, done, paths = [], 0, 0
    threads_before = torch.get_num_threads()
    start = time.perf_counter()
    cpu_start = _cpu_seconds()
    deadline = None if seconds is None else start + seconds
    next_eval = interval
    waves = None
    try:
        if cpu:
            torch.set_num_threads(1)
        waves = waves_in_order(job, passes, workers, npix, deadline, processes=cpu)
        for k, film in waves:
            accum += film.to(accum.device)          # in wave order: never depends on timing
            done += k
            paths += k * npix
            if bar is not None:
                bar.update(k)
            elapsed = time.perf_counter() - start
            if reference is not None and elapsed >= next_eval:
                curve.append(_point(accum, done, cam, reference, elapsed))
                next_eval = elapsed + interval
    finally:
        if waves is not None:
            waves.close()                           # stops the workers
        torch.set_num_threads(threads_before)
        if bar is not None:
            bar.close()
    seconds_used = time.perf_counter() - start
    if reference is not None and (not curve or curve[-1]["spp"] != done):
        curve.append(_point(accum, done, cam, reference, seconds_used))
    image = (accum / done).reshape(cam.height, cam.width, 3).float()
    return RenderResult(image, done, paths, seconds_used, curve, _cpu_seconds() - cpu_start,
                        workers)
