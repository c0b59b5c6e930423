"""Our path tracer beside Mitsuba 3's, per CPU-second, on scene files both read.

Used by the ``render`` section (``render.py``). Both renderers load the same
Mitsuba 3 XML file (``configs/scenes/<scene>.xml``: the Cornell box, and a
glass sphere on a floor under a small light), so the scenes are the same by
construction; the image means of both are recorded as a check.

Throughput is paths per CPU-second (``time.process_time`` of this process, all
its threads counted; forked workers' too, for ours), one thread on both
sides: ours with ``workers=1`` and torch's intra-op threads at 1, Mitsuba with
``drjit.set_thread_count(1)``. Rounds alternate (ours eager, ours with the
compiled searches, ``scalar_rgb``, ``llvm_ad_rgb``, then again), so a burst of
load from other jobs hits all of them alike; the ratios are medians of the
per-round ratios. Ours-compiled is :meth:`Geometry.compile` (``dcourse render
--compile``), its compile time measured once and reported apart.

The thread scaling (ours ``workers=2`` against ``workers=1``) is wall-clock:
on a machine shared with other jobs, it measures what the other jobs leave,
so the load is recorded beside it.
"""

from __future__ import annotations

import copy
import os
import time
from pathlib import Path

import torch

from diffusion_course.render.film import relative_mse
from diffusion_course.render.loader import load_scene
from diffusion_course.render.render import render

ROOT = Path(__file__).resolve().parents[2]
SCENES = ("cornell_box", "caustic_sphere")
VARIANTS = ("scalar_rgb", "llvm_ad_rgb")


def _median(xs):
    xs = sorted(xs)
    return 0.5 * (xs[(len(xs) - 1) // 2] + xs[len(xs) // 2])


def _mean_check(images):
    """Image mean ``(3,)`` over rounds and its standard error from their spread."""
    m = torch.stack([im.double().mean((0, 1)) for im in images])
    return m.mean(0).tolist(), (m.std(0) / len(images) ** 0.5).tolist()


def compare(spp: int = 16, reps: int = 5, refs: dict | None = None, threads_reps: int = 3):
    """Run the comparison; ``None`` when mitsuba is not importable.

    ``refs``: reference images by scene name (for relMSE x spp where one exists).
    Returns ``{"version", "spp", "reps", "libllvm", "load_average_before", "load_average_after",
    "scenes": {scene: {renderer: {"cpu_rates", "wall_rates", "mean", "mean_se",
    ["rel_mse_x_spp"], ["compile_seconds"]} or {"error"}}}, "threads": {scene: {workers:
    {"wall_rates", "cpu_rates"}}, "load_average_before", "load_average_after"}}``.
    """
    try:
        import drjit as dr
        import mitsuba as mi
    except ImportError:
        return None
    refs = refs or {}
    out = {"version": getattr(mi, "__version__", ""), "spp": spp, "reps": reps,
           "libllvm": os.environ.get("DRJIT_LIBLLVM_PATH", ""), "scenes": {},
           "load_average_before": os.getloadavg()[0]}
    torch.set_num_threads(1)
    dr.set_thread_count(1)
    for name in SCENES:
        path = ROOT / "configs/scenes" / f"{name}.xml"
        eager = load_scene(path)
        fast = copy.copy(eager)
        fast.geometry = copy.copy(eager.geometry).compile()
        res = {"ours": {}, "ours_compiled": {}}
        t0 = time.perf_counter()
        render(fast, "path_mis", spp=1, seed=3, workers=1)         # compiles both searches
        res["ours_compiled"]["compile_seconds"] = time.perf_counter() - t0
        render(eager, "path_mis", spp=1, seed=3, workers=1)
        mscenes = {}
        for variant in VARIANTS:
            try:
                mi.set_variant(variant)
                mscenes[variant] = mi.load_file(str(path))
                for seed in (0, 1):            # warm-up: the LLVM variant compiles its kernels
                    mi.render(mscenes[variant], spp=spp, seed=seed).numpy()
                res[variant] = {}
            except Exception as err:                                  # variant not built / no LLVM
                msg = str(err).strip()
                res[variant] = {"error": msg.splitlines()[0][:200] if msg else repr(err)}
        images = {}
        for r in range(reps):
            for key, sc in (("ours", eager), ("ours_compiled", fast)):
                rr = render(sc, "path_mis", spp=spp, seed=3 + r, workers=1)
                res[key].setdefault("cpu_rates", []).append(rr.paths_per_cpu_second)
                res[key].setdefault("wall_rates", []).append(rr.paths_per_second)
                images.setdefault(key, []).append(rr.image)
            for variant, sc in mscenes.items():
                mi.set_variant(variant)
                c0, w0 = time.process_time(), time.perf_counter()
                img = torch.tensor(mi.render(sc, spp=spp, seed=3 + r).numpy())   # .numpy() waits
                c1, w1 = time.process_time(), time.perf_counter()
                n = img.shape[0] * img.shape[1] * spp
                res[variant].setdefault("cpu_rates", []).append(n / (c1 - c0))
                res[variant].setdefault("wall_rates", []).append(n / (w1 - w0))
                images.setdefault(variant, []).append(img[..., :3])
        for key, ims in images.items():
            res[key]["mean"], res[key]["mean_se"] = _mean_check(ims)
            if name in refs:
                res[key]["rel_mse_x_spp"] = _median(
                    [relative_mse(im.float(), refs[name]) for im in ims]) * spp
        out["scenes"][name] = res
    out["load_average_after"] = os.getloadavg()[0]
    out["threads"] = _threads(threads_reps, spp)
    return out


def _threads(reps, spp):
    """Ours (compiled searches) with 1 and 2 workers in turns, wall-clock and CPU rates."""
    th = {"load_average_before": os.getloadavg()[0]}
    for name in SCENES:
        scene = load_scene(ROOT / "configs/scenes" / f"{name}.xml")
        scene.geometry.compile()
        render(scene, "path_mis", spp=1, seed=3, workers=1)
        rows = th[name] = {}
        for r in range(reps):
            for w in (1, 2):
                rr = render(scene, "path_mis", spp=2 * spp, seed=3 + r, workers=w)
                rows.setdefault(w, {"wall_rates": [], "cpu_rates": []})
                rows[w]["wall_rates"].append(rr.paths_per_second)
                rows[w]["cpu_rates"].append(rr.paths_per_cpu_second)
    th["load_average_after"] = os.getloadavg()[0]
    return th


def markdown(m) -> list[str]:
    """The section's Markdown for a :func:`compare` result."""
    md = ["#### Against Mitsuba 3, per CPU-second", "",
          f"Mitsuba {m['version']} and ours on the same scene files "
          "(`configs/scenes/cornell_box.xml`, `configs/scenes/caustic_sphere.xml`: both renderers "
          f"load the file), 128 x 128, depth 8, RR from depth 5, {m['spp']} spp, "
          f"{m['reps']} alternating rounds in one process (ours, ours compiled, `scalar_rgb`, "
          "`llvm_ad_rgb`, again), one thread on each side. Rates are paths per CPU-second "
          "(process CPU time, all threads counted), steadier than wall-clock on a shared "
          "machine; ratios are the median of the per-round ratios, with their range. Load "
          f"average {m['load_average_before']:.1f} before, {m['load_average_after']:.1f} after, "
          f"on this {os.cpu_count()}-CPU machine. 'ours compiled' is `Geometry.compile()` "
          "(`dcourse render --compile`): the dense ray searches as `torch.compile` kernels, "
          "same images as eager. `llvm_ad_rgb` ran with libLLVM "
          f"`{Path(m['libllvm']).name or 'unset'}`.", "",
          "The image means (red channel, with the standard error from the spread of the "
          "rounds) check that the two renderers draw the same scene; the caustic's fireflies "
          "make a few rounds' standard error a rough one (`tests/test_render_mitsuba.py` "
          "compares both files' means over 8 seeds).", "",
          "| scene | renderer | paths per CPU-s (median) | ours compiled / this (median round, range) "
          "| compile s | image mean (R) +- s.e. | relMSE x spp |",
          "|---|---|---|---|---|---|---|"]
    for name, res in m["scenes"].items():
        best = res["ours_compiled"]["cpu_rates"]
        for key in ("ours", "ours_compiled") + VARIANTS:
            r = res.get(key)
            if r is None:
                continue
            label = {"ours": "ours `path_mis`", "ours_compiled": "ours `path_mis`, compiled"}.get(
                key, f"Mitsuba `{key}`")
            if "error" in r:
                md.append(f"| {name} | {label} | unavailable: {r['error']} | | | | |")
                continue
            ratios = [a / b for a, b in zip(best, r["cpu_rates"])]
            md.append(f"| {name} | {label} | {_median(r['cpu_rates']):.3g} | "
                      f"{_median(ratios):.2f} ({min(ratios):.2f}-{max(ratios):.2f}) | "
                      f"{r.get('compile_seconds', float('nan')):.0f} | "
                      f"{r['mean'][0]:.4f} +- {r['mean_se'][0]:.4f} | "
                      f"{r.get('rel_mse_x_spp', float('nan')):.3g} |".replace("| nan |", "| - |"))
    th = m["threads"]
    md += ["", "Thread scaling of ours (compiled searches; `render(..., workers=2)`: the caller "
           "and one forked process, each rendering whole waves), wall-clock, "
           f"{len(next(iter(th[SCENES[0]].values()))['wall_rates'])} alternating rounds; load "
           f"average {th['load_average_before']:.1f} before, {th['load_average_after']:.1f} "
           "after (other jobs share the 2 CPUs, so a second worker competes with them):", "",
           "| scene | workers | paths/s (wall, median) | 2 workers / 1 (median round, range) | "
           "paths per CPU-s |", "|---|---|---|---|---|"]
    for name in SCENES:
        rows = th[name]
        one = rows[1]["wall_rates"] if 1 in rows else rows["1"]["wall_rates"]
        for w, r in rows.items():
            ratios = [a / b for a, b in zip(r["wall_rates"], one)]
            md.append(f"| {name} | {w} | {_median(r['wall_rates']):.3g} | "
                      f"{_median(ratios):.2f} ({min(ratios):.2f}-{max(ratios):.2f}) | "
                      f"{_median(r['cpu_rates']):.3g} |")
    md.append("")
    return md
