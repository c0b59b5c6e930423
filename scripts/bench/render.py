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
import os
import sys
import time
from pathlib import Path

import torch

from diffusion_course.atomic import atomic_save_figure
from diffusion_course.demo.plotting import log_ticks
from diffusion_course.render.imageio import atomic_write_bytes, read_pfm, tonemap, write_pfm
from diffusion_course.render.loader import load_scene
from diffusion_course.render.render import render
from diffusion_course.render.scene import Features

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _render_mitsuba as mitsuba_cmp  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
SCENES = ["cornell_box", "cornell_spheres", "pool"]
INTEGRATORS = ["path", "path_mis", "light"]
REFERENCE_SPP = 1024
NOTES = {
    "cornell_box": [
        "All three unbiased estimators converge at about the Monte Carlo rate; NEE + MIS and "
        "light tracing have relMSE x spp about 80x below BSDF sampling alone (the light is "
        "small). The reference's own relMSE is about 0.27 / 1024 = 2.6e-4, a floor the two "
        "good estimators approach within the budget: it flattens their last points (fitted "
        "slopes above -1) and adds about 2.6e-4 x spp to their final relMSE x spp. Their own "
        "relMSE x spp is the 16-spp figure of the throughput section below (0.27)."],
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


def _other_load(seconds: float = 2.0) -> float:
    """CPUs kept busy by other jobs while this process sleeps ``seconds`` (from ``/proc/stat``).

    The load average counts this benchmark's own work too; for deciding whether
    a 2-thread measurement can mean anything, what matters is what the others
    use right now. Falls back to the 1-minute load average where ``/proc`` is absent.
    """
    def sample():
        with open("/proc/stat") as f:
            v = [float(x) for x in f.readline().split()[1:]]
        return sum(v), v[3] + (v[4] if len(v) > 4 else 0.0)      # total, idle + iowait
    try:
        t0, i0 = sample()
        time.sleep(seconds)
        t1, i1 = sample()
    except OSError:
        return os.getloadavg()[0]
    return (1.0 - (i1 - i0) / max(t1 - t0, 1e-9)) * (os.cpu_count() or 1)


def _busy_reason(threads: int) -> str | None:
    """Why a ``threads``-thread measurement cannot run now, or ``None`` if it can: 1 thread
    always can; more only when other jobs leave the machine nearly idle (under 0.5 CPUs
    busy, load average < 1 not counting this process)."""
    if threads == 1:
        return None
    load, busy = os.getloadavg()[0], _other_load()
    if busy < 0.5 and load - 1.0 < 1.0:
        return None
    return (f"other jobs kept {busy:.1f} CPUs busy (load average {load:.1f}) on this "
            f"{os.cpu_count()}-CPU machine")


def _median(xs):
    xs = sorted(xs)
    return 0.5 * (xs[(len(xs) - 1) // 2] + xs[len(xs) // 2])


def _mitsuba(spp: int, ref, reps: int = 5):
    """Mitsuba 3 beside ours on the Cornell box and the caustic scene (``_render_mitsuba.py``),
    with the goals stated; ``(None, [])`` when mitsuba is not importable."""
    m = mitsuba_cmp.compare(spp, reps=reps, refs={"cornell_box": ref})
    if m is None:
        return None, []
    return m, mitsuba_cmp.markdown(m) + _goals(m)


def _goals(m) -> list[str]:
    """Each throughput goal, met or not, with the measured number."""
    def best(scene):
        """Ours eager or compiled, whichever has the higher median rate on ``scene``."""
        res = m["scenes"][scene]
        return max(("ours", "ours_compiled"), key=lambda k: _median(res[k]["cpu_rates"]))

    def ratio(scene, variant):
        res = m["scenes"][scene]
        if "error" in res.get(variant, {"error": ""}):
            return float("nan"), (float("nan"),) * 2
        r = [a / b for a, b in zip(res[best(scene)]["cpu_rates"], res[variant]["cpu_rates"])]
        return _median(r), (min(r), max(r))
    md = ["Goals (1 thread, per CPU-second, ours in its faster setting on each scene, median "
          "round and range):", ""]
    for scene in mitsuba_cmp.SCENES:
        label = {"ours": "eager", "ours_compiled": "compiled searches"}[best(scene)]
        for variant, goal in (("scalar_rgb", 1.0), ("llvm_ad_rgb", 0.4)):
            r, (lo, hi) = ratio(scene, variant)
            md.append(f"- {scene}: ours ({label}) / `{variant}` >= {goal}: "
                      f"{'met' if r >= goal else 'not met'} ({r:.2f}, rounds {lo:.2f}-{hi:.2f}).")
    for scene in mitsuba_cmp.SCENES:
        rows = m["threads"][scene]
        r = _median([a / b for a, b in zip(rows[2]["wall_rates"], rows[1]["wall_rates"])])
        md.append(f"- {scene}: 2 workers >= 1.7x 1 worker (wall-clock): "
                  f"{'met' if r >= 1.7 else 'not met'} ({r:.2f}, load average "
                  f"{m['threads']['load_average_before']:.1f}-{m['threads']['load_average_after']:.1f}).")
    return md + ["", *WHY, ""]


# Why the goals fall where they do (from profiles of a wave; the measured numbers are above).
WHY = [
    "Where the time goes. On the Cornell box (6 rectangles and 2 boxes, paths of up to 8 "
    "segments in a closed room) half of an eager wave is the dense ray search, which the "
    "compiled kernels cut to about a third; the rest is shading, light sampling and shadow "
    "rays over rows that stay alive. The caustic scene has 4 primitives, so its search is "
    "cheap and compiling it gains nothing; most paths leave the open scene after one or two "
    "bounces, and what is left is a fixed cost per bounce: about 40 torch operations each "
    "over the surviving rows (the material dispatch between the diffuse floor and the glass, "
    "frames, light sampling), plus the primary samples of every vertex drawn for all paths of "
    "the wave (about 14% of its time), which keeps every path's numbers fixed so that two "
    "scenes rendered with one seed share them path by path. Dropping missed rays right after "
    "the intersection and drawing samples block by block made the caustic scene about 1.4x "
    "faster per CPU-second and the Cornell box 1.15x (eager, alternating in one process against "
    "the wavefront without them); Mitsuba's CPU variants follow each path to its end in compiled code "
    "and pay nothing per bounce for paths that ended. The 2-worker rows need an idle second "
    "core: with other jobs keeping both CPUs busy (the load average above), a second worker "
    "competes with them for the same cores, and the wall-clock rate stayed near one worker's "
    "instead of doubling. A ratio near a goal with rounds on both sides of it (the ranges "
    "above) is at the threshold, not past it: at this load a round's ratio moves by 10-30%.",
]


def run_only_mitsuba(out_dir: Path = ROOT / "benchmarks", reps: int = 5) -> None:
    """Re-measure only the side-by-side Mitsuba comparison (``reps`` rounds) and merge it into
    the saved ``render.json`` / ``render.md`` (the rest of the section is left as it was)."""
    ref, _ = _reference(out_dir, "cornell_box", quick=False)
    mitsuba, mitsuba_md = _mitsuba(16, ref, reps)
    if mitsuba is None:
        raise SystemExit("mitsuba is not importable")
    results = json.loads((out_dir / "render.json").read_text())
    results["mitsuba"] = mitsuba
    atomic_write_bytes(out_dir / "render.json", json.dumps(results, indent=1).encode())
    md = (out_dir / "render.md").read_text()
    for marker in ("#### Against Mitsuba 3", "Mitsuba 3 is not installed here"):
        if marker in md:
            md = md[:md.index(marker)].rstrip() + "\n"
            break
    tail = "\n".join(mitsuba_md + _scaling_md(out_dir)).strip()
    atomic_write_bytes(out_dir / "render.md", (md + "\n" + tail + "\n").encode())


def run_only_threads(out_dir: Path = ROOT / "benchmarks", reps: int = 3) -> None:
    """Re-measure only the thread-scaling rows of the Mitsuba comparison (``reps`` rounds) and
    merge them into the saved ``render.json`` / ``render.md``."""
    results = json.loads((out_dir / "render.json").read_text())
    m = results["mitsuba"]
    m["threads"] = mitsuba_cmp._threads(reps, m["spp"])
    atomic_write_bytes(out_dir / "render.json", json.dumps(results, indent=1).encode())
    md = (out_dir / "render.md").read_text()
    md = md[:md.index("#### Against Mitsuba 3")].rstrip() + "\n"
    tail = "\n".join(mitsuba_cmp.markdown(m) + _goals(m) + _scaling_md(out_dir)).strip()
    atomic_write_bytes(out_dir / "render.md", (md + "\n" + tail + "\n").encode())


def _labelled_strip(path: Path, images: dict, title: str) -> None:
    """Renders side by side, each panel named (integrator, spp, seconds), tonemapped."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(images), figsize=(2.8 * len(images), 3.3), layout="constrained",
                             squeeze=False)
    for ax, (label, img) in zip(axes[0], images.items()):
        ax.imshow(tonemap(img))
        ax.set_title(label, fontsize=9)
        ax.axis("off")
    fig.suptitle(title)
    atomic_save_figure(fig, path, dpi=110)


def _error_figure(path: Path, curves: dict, title: str) -> None:
    """Relative MSE against seconds, log-log, with slope -1 guides from each first point."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4), layout="constrained")
    for label, curve in curves.items():
        pts = [(c["seconds"], c["rel_mse"]) for c in curve if c["rel_mse"] > 0]
        if pts:
            t, e = zip(*pts)
            line, = ax.loglog(t, e, "o-", ms=3, label=label)
            ax.loglog([t[0], t[-1]], [e[0], e[0] * t[0] / t[-1]], "--", color=line.get_color(),
                      alpha=0.5, lw=1)
    log_ticks(ax)  # labelled ticks even where the curves span less than two decades
    ax.set(xlabel="wall-clock seconds", ylabel="relative MSE", title=f"{title} (dashed: slope -1)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    atomic_save_figure(fig, path, dpi=110)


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
        panels = {f"{i}\n{e['spp']} spp, {e['seconds']:.1f} s": images[i] for i, e in rows}
        if ref is not None:
            panels[f"reference\n{meta['spp']} spp path_mis"] = ref
        _labelled_strip(out_dir / f"render_{name}.png", panels, f"{name}, equal time")
        if curves:
            _error_figure(out_dir / f"render_error_{name}.png", curves, name)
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
    tp = {"spp": spp, "load_average": os.getloadavg()[0], "threads": {}, "skipped": {},
          "rounds": 3, "statistic": "best of the rounds"}
    same = True
    for threads in (1, 2):
        if (reason := _busy_reason(threads)) is not None:
            tp["skipped"][threads] = reason
            continue
        torch.set_num_threads(threads)
        render(scene, "path_mis", spp=1, seed=3, workers=threads)          # warm-up
        best = {}
        for _ in range(tp["rounds"]):     # in turns, so a burst of load hits all three alike
            pruned = render(scene, "path_mis", spp=spp, seed=3, reference=ref, interval=1e9,
                            workers=threads)
            forced = render(scene, "path_mis", spp=spp, seed=3, features=Features.everything(),
                            workers=threads)
            bsdf = render(scene, "path", spp=spp, seed=3, workers=threads)
            same = same and bool(torch.allclose(pruned.image, forced.image, rtol=1e-4, atol=1e-5))
            for name, r in (("path_mis", pruned), ("path_mis_forced", forced), ("path", bsdf)):
                b = best.setdefault(name, {"paths_per_second": 0.0, "paths_per_cpu_second": 0.0})
                b["paths_per_second"] = max(b["paths_per_second"], r.paths_per_second)
                b["paths_per_cpu_second"] = max(b["paths_per_cpu_second"], r.paths_per_cpu_second)
        tp["threads"][threads] = best
        tp["rel_mse_x_spp"] = pruned.curve[-1]["rel_mse"] * spp
    torch.set_num_threads(1)
    t1 = tp["threads"][1]
    tp["pruning_speedup"] = t1["path_mis"]["paths_per_cpu_second"] / t1["path_mis_forced"]["paths_per_cpu_second"]
    tp["forced_equals_pruned"] = same
    results["throughput"] = tp
    md += ["### Throughput on the Cornell box", "",
           f"{spp} spp at 128 x 128, depth 8, best of {tp['rounds']} rounds taken in turns; load "
           f"average {tp['load_average']:.1f} on this {os.cpu_count()}-CPU machine while measuring "
           "(this benchmark counts 1), so wall-clock rates may be depressed by other jobs; paths "
           "per CPU-second (all workers counted, forked ones included) are the steadier figure.", "",
           "| run | threads | paths/s (wall) | paths per CPU-second |", "|---|---|---|---|"]
    for threads, runs in tp["threads"].items():
        for name, label in (("path_mis", "`path_mis`, features pruned"),
                            ("path_mis_forced", "`path_mis`, every feature forced on"),
                            ("path", "`path` (BSDF sampling only)")):
            r = runs[name]
            md.append(f"| {label} | {threads} | {r['paths_per_second']:.3g} | {r['paths_per_cpu_second']:.3g} |")
    for threads, why in tp["skipped"].items():
        md += ["", f"The {threads}-thread rows were skipped: {why}, and {threads} threads need the "
               "machine to themselves (a job on a core slows whatever shares it)."]
    if 2 in tp["threads"]:
        md += ["", "With 2 threads, `render(..., workers=2)`: the caller and one forked process "
               "render whole waves (`diffusion_course/render/waves.py`), "
               f"{tp['threads'][2]['path_mis']['paths_per_second'] / t1['path_mis']['paths_per_second']:.2f}x "
               "the 1-thread wall-clock rate of `path_mis` here."]
    md += ["", f"Forcing every feature on (dispatch over all material kinds, shading-normal "
           f"evaluation, sun and delta-material checks) gives the same image ({same}); pruning "
           f"to what the scene needs is {tp['pruning_speedup']:.2f}x faster per CPU-second (1 thread). "
           f"relMSE x spp of `path_mis` on the Cornell box: {tp['rel_mse_x_spp']:.3g}.", ""]
    tp["path_mis_paths_per_cpu_second"] = t1["path_mis"]["paths_per_cpu_second"]
    mitsuba, mitsuba_md = _mitsuba(16, ref) if not quick else (None, [])
    if mitsuba is None:
        md += ["Mitsuba 3 is not installed here (`pip install mitsuba`, the `compare` extra), "
               "or this was a quick run: the side-by-side comparison was skipped.", ""]
    else:
        results["mitsuba"] = mitsuba
        md += mitsuba_md
    md += _scaling_md(out_dir)
    atomic_write_bytes(out_dir / "render.json", json.dumps(results, indent=1).encode())
    return "\n".join(md)


def _scaling_md(out_dir: Path) -> list[str]:
    """The primitive-count scaling figure of the ``render_scaling`` section, with its numbers."""
    path = out_dir / "render_scaling.json"
    if not path.exists():
        return []
    sc = json.loads(path.read_text())
    md = ["#### Throughput against the primitive count", "",
          "![paths per CPU-second against triangles](render_scaling.png)", "",
          f"Figure (from `python scripts/benchmark.py render_scaling`, section below): paths per "
          f"CPU-second of `path_mis` against the triangle count of a UV-sphere mesh over a floor "
          f"under a rectangle light ({sc['resolution']} x {sc['resolution']}, {sc['spp']} spp, "
          f"depth {sc['max_depth']}, one thread; load average {sc['load_average_before']:.1f} to "
          f"{sc['load_average_after']:.1f}), log-log: ours with the scene's own choice of search "
          "(dense up to 128 free planar primitives, the BVH above), the dense test and the BVH "
          "forced where they finish, and Mitsuba 3 (`scalar_rgb`, `llvm_ad_rgb`, one thread) on "
          "the same meshes. Ours over `scalar_rgb`, per CPU-second:", ""]
    rows = [r for r in sc["rows"] if "mitsuba" in r]
    if rows:
        md.append(", ".join(f"{r['triangles']} triangles {r['auto']['paths_per_cpu_second'] / r['mitsuba']['paths_per_cpu_second']:.2f}"
                            for r in rows) + ".")
        big = [r for r in rows if r["uses_bvh"]]
        if len(big) > 1:
            def fall(key):
                return big[0][key]["paths_per_cpu_second"] / big[-1][key]["paths_per_cpu_second"]
            md += ["", "Our BVH is traversed in batched torch operations, a few per level over "
                   "the ray-node pairs still open, against Mitsuba's compiled traversal: a constant "
                   "factor, for the rate falls with the mesh's size at about the same pace on both "
                   f"sides (from {big[0]['triangles']} to {big[-1]['triangles']} triangles ours "
                   f"by {fall('auto'):.2f}x, `scalar_rgb` by {fall('mitsuba'):.2f}x). The image means "
                   "of the two, ours over Mitsuba's: "
                   + ", ".join(f"{r['auto']['image_mean'] / r['mitsuba']['image_mean']:.3f}"
                               for r in rows)
                   + f" ({', '.join(str(r['triangles']) for r in rows)} triangles)."]
    else:
        md.append("(Mitsuba was not installed for that run.)")
    return md + [""]


if __name__ == "__main__":
    # ``python scripts/bench/render.py --only-mitsuba [REPS]``: just the Mitsuba comparison,
    # merged in; ``--only-threads [REPS]``: just its thread-scaling rows (for a quiet moment).
    if sys.argv[1:2] not in (["--only-mitsuba"], ["--only-threads"]) or len(sys.argv) > 3:
        raise SystemExit("usage: python scripts/bench/render.py --only-mitsuba|--only-threads "
                         "[REPS] (the full section: python scripts/benchmark.py render)")
    reps = int(sys.argv[2]) if len(sys.argv) == 3 else None
    if sys.argv[1] == "--only-mitsuba":
        run_only_mitsuba(reps=reps or 5)
    else:
        run_only_threads(reps=reps or 3)
