"""Benchmark section ``render_scaling``: paths per second against the primitive count.

A UV-sphere triangle mesh of 20 to 100k triangles over a floor under a
rectangle light, rendered with ``path_mis`` (64 x 64, depth 4) at one worker:
paths per CPU-second with the scene's own choice (the dense test up to
``BVH_MIN_PRIMITIVES`` free planar primitives, the BVH above) and with the
dense test forced where it finishes in reasonable time, the BVH's build time
apart, and Mitsuba 3 (``scalar_rgb`` and ``llvm_ad_rgb``, one thread, the same
scene built with ``mitsuba.load_dict``) on the same meshes when it is installed,
with the image means of both as a check that the scenes agree.
Each figure is the median of ``reps`` runs taken in turns, with the load
average recorded beside it.

    python scripts/bench/render_scaling.py [--quick] [--out runs/bench-quick]

Run alone it writes to ``runs/bench-quick`` (a scratch folder); ``scripts/benchmark.py
render_scaling`` writes the committed figures into ``benchmarks/``.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from diffusion_course.render.geometry import BVH_MIN_PRIMITIVES
from diffusion_course.render.imageio import atomic_write_bytes
from diffusion_course.render.loader import scene_from_dict
from diffusion_course.render.render import render

ROOT = Path(__file__).resolve().parents[2]
MITSUBA = {"mitsuba": "scalar_rgb", "mitsuba_llvm": "llvm_ad_rgb"}   # result key: variant


def uv_sphere(nu: int, nv: int, r: float = 0.6, y: float = -0.2):
    """Vertices ``(V, 3)`` and outward-wound triangles ``(2 nu (nv - 1), 3)``."""
    th = np.linspace(0, np.pi, nv + 1)
    ph = np.linspace(0, 2 * np.pi, nu + 1)[:-1]
    tt, pp = np.meshgrid(th, ph, indexing="ij")
    v = np.stack([np.sin(tt) * np.cos(pp), np.cos(tt), np.sin(tt) * np.sin(pp)], -1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(nv), np.arange(nu), indexing="ij")
    a, b = i * nu + j, i * nu + (j + 1) % nu
    faces = np.concatenate([np.stack([a, b, a + nu], -1)[1:].reshape(-1, 3),
                            np.stack([b, b + nu, a + nu], -1)[:-1].reshape(-1, 3)])
    return v * r + np.array([0.0, y, 0.0]), faces


def write_ply(path: Path, v, f):
    rec = np.zeros(len(f), np.dtype([("k", "u1"), ("i", "<i4", (3,))]))
    rec["k"], rec["i"] = 3, f
    header = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(v)}\nproperty float x\n"
              f"property float y\nproperty float z\nelement face {len(f)}\n"
              "property list uchar int vertex_indices\nend_header\n")
    atomic_write_bytes(path, header.encode() + v.astype("<f4").tobytes() + rec.tobytes())


def scene_dict(ply: Path, res: int) -> dict:
    return {"camera": {"position": [0, 0.6, 3.2], "target": [0, -0.2, 0], "fov": 40,
                       "resolution": [res, res]},
            "materials": {"w": {"type": "diffuse", "reflectance": 0.7}},
            "shapes": [{"type": "rectangle", "material": "w", "emission": 8.0,
                        "to_world": [{"translate": [0, 1.5, 0]},
                                     {"rotate": {"axis": [1, 0, 0], "angle": 90}}, {"scale": 0.5}]},
                       {"type": "rectangle", "material": "w",
                        "to_world": [{"translate": [0, -0.8, 0]},
                                     {"rotate": {"axis": [1, 0, 0], "angle": -90}}, {"scale": 3}]},
                       {"type": "ply", "filename": str(ply), "material": "w"}],
            "render": {"max_depth": 4, "rr_depth": 4}}


def _ours(scene, spp, seed=0):
    res = render(scene, "path_mis", spp=spp, seed=seed, workers=1)
    return (res.paths / max(res.cpu_seconds, 1e-9), res.paths / res.seconds,
            float(res.image.double().mean()))


def _mitsuba_scene(ply: Path, res: int, variant: str, spp: int):
    """``(mitsuba, scene, variant)`` for the same scene in Mitsuba 3, rendered once (the
    LLVM variant compiles its kernels then); None where that variant cannot run."""
    try:
        import mitsuba as mi
        mi.set_variant(variant)
    except (ImportError, AttributeError, ValueError):
        return None
    t = mi.ScalarTransform4f
    white = {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.7] * 3}}
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "path", "max_depth": 4, "rr_depth": 4},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": t().look_at(origin=[0, 0.6, 3.2], target=[0, -0.2, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": res, "height": res,
                            "rfilter": {"type": "box"}}},
        "light": {"type": "rectangle", "bsdf": white,
                  "to_world": t().translate([0, 1.5, 0]).rotate([1, 0, 0], 90).scale(0.5),
                  "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [8.0] * 3}}},
        "floor": {"type": "rectangle", "bsdf": white,
                  "to_world": t().translate([0, -0.8, 0]).rotate([1, 0, 0], -90).scale(3)},
        "mesh": {"type": "ply", "filename": str(ply), "bsdf": white}})
    try:
        for seed in (0, 1):
            mi.render(scene, spp=spp, seed=seed).numpy()
    except Exception:                              # e.g. no usable libLLVM
        return None
    return mi, scene, variant


def _theirs(ms, spp, res, seed=0):
    mi, scene, variant = ms
    import drjit as dr
    mi.set_variant(variant)
    dr.set_thread_count(1)
    start, cpu = time.perf_counter(), time.process_time()
    img = mi.render(scene, spp=spp, seed=seed).numpy()          # (.numpy() waits for the kernels)
    paths = spp * res * res
    return (paths / max(time.process_time() - cpu, 1e-9), paths / (time.perf_counter() - start),
            float(img[..., :3].mean()))


def run(out_dir: Path, quick: bool = False) -> str:
    """Measure; write ``render_scaling.json`` into ``out_dir``; return the Markdown."""
    torch.set_num_threads(1)
    res, spp, reps = (32, 2, 2) if quick else (64, 4, 5)
    sizes = [(2, 6), (10, 6), (25, 21), (50, 51), (120, 42), (250, 101)] if not quick else \
        [(2, 6), (25, 21), (120, 42)]
    if not quick:
        sizes.append((500, 101))
    tmp = tempfile.TemporaryDirectory()              # the meshes are inputs, not results
    work = Path(tmp.name)
    rows, load_before = [], os.getloadavg()[0]
    for nu, nv in sizes:
        v, f = uv_sphere(nu, nv)
        ply = work / f"sphere_{len(f)}.ply"
        write_ply(ply, v, f)
        t0 = time.perf_counter()
        scene = scene_from_dict(scene_dict(ply, res))
        load_s = time.perf_counter() - t0
        row = {"triangles": int(len(f)), "primitives": scene.geometry.num_primitives,
               "uses_bvh": scene.geometry._bvh is not None, "load_seconds": load_s}
        dense = None
        if len(f) <= 2000:
            dense = copy.copy(scene)
            dense.geometry = _with_accel(scene.geometry, "dense")
        bvh = None
        if not row["uses_bvh"]:
            bvh = copy.copy(scene)
            bvh.geometry = _with_accel(scene.geometry, "bvh")
        ms = {key: _mitsuba_scene(ply, res, variant, spp) for key, variant in MITSUBA.items()}
        got = {"auto": [], "dense": [], "bvh": [], **{key: [] for key in MITSUBA}}
        for k in range(reps):          # in turns, so a burst of load hits every variant alike
            got["auto"].append(_ours(scene, spp, k))
            if dense is not None:
                got["dense"].append(_ours(dense, spp, k))
            if bvh is not None:
                got["bvh"].append(_ours(bvh, spp, k))
            for key, m in ms.items():
                if m is not None:
                    got[key].append(_theirs(m, spp, res, k))
        for key, vals in got.items():
            if vals:
                per_cpu = [x[0] for x in vals]
                row[key] = {"paths_per_cpu_second": statistics.median(per_cpu),
                            "spread": [min(per_cpu), max(per_cpu)],
                            "paths_per_second": statistics.median(x[1] for x in vals),
                            "image_mean": statistics.fmean(x[2] for x in vals)}
        rows.append(row)
        print(json.dumps(row), flush=True)
    tmp.cleanup()
    out = {"resolution": res, "spp": spp, "reps": reps, "max_depth": 4,
           "bvh_min_primitives": BVH_MIN_PRIMITIVES, "load_average_before": load_before,
           "load_average_after": os.getloadavg()[0], "cpus": os.cpu_count(), "rows": rows}
    atomic_write_bytes(out_dir / "render_scaling.json", json.dumps(out, indent=1).encode())
    plot(out, out_dir / "render_scaling.png")
    return _markdown(out)


def plot(out, path: Path) -> None:
    """Paths per CPU-second against triangles, log-log, one line per variant."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from diffusion_course.atomic import atomic_save_figure
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    for key, label in (("auto", "ours (scene's choice)"), ("dense", "ours, dense forced"),
                       ("bvh", "ours, BVH forced"), ("mitsuba", "Mitsuba 3 scalar_rgb"),
                       ("mitsuba_llvm", "Mitsuba 3 llvm_ad_rgb")):
        pts = [(r["triangles"], r[key]["paths_per_cpu_second"]) for r in out["rows"] if key in r]
        if pts:
            ax.loglog(*zip(*pts), "o-", label=label)
    ax.set_xlabel("triangles")
    ax.set_ylabel("paths per CPU-second")
    ax.set_title(f"path_mis, 1 worker (load average {out['load_average_before']:.0f} "
                 f"on {out['cpus']} CPUs)", fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    atomic_save_figure(fig, path, dpi=120, bbox_inches="tight")


def _with_accel(geometry, accel):
    return dataclasses.replace(geometry, accel=accel)


def _markdown(out) -> str:
    def cell(row, key):
        return f"{row[key]['paths_per_cpu_second']:.3g}" if key in row else "—"
    lines = ["## Rendering: throughput against the primitive count", "",
             f"`path_mis` on a UV-sphere mesh over a floor under a rectangle light, "
             f"{out['resolution']} x {out['resolution']}, {out['spp']} spp, depth 4, one worker; "
             f"paths per CPU-second, median of {out['reps']} runs in turns. Load average "
             f"{out['load_average_before']:.1f} before, {out['load_average_after']:.1f} after, on "
             f"{out['cpus']} CPUs. `auto` is the scene's own choice (the BVH beyond "
             f"{out['bvh_min_primitives']} free planar primitives).", "",
             "![paths per CPU-second against triangles](render_scaling.png)", "",
             "| triangles | auto | dense | BVH forced | Mitsuba 3 scalar_rgb | Mitsuba 3 llvm_ad_rgb | "
             "auto / scalar_rgb | image mean, ours / scalar_rgb | load + BVH build (s) |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in out["rows"]:
        rel = mean = "—"
        if "mitsuba" in r:
            rel = f"{r['auto']['paths_per_cpu_second'] / r['mitsuba']['paths_per_cpu_second']:.2f}"
            mean = f"{r['auto']['image_mean'] / r['mitsuba']['image_mean']:.3f}"
        lines.append(f"| {r['triangles']} | {cell(r, 'auto')}{' (BVH)' if r['uses_bvh'] else ''} | "
                     f"{cell(r, 'dense')} | {cell(r, 'bvh')} | {cell(r, 'mitsuba')} | "
                     f"{cell(r, 'mitsuba_llvm')} | {rel} | {mean} | {r['load_seconds']:.2f} |")
    if not any("mitsuba" in r for r in out["rows"]):
        lines += ["", "Mitsuba 3 was not installed for this run (`pip install -e .[compare]`): "
                  "its column is empty."]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", type=Path, default=ROOT / "runs" / "bench-quick")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    md = run(args.out, quick=args.quick)
    atomic_write_bytes(args.out / "render_scaling.md", md.encode())
    print(md)
