"""Progressive rendering with error against time: the loop behind ``dcourse render``.

:func:`render` cuts the work into *waves* of primary samples, runs an
integrator on each and accumulates the film, for a number of samples per
pixel or a wall-clock budget; given a reference image it records the relative
MSE at regular wall-clock intervals. For camera integrators one pass puts one
jittered sample in every pixel; for light tracing one pass traces
``num_pixels`` light paths (the same number of paths). A wave is a few passes,
about ``batch_paths`` paths. Not about files (see ``imageio.py``).

Threads over waves, not within operations. A wave is a few hundred torch
operations on tensors of ~65k rows; torch's intra-op threading splits every
one of them across threads and meets at a barrier after each, so on two
threads most operations are too short to gain and the renderer sped up only
1.1-1.3x. Waves are independent, so ``workers`` Python threads render whole
waves concurrently, each with torch's intra-op threading set to one: torch
releases the GIL inside its kernels, so the threads overlap except for the
Python glue between operations, and never wait for each other mid-wave.
What the image is does not depend on the thread count or the scheduling:

* wave ``i`` draws its primary samples from its own generator, seeded by
  :func:`wave_seed` ``(seed, i)`` only;
* each wave splats into its own film (one thread per wave, no shared buffer);
* the main thread adds the wave films into the image in wave order, 0, 1, 2 ...

so any number of workers gives a bitwise-equal image (tested). Under a time
budget, waves not yet started when the budget runs out are cancelled and the
ones running are finished, so the image is always waves ``0 .. m-1`` -- the
same image as ``spp = m * passes per wave`` -- and the budget is kept to
within one wave. On other devices than the CPU, ``workers`` defaults to 1.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import torch

from .film import get_integrator, relative_mse, splat, stratified_film

__all__ = ["RenderResult", "render", "wave_seed"]

_MASK32 = 0xFFFFFFFF


@dataclass
class RenderResult:
    """``image (H, W, 3)`` float32, samples per pixel (paths per pixel), paths traced,
    wall-clock and process CPU seconds, the error curve as a list of
    ``{"seconds", "spp", "rel_mse"}``, and the number of worker threads used."""

    image: torch.Tensor
    spp: int
    paths: int
    seconds: float
    curve: list = field(default_factory=list)
    cpu_seconds: float = float("nan")
    workers: int = 1

    @property
    def paths_per_second(self) -> float:
        return self.paths / max(self.seconds, 1e-12)

    @property
    def paths_per_cpu_second(self) -> float:
        """Throughput per CPU-second (all threads): robust to a machine shared with others."""
        return self.paths / max(self.cpu_seconds, 1e-12)


# -- waves -------------------------------------------------------------------------

def _mix32(x: int) -> int:
    """An invertible 32-bit mixer (xor-shift / odd multiply rounds): nearby inputs, far outputs."""
    x &= _MASK32
    x ^= x >> 16
    x = (x * 0x7FEB352D) & _MASK32
    x ^= x >> 15
    x = (x * 0x846CA68B) & _MASK32
    return x ^ (x >> 16)


def wave_seed(seed: int, wave: int) -> int:
    """The generator seed of wave ``wave`` of a render with ``seed`` (a 32-bit integer).

    torch's CPU generator (mt19937) keeps only the low 32 bits of a seed, so the
    seed is 32 bits, and for a fixed ``seed`` it is a bijection of ``wave``
    (a bijective mixer of ``hash(seed) + wave``): the first 2^32 waves of a
    render never share a stream.
    """
    return _mix32((_mix32(seed) ^ _mix32(seed >> 32)) + wave)


class _Done:
    """A finished "future" for the one-worker case (rendered in the calling thread)."""

    def __init__(self, value):
        self.value = value

    def result(self):
        return self.value

    def cancel(self) -> bool:
        return False


def _wave(scene, integ, wave: int, passes: int, seed: int, batch_paths: int, features):
    """Film ``(num_pixels, 3)`` float64: the sum of the values of wave ``wave``
    (``passes * num_pixels`` paths, primary samples from ``wave_seed(seed, wave)``)."""
    cam = scene.camera
    dev, dt = scene.device, scene.dtype
    with torch.no_grad():                    # (grad mode is per thread: set it here)
        gen = torch.Generator(device=dev).manual_seed(wave_seed(seed, wave))
        u = torch.rand(passes * cam.num_pixels, integ.dimension(scene), generator=gen,
                       device=dev, dtype=dt)
        if integ.camera:
            u[:, :2] = stratified_film(cam, passes, gen, dev, dt)
        accum = torch.zeros(cam.num_pixels, 3, dtype=torch.float64, device=dev)
        for chunk in u.split(batch_paths):
            film, value, _ = integ.trace(scene, chunk, features=features)
            splat(accum, cam, film, value.to(accum.dtype))
    return accum


# -- the progressive loop ------------------------------------------------------------

def render(scene, integrator: str = "path_mis", spp: int | None = None,
           seconds: float | None = None, seed: int = 0, reference: torch.Tensor | None = None,
           interval: float = 1.0, batch_paths: int = 1 << 16, features=None,
           progress: bool = False, workers: int | None = None) -> RenderResult:
    """Render ``scene`` with ``integrator`` for ``spp`` passes or ``seconds`` of wall time.

    ``reference (H, W, 3)``: if given, the relative MSE is recorded every
    ``interval`` seconds (and at the end). ``batch_paths``: paths per wave and
    per integrator call (memory vs. overhead). ``features``: override the
    scene's features. ``workers``: threads rendering waves concurrently
    (default ``torch.get_num_threads()`` on the CPU, 1 elsewhere); torch's
    intra-op thread count is 1 while rendering and restored afterwards.
    Deterministic for a given ``seed`` and ``spp``, whatever ``workers`` is.
    """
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
    integ = get_integrator(integrator)
    cam = scene.camera
    npix = cam.num_pixels
    accum = torch.zeros(npix, 3, dtype=torch.float64, device=scene.device)
    # Passes per wave: several for small images, so that every wave is a full
    # batch of about ``batch_paths`` paths (small waves pay torch's per-call overhead).
    per_pass = max(1, batch_paths // npix)
    # Waves queued ahead of the oldest unfinished one: two per worker keep every
    # worker busy while the main thread waits for the oldest (the fixed summing order).
    depth = 1 if workers == 1 else 2 * workers
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=spp if spp else None, unit="spp", desc=f"{scene.name}/{integrator}")
    curve, done, paths = [], 0, 0
    pending = []                             # [(passes, future)] by wave, oldest first
    threads_before = torch.get_num_threads()
    pool = None
    start = time.perf_counter()
    cpu_start = time.process_time()
    next_eval = interval
    try:
        if cpu:
            torch.set_num_threads(1)
        if workers > 1:
            pool = ThreadPoolExecutor(workers, thread_name_prefix="render-wave",
                                      initializer=torch.set_num_threads, initargs=(1,))
        queued, waves, stop = 0, 0, False    # passes and waves handed out; stop: no new waves
        while True:
            while not stop and len(pending) < depth and (spp is None or queued < spp):
                k = per_pass if spp is None else min(per_pass, spp - queued)
                args = (scene, integ, waves, k, seed, batch_paths, features)
                fut = pool.submit(_wave, *args) if pool else _Done(_wave(*args))
                pending.append((k, fut))
                queued, waves = queued + k, waves + 1
            if not pending:
                break
            k, fut = pending.pop(0)
            accum += fut.result()            # in wave order: the sum never depends on timing
            done += k
            paths += k * npix
            if bar is not None:
                bar.update(k)
            elapsed = time.perf_counter() - start
            if seconds is not None and elapsed >= seconds and not stop:
                stop = True
                # Cancel from the newest back: workers start waves in order, so the
                # waves that still run (and are kept) are always a prefix 0 .. m-1.
                while pending and pending[-1][1].cancel():
                    pending.pop()
            finished = not pending and (stop or (spp is not None and done >= spp))
            if reference is not None and (elapsed >= next_eval or finished):
                img = (accum / done).reshape(cam.height, cam.width, 3).float()
                curve.append({"seconds": elapsed, "spp": done,
                              "rel_mse": relative_mse(img, reference)})
                next_eval = elapsed + interval
    finally:
        for _, fut in pending:
            fut.cancel()
        if pool is not None:
            pool.shutdown(wait=True)
        torch.set_num_threads(threads_before)
        if bar is not None:
            bar.close()
    seconds_used = time.perf_counter() - start
    image = (accum / done).reshape(cam.height, cam.width, 3).float()
    return RenderResult(image, done, paths, seconds_used, curve, time.process_time() - cpu_start,
                        workers)
