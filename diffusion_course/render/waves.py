"""Waves of primary samples, and the workers that render several of them at once.

A *wave* is a few passes of paths (about ``batch_paths`` of them) with its own
primary samples, seeded by :func:`wave_seed` ``(seed, wave)`` only, and its own
film: :func:`render_wave`. :func:`waves_in_order` runs waves 0, 1, 2 ... on
``workers`` workers and yields their films *in wave order*, so the caller's
sum never depends on which worker finished first.

Why whole waves per worker, not torch's intra-op threads. A wave is about
4,600 torch operations on tensors of ~65k rows. Intra-op threading splits
each of them across threads and meets at a barrier after each: on two threads
most operations are too short to gain, and the renderer sped up 1.1-1.3x.
Python threads rendering whole waves (torch releases the GIL inside its
kernels) do better, but hand the GIL over thousands of times per wave, each
hand-over waking a thread on the other core. Forked worker processes share
nothing but a pipe. Measured on a 2-core machine (Cornell box, 16 spp, 4
waves): 1 worker 5.2e5 paths/s, 2 threads 7.7e5 (1.5x), 2 forked workers
8.4e5 (1.6x; Mitsuba's own 2-thread gain there was 1.6-1.8x). So forked
workers run on the CPU on Linux (fork is unsafe with macOS system
libraries, and absent on Windows), threads elsewhere. Wave ``i`` goes to worker ``i % workers``; worker 0 is the calling
process itself (``workers - 1`` forks, each a few ms). A forked worker writes
each film, ``num_pixels * 3`` float64 numbers, to its pipe, and never returns
into the caller's code (it leaves by ``os._exit``); it is killed once the
caller stops reading (a time budget, an error, a closed generator).

Time budgets: no wave starts after ``deadline`` (except wave 0), and the
films yielded are always a prefix ``0 .. m-1`` -- if a worker stopped before
wave ``m``, later waves other workers finished are dropped -- so a
time-budgeted image equals the ``spp``-budgeted image of the same waves.
"""

from __future__ import annotations

import os
import queue
import signal
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import torch

from .film import splat, stratified_film
from .samples import SampleStream

__all__ = ["wave_seed", "render_wave", "waves_in_order"]

_MASK32 = 0xFFFFFFFF


# -- one wave ----------------------------------------------------------------------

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


def render_wave(scene, integ, wave: int, passes: int, seed: int, batch_paths: int,
                features=None) -> torch.Tensor:
    """Film ``(num_pixels, 3)`` float64: the sum of the path values of wave ``wave``,
    ``passes * num_pixels`` paths with primary samples from ``wave_seed(seed, wave)``.
    The integrator is called on chunks of at most ``batch_paths`` rows; one that takes
    streams (``integ.streams``) gets a :class:`~.samples.SampleStream` per chunk, which
    draws the samples past the film point only for the paths that read them."""
    cam = scene.camera
    dev, dt = scene.device, scene.dtype
    with torch.no_grad():                    # (grad mode is per thread: set it here)
        gen = torch.Generator(device=dev).manual_seed(wave_seed(seed, wave))
        accum = torch.zeros(cam.num_pixels, 3, dtype=torch.float64, device=dev)
        dim = integ.dimension(scene)
        if integ.streams:
            film = stratified_film(cam, passes, gen, dev, dt)
            for chunk in film.split(batch_paths):
                # One stream per chunk, its seed drawn from the wave's generator.
                stream = SampleStream(chunk, dim, int(torch.randint(
                    0, 2 ** 31 - 1, (), generator=gen, device=dev)))
                film_c, value, _ = integ.trace(scene, stream, features=features)
                splat(accum, cam, film_c, value.to(accum.dtype))
            return accum
        u = torch.rand(passes * cam.num_pixels, dim, generator=gen, device=dev, dtype=dt)
        if integ.camera:
            u[:, :2] = stratified_film(cam, passes, gen, dev, dt)
        for chunk in u.split(batch_paths):
            film, value, _ = integ.trace(scene, chunk, features=features)
            splat(accum, cam, film, value.to(accum.dtype))
    return accum


# -- workers -------------------------------------------------------------------------

def _may_start(wave: int, deadline) -> bool:
    return wave == 0 or deadline is None or time.perf_counter() < deadline


def _inline(job, passes, deadline):
    wave = 0
    while (k := passes(wave)) and _may_start(wave, deadline):
        yield k, job(wave, k)
        wave += 1


def _threads(job, passes, workers, deadline):
    """Waves on a thread pool, two per worker queued ahead; cancelled newest first at the
    deadline (workers start waves in order, so the waves that run are a prefix)."""
    pending, wave = [], 0
    with ThreadPoolExecutor(workers, thread_name_prefix="render-wave",
                            initializer=torch.set_num_threads, initargs=(1,)) as pool:
        try:
            while True:
                while len(pending) < 2 * workers and (k := passes(wave)) and _may_start(wave, deadline):
                    pending.append((k, pool.submit(job, wave, k)))
                    wave += 1
                if not pending:
                    return
                k, fut = pending.pop(0)
                yield k, fut.result()
                if not _may_start(wave, deadline):
                    while pending and pending[-1][1].cancel():
                        pending.pop()
        finally:
            for _, fut in pending:
                fut.cancel()


def _read_films(fd: int, out: queue.Queue, nbytes: int) -> None:
    """Parent side of a worker's pipe: films (tag ``W``), an error (``E``), then ``None``."""
    with open(fd, "rb") as f:
        while (tag := f.read(1)) == b"W":
            out.put(f.read(nbytes))
        if tag == b"E":
            out.put(RuntimeError("render worker failed: " + f.read().decode(errors="replace")))
        out.put(None)


def _child(fd: int, job, passes, first: int, step: int, deadline) -> None:
    """A forked worker: waves ``first, first + step, ...`` into the pipe; never returns."""
    code = 1
    try:
        with open(fd, "wb") as f:
            try:
                wave = first
                while (k := passes(wave)) and _may_start(wave, deadline):
                    film = job(wave, k)
                    f.write(b"W" + film.cpu().numpy().tobytes())
                    wave += step
                code = 0
            except BaseException as err:           # reported to the parent, which raises it
                f.write(b"E" + repr(err).encode())
    finally:
        os._exit(code)


def _forked(job, passes, workers, deadline, nbytes):
    """Waves on ``workers - 1`` forked processes plus the calling one (wave ``i`` on worker
    ``i % workers``), yielded in order up to the first wave a worker did not render."""
    kids, readers, queues = [], [], []
    try:
        for j in range(1, workers):
            r, w = os.pipe()
            pid = os.fork()
            if pid == 0:
                os.close(r)
                _child(w, job, passes, j, workers, deadline)
            os.close(w)
            q = queue.Queue()
            t = threading.Thread(target=_read_films, args=(r, q, nbytes), daemon=True)
            t.start()
            kids.append(pid)
            readers.append(t)
            queues.append(q)
        wave = 0
        while True:
            if wave % workers == 0:
                k = passes(wave)
                if not k or not _may_start(wave, deadline):
                    return
                yield k, job(wave, k)
            else:
                msg = queues[wave % workers - 1].get()
                if msg is None:
                    return
                if isinstance(msg, Exception):
                    raise msg
                yield passes(wave), torch.frombuffer(bytearray(msg), dtype=torch.float64).reshape(-1, 3)
            wave += 1
    finally:
        for pid in kids:                           # finished ones are gone already
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            os.waitpid(pid, 0)
        for t in readers:
            t.join()


def waves_in_order(job, passes, workers: int, num_pixels: int, deadline: float | None = None,
                   processes: bool = True):
    """Yield ``(passes, film)`` for waves 0, 1, 2 ... in order.

    ``job(wave, passes) -> film (num_pixels, 3)`` float64 (on the CPU when
    ``workers > 1``); ``passes(wave)``: passes of wave ``wave``, 0 when there are no
    more; ``deadline``: a ``time.perf_counter()`` time after which no wave starts
    (wave 0 always runs). ``processes``: forked workers on Linux, else threads. The caller sets torch's intra-op thread count (1) beforehand:
    forked workers inherit it.
    """
    if workers == 1:
        return _inline(job, passes, deadline)
    if processes and sys.platform.startswith("linux"):
        return _forked(job, passes, workers, deadline, num_pixels * 3 * 8)
    return _threads(job, passes, workers, deadline)
