"""Benchmark section ``render``: error against time, throughput, and what pruning saves.

For each shipped scene and integrator: relative MSE against a high-sample
reference rendered by this renderer (``benchmarks/render_ref_<scene>.pfm``,
its settings in the ``.json`` beside it; made here if missing) at regular
wall-clock intervals, plotted log-log with the slope -1 Monte Carlo predicts.
The pool has no unbiased reference in reasonable time (DESIGN.md): it is
rendered at equal time with every integrator to show the failure. Then the
Cornell box's throughput (paths per second, 128 x 128, depth 8) with the
scene's features pruned and with every feature forced on, relMSE x spp, and,
when Mitsuba 3 is installed, its path tracers on the same scene.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import torch

from diffusion_course.render.cli import plot_error_curves
from diffusion_course.render.imageio import atomic_write_bytes, read_pfm, write_pfm, write_png
from diffusion_course.render.loader import load_scene
from diffusion_course.render.render import render
from diffusion_course.render.scene import Features

ROOT = Path(__file__).resolve().parents[2]
SCENES = ["cornell_box", "cornell_spheres", "pool"]
INTEGRATORS = ["path", "path_mis", "light"]
REFERENCE_SPP = 1024
NOTES = {
    "cornell_box": [
        "All three unbiased estimators converge at about the Monte Carlo rate; NEE + MIS and "
        "light tracing have relMSE x spp about 80x below BSDF sampling alone (the light is "
        "small). The reference's own relMSE is about 0.27 / 1024 = 2.6e-4, a floor that "
        "flattens the last points of the best curves."],
    "cornell_spheres": [
        "Caustics under the glass sphere make `path_mis` heavy-tailed (fireflies: its error "
        "falls unevenly, slope shallower than -1 over 20 s). Light tracing cannot reach the "
        "camera through a specular vertex, so the spheres' interiors seen directly stay "
        "black: its error levels off at that missing energy (the course's Fig. 6)."],
}


def _reference(out_dir: Path, name: str, quick: bool):
    pfm = out_dir / f"render_ref_{name}.pfm"
    if pfm.exists():
        meta = json.loads((out_dir / f"render_ref_{name}.json").read_text())
        return read_pfm(pfm), meta
    scene = load_scene(ROOT / "configs/scenes" / f"{name}.yaml")
    spp = 32 if quick else REFERENCE_SPP
    res = render(scene, "path_mis", spp=spp, seed=12345, progress=True)
    meta = {"scene": f"configs/scenes/{name}.yaml", "integrator": "path_mis", "spp": spp,
            "seed": 12345, "resolution": [scene.camera.width, scene.camera.height],
            "max_depth": scene.max_depth, "paths": res.paths, "seconds": res.seconds}
    if not quick:
        write_pfm(pfm, res.image)
        atomic_write_bytes(out_dir / f"render_ref_{name}.json", json.dumps(meta).encode())
    return res.image, meta


def _slope(curve):
    """Least-squares slope of log relMSE against log seconds (second half of the curve)."""
    pts = [(c["seconds"], c["rel_mse"]) for c in curve if c["rel_mse"] > 0]
    pts = pts[len(pts) // 2:]
    if len(pts) < 2:
        return float("nan")
    x = torch.tensor([p[0] for p in pts]).log()
    y = torch.tensor([p[1] for p in pts]).log()
    x = x - x.mean()
    return float((x * (y - y.mean())).sum() / (x * x).sum())


def _mitsuba(spp: int, ref, thread_counts=(1, 2)):
    """Mitsuba 3's path tracer on its own Cornell box (the same scene: ``tests/test_render_mitsuba.py``)
    at 128 x 128, box filter, max depth 8, RR from depth 5, if installed.

    Returns ``{variant: {"threads": {n: paths/s}, "rel_mse_x_spp": ...}}`` (or ``{"error": ...}``),
    thread counts set with ``drjit.set_thread_count``; None when mitsuba is not importable.
    Each timed render follows an untimed one at the same spp (the LLVM variant compiles
    its kernel per spp), and ``.numpy()`` waits for the result. relMSE is against our reference.
    ``llvm_ad_rgb`` needs libLLVM, found through ``DRJIT_LIBLLVM_PATH``.
    """
    try:
        import drjit as dr
        import mitsuba as mi
    except ImportError:
        return None
    from diffusion_course.render.film import relative_mse
    out = {}
    for variant in ("scalar_rgb", "llvm_ad_rgb"):
        try:
            mi.set_variant(variant)
            d = mi.cornell_box()
            d["sensor"]["film"].update(width=128, height=128, rfilter={"type": "box"})
            d["integrator"].update(max_depth=8, rr_depth=5)
            sc = mi.load_dict(d)
            entry = {"threads": {}}
            for threads in thread_counts:
                dr.set_thread_count(threads)
                mi.render(sc, spp=spp, seed=0).numpy()            # warm-up / kernel compile
                t0 = time.perf_counter()
                img = torch.tensor(mi.render(sc, spp=spp, seed=3).numpy())
                entry["threads"][threads] = {"paths_per_second": 128 * 128 * spp / (time.perf_counter() - t0)}
            entry["rel_mse_x_spp"] = relative_mse(img.to(ref), ref) * spp
            entry["mean"] = img.double().mean((0, 1)).tolist()
            out[variant] = entry
        except Exception as err:                          # variant not built / no LLVM
            out[variant] = {"error": str(err).strip().splitlines()[0][:200] if str(err).strip() else repr(err)}
    return out


def _mitsuba_md(tp, mitsuba) -> list[str]:
    """The Markdown rows comparing our ``path_mis`` with Mitsuba at equal thread counts."""
    md = ["#### Against Mitsuba 3", "",
          f"Same run, same machine, same scene (Mitsuba's `cornell_box()`, 128 x 128, box filter, "
          f"depth 8, RR from depth 5), {tp['spp']} spp, thread counts set on both sides "
          "(`torch.set_num_threads`, `drjit.set_thread_count`); relMSE against our reference. "
          "Mitsuba `path` is BSDF sampling + NEE with MIS, like our `path_mis`.", "",
          "| renderer | threads | paths/s (wall) | ours / this | relMSE x spp | ours / this |",
          "|---|---|---|---|---|---|"]
    for threads, runs in tp["threads"].items():
        md.append(f"| ours `path_mis` | {threads} | {runs['path_mis']['paths_per_second']:.3g} | 1 | "
                  f"{tp['rel_mse_x_spp']:.3g} | 1 |")
    for variant, r in mitsuba.items():
        if "error" in r:
            md.append(f"| Mitsuba `{variant}` | - | unavailable: {r['error']} | | | |")
            continue
        for threads, t in r["threads"].items():
            ours = tp["threads"][threads]["path_mis"]["paths_per_second"]
            md.append(f"| Mitsuba {mitsuba_version()} `{variant}` | {threads} | {t['paths_per_second']:.3g} | "
                      f"{ours / t['paths_per_second']:.2f} | {r['rel_mse_x_spp']:.3g} | "
                      f"{tp['rel_mse_x_spp'] / r['rel_mse_x_spp']:.2f} |")
    md.append("")
    return md


def mitsuba_version() -> str:
    import mitsuba as mi
    return getattr(mi, "__version__", "")


def run(out_dir: Path, quick: bool = False) -> str:
    """Run the section; write JSON + PNGs into ``out_dir``; return its Markdown."""
    # One thread for the error curves: on a shared machine, two threads' barriers
    # spin against other jobs and wall-clock time stops meaning anything.
    torch.set_num_threads(1)
    budget = 3.0 if quick else 20.0
    results = {"threads": torch.get_num_threads(), "budget_seconds": budget, "scenes": {}}
    md = ["## Renderer", "",
          f"`python scripts/benchmark.py render` (torch CPU, {torch.get_num_threads()} threads, "
          "128 x 128, max depth 8, Russian roulette from depth 5). Relative MSE is "
          "mean((img - ref)^2 / (ref^2 + 0.01)); references are our own `path_mis` renders "
          f"with {REFERENCE_SPP} spp, stored as `benchmarks/render_ref_<scene>.pfm`.", ""]
    for name in SCENES:
        scene = load_scene(ROOT / "configs/scenes" / f"{name}.yaml")
        ref, meta = (None, None) if name == "pool" else _reference(out_dir, name, quick)
        curves, images, rows = {}, {}, []
        for integ in INTEGRATORS:
            res = render(scene, integ, seconds=budget if name != "pool" else budget / 2, seed=1,
                         reference=ref, interval=budget / 12)
            images[integ] = res.image
            entry = {"spp": res.spp, "paths": res.paths, "seconds": res.seconds,
                     "paths_per_second": res.paths_per_second,
                     "mean": res.image.mean((0, 1)).tolist(),
                     "black_fraction": float((res.image.amax(-1) == 0).float().mean())}
            if ref is not None:
                curves[integ] = res.curve
                entry.update(rel_mse=res.curve[-1]["rel_mse"], slope=_slope(res.curve),
                             rel_mse_x_spp=res.curve[-1]["rel_mse"] * res.spp, curve=res.curve)
            rows.append((integ, entry))
            results["scenes"].setdefault(name, {})[integ] = entry
        strip = torch.cat([images[i] for i in INTEGRATORS] + ([ref] if ref is not None else []), 1)
        write_png(out_dir / f"render_{name}.png", strip)
        if curves:
            plot_error_curves(out_dir / f"render_error_{name}.png", curves, name)
        md += [f"### {name}", ""]
        if ref is not None:
            md += [f"![error against time]({'render_error_' + name}.png)", "",
                   f"Figure: relative MSE against wall-clock seconds, log-log, for each integrator "
                   f"on `{name}` against the {meta['spp']}-spp reference; dashed lines of slope -1 "
                   "(Monte Carlo's 1/N) start at each curve's first point. A curve parallel to its "
                   "guide converges at the Monte Carlo rate; the vertical offset is the estimator's "
                   "efficiency.", "",
                   "| integrator | spp in budget | paths/s (wall) | relMSE | relMSE x spp | fitted slope |",
                   "|---|---|---|---|---|---|"]
            md += [f"| {i} | {e['spp']} | {e['paths_per_second']:.3g} | {e['rel_mse']:.3g} | "
                   f"{e['rel_mse_x_spp']:.3g} | {e['slope']:.2f} |" for i, e in rows]
        else:
            md += ["No reference: BSDF sampling must hit a 0.53-degree sun through the water "
                   "and next-event estimation is blocked by the water surface, so no unbiased "
                   "integrator converges in reasonable time; the Markov-chain integrators own "
                   "this scene. Equal-time renders:", "",
                   "| integrator | spp in budget | paths/s | mean RGB | black pixels |", "|---|---|---|---|---|"]
            md += [f"| {i} | {e['spp']} | {e['paths_per_second']:.3g} | "
                   f"{', '.join(f'{m:.3g}' for m in e['mean'])} | {e['black_fraction']:.1%} |"
                   for i, e in rows]
        md += [""] + NOTES.get(name, [])
        md += ["", f"![renders](render_{name}.png)", "",
               f"Figure: `{name}` rendered in equal time by " + ", ".join(INTEGRATORS)
               + (" and the reference (right)" if ref is not None else "") + ", tonemapped (sRGB, clamped).", ""]

    # -- throughput and pruning on the Cornell box ------------------------------
    scene = load_scene(ROOT / "configs/scenes/cornell_box.yaml")
    spp = 4 if quick else 16
    ref, _ = _reference(out_dir, "cornell_box", quick)
    tp = {"spp": spp, "load_average": __import__("os").getloadavg()[0], "threads": {}}
    same = True
    for threads in (1, 2):
        torch.set_num_threads(threads)
        render(scene, "path_mis", spp=1, seed=3)          # warm-up
        pruned = render(scene, "path_mis", spp=spp, seed=3, reference=ref, interval=1e9)
        forced = render(scene, "path_mis", spp=spp, seed=3, features=Features.everything())
        bsdf = render(scene, "path", spp=spp, seed=3)
        same = same and bool(torch.allclose(pruned.image, forced.image, rtol=1e-4, atol=1e-5))
        tp["threads"][threads] = {
            name: {"paths_per_second": r.paths_per_second, "paths_per_cpu_second": r.paths_per_cpu_second}
            for name, r in (("path_mis", pruned), ("path_mis_forced", forced), ("path", bsdf))}
        tp["rel_mse_x_spp"] = pruned.curve[-1]["rel_mse"] * spp
    t1 = tp["threads"][1]
    tp["pruning_speedup"] = t1["path_mis"]["paths_per_cpu_second"] / t1["path_mis_forced"]["paths_per_cpu_second"]
    tp["forced_equals_pruned"] = same
    results["throughput"] = tp
    md += ["### Throughput on the Cornell box", "",
           f"{spp} spp at 128 x 128, depth 8; load average {tp['load_average']:.1f} on this 2-core "
           "machine while measuring, so wall-clock rates are depressed by other jobs; paths per "
           "CPU-second (all threads counted) are the steadier figure.", "",
           "| run | threads | paths/s (wall) | paths per CPU-second |", "|---|---|---|---|"]
    for threads, runs in tp["threads"].items():
        for name, label in (("path_mis", "`path_mis`, features pruned"),
                            ("path_mis_forced", "`path_mis`, every feature forced on"),
                            ("path", "`path` (BSDF sampling only)")):
            r = runs[name]
            md.append(f"| {label} | {threads} | {r['paths_per_second']:.3g} | {r['paths_per_cpu_second']:.3g} |")
    md += ["", f"Forcing every feature on (dispatch over all material kinds, shading-normal "
           f"evaluation, sun and delta-material checks) gives the same image ({same}); pruning "
           f"to what the scene needs is {tp['pruning_speedup']:.2f}x faster per CPU-second (1 thread). "
           f"relMSE x spp of `path_mis` on the Cornell box: {tp['rel_mse_x_spp']:.3g}.", ""]
    tp["path_mis_paths_per_cpu_second"] = t1["path_mis"]["paths_per_cpu_second"]
    mitsuba = _mitsuba(spp, ref, tuple(tp["threads"]))
    if mitsuba is None:
        md += ["Mitsuba 3 is not installed here (`pip install mitsuba`, the `compare` extra): "
               "the issue's figures for this machine kind (2 threads) are 1.3 M paths/s "
               "(`scalar_rgb`), 4.1 M paths/s (`llvm_ad_rgb`) and relMSE x spp about 0.27. "
               "Against those, per CPU-second (1.3 M / 2 = 0.65 M for `scalar_rgb`), our "
               f"`path_mis` reaches {tp['path_mis_paths_per_cpu_second'] / 0.65e6:.2f} of "
               f"`scalar_rgb` (goal 0.5) and a relMSE x spp ratio of "
               f"{tp['rel_mse_x_spp'] / 0.27:.2f} (goal <= 1.2).", ""]
    else:
        results["mitsuba"] = mitsuba
        md += _mitsuba_md(tp, mitsuba)
    atomic_write_bytes(out_dir / "render.json", json.dumps(results, indent=1).encode())
    return "\n".join(md)
