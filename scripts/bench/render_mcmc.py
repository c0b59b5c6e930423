"""Benchmark section ``render_mcmc``: every integrator's error against time on four scenes.

Error against wall-clock time, one thread each, integrators in turns within
every seed (a burst of load from other jobs hits all alike), for ``path``,
``path_mis``, ``light``, ``bdpt``, the primary-sample-space chains
``pssmlt``, ``mmlt``, ``mala_pss``, ``hmc_pss`` and path-space ``mlt``, on

* the Cornell box and the spheres scene, against the committed 1024-spp
  ``path_mis`` references (``benchmarks/render_ref_<scene>.pfm``), averaged
  over pixel blocks when the benchmark renders smaller (a box-filtered pixel is
  the mean over its film area), and, on the Cornell box and the caustic scene,
  ``pssmlt_lum``: pssmlt with the chains on the luminance alone (``film_balance=False``);
* the small-light caustic scene (``configs/scenes/caustic_sphere.xml``) with
  Mitsuba 3's ``path`` in the same run (``llvm_ad_rgb`` if it runs, else
  ``scalar_rgb``; one thread; repeated renders of a few spp with new seeds,
  averaged, until the budget is spent), against a reference rendered here: two
  pixel by pixel from two unbiased estimators, light tracing where the pixel sees
  a diffuse surface directly and ``path_mis`` elsewhere, each the mean of two
  independent runs; its own relMSE is estimated as a quarter of the relMSE
  between the two (each run's error is about half of that, their mean's a
  quarter). Also reported on the pixels that see the floor
  through the glass sphere (:func:`sds_mask`: a camera ray that enters and
  leaves the sphere by refraction and then meets the floor, at all 16 points of
  a 4 x 4 grid in the pixel);
* the pool (``configs/scenes/pool.yaml``, 128 x 128), one long run per
  integrator, tracking the fraction of the floor seen through the water that is
  still black (:func:`pool_floor_mask`) and the relMSE against the final images
  of the two long Markov-chain runs (``pssmlt`` against ``mmlt``'s and the other
  way round; every other integrator against their mean).

Reported: medians over seeds with their range, CPU seconds of each run (process
time, Mitsuba's threads included), relMSE x CPU-seconds (the error per unit of
work, steadier than wall time on a shared machine), and the load average.

    python scripts/bench/render_mcmc.py --quick                 # a smoke run (runs/bench-quick/)
    python scripts/bench/render_mcmc.py --part reference --out benchmarks
    python scripts/bench/render_mcmc.py --part scenes --out benchmarks
    python scripts/bench/render_mcmc.py --part pool --out benchmarks
    python scripts/bench/render_mcmc.py --markdown-only --out benchmarks

The parts write ``render_mcmc_<part>.json`` into ``--out`` and can run side
by side (``scenes`` waits for the caustic reference); ``--markdown-only`` joins
them into ``render_mcmc.json`` and ``render_mcmc.md``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from diffusion_course.atomic import atomic_save_figure  # noqa: E402
from diffusion_course.demo.plotting import log_ticks  # noqa: E402
from diffusion_course.render.camera import PinholeCamera  # noqa: E402
from diffusion_course.render.film import get_integrator, relative_mse  # noqa: E402
from diffusion_course.render.imageio import atomic_write_bytes, read_pfm, tonemap, write_pfm  # noqa: E402
from diffusion_course.render.loader import load_scene  # noqa: E402
from diffusion_course.render.pss_kernels import MCMCOptions  # noqa: E402
from diffusion_course.render.pssmlt import render_markov  # noqa: E402
from diffusion_course.render.render import render  # noqa: E402

INTEGRATORS = ["path", "path_mis", "light", "bdpt", "pssmlt", "mmlt", "mlt", "mala_pss", "hmc_pss"]
MCMC = {"pssmlt", "mmlt", "mlt", "mala_pss", "hmc_pss", "pssmlt_lum"}
SCENES = {"cornell_box": "configs/scenes/cornell_box.yaml",
          "cornell_spheres": "configs/scenes/cornell_spheres.yaml",
          "caustic_sphere": "configs/scenes/caustic_sphere.xml"}
POOL = "configs/scenes/pool.yaml"
MITSUBA_CHUNK_SPP = 4


def _median(xs):
    xs = sorted(x for x in xs if x == x)
    if not xs:
        return math.nan
    return 0.5 * (xs[(len(xs) - 1) // 2] + xs[len(xs) // 2])


def _cpu() -> float:
    return time.process_time()


def _load() -> float:
    return os.getloadavg()[0]


def _at_resolution(scene, res: int):
    """The scene with its camera at ``res x res`` (same pose and field of view)."""
    cam = scene.camera
    if cam.width != res:
        fov = 2 * math.degrees(math.atan(float(cam.tan_x)))
        scene.camera = PinholeCamera(cam.position.tolist(), (cam.position + cam.forward).tolist(),
                                     cam.up.tolist(), fov, [res, res])
    return scene


def _block_mean(img: torch.Tensor, res: int) -> torch.Tensor:
    """``(H, W, 3)`` averaged over square blocks down to ``(res, res, 3)``."""
    f = img.shape[0] // res
    return img.reshape(res, f, res, f, 3).mean((1, 3)) if f > 1 else img


def masked_rel_mse(image: torch.Tensor, reference: torch.Tensor, mask: torch.Tensor) -> float:
    """The relMSE of ``relative_mse`` over the pixels where ``mask (H, W)`` is true."""
    ref = reference.to(image)
    e = ((image - ref) ** 2 / (ref ** 2 + 1e-2)).mean(-1)
    return float(e[mask].mean()) if mask.any() else math.nan


# -- masks from the geometry -------------------------------------------------------------

def _refract(d: torch.Tensor, n: torch.Tensor, eta: float):
    """Directions ``d (N, 3)`` refracted at normals ``n (N, 3)`` (facing ``-d``), relative index
    ``eta = n_from / n_to``; ``(wt, ok)`` with ``ok`` false on total internal reflection."""
    cos_i = -(d * n).sum(-1)
    k = 1 - eta ** 2 * (1 - cos_i ** 2)
    ok = k >= 0
    wt = eta * d + (eta * cos_i - torch.sqrt(k.clamp_min(0)))[:, None] * n
    return wt / wt.norm(dim=-1, keepdim=True), ok


def _pixel_rays(cam, sub: int = 4):
    """Camera rays through a ``sub x sub`` grid in every pixel: ``o, d (H * W * sub^2, 3)``."""
    g = (torch.arange(sub) + 0.5) / sub
    jy, jx = torch.meshgrid(g, g, indexing="ij")
    pix = torch.arange(cam.num_pixels)
    x = ((pix % cam.width)[:, None] + jx.reshape(1, -1)) / cam.width
    y = ((pix // cam.width)[:, None] + jy.reshape(1, -1)) / cam.height
    film = torch.stack([x.reshape(-1), y.reshape(-1)], -1)
    return cam.generate_ray(film)


def _hits(scene, o, d):
    t, prim = scene.geometry.intersect(o, d, scene.features.spheres)
    return t, prim >= 0, o + torch.where(prim >= 0, t, 0.0)[:, None] * d


def sds_mask(scene, centre=(0.0, -0.5, 0.0), radius=0.5, ior=1.5, floor_y=-1.0, sub: int = 4):
    """``(H, W)`` bool: pixels whose camera rays (all ``sub^2`` of them) enter the glass sphere,
    leave it by refraction, and then meet the floor (``y = floor_y``): the pixels lit only by
    specular-diffuse-specular paths (camera, glass, floor, glass, light)."""
    cam = scene.camera
    with torch.no_grad():
        o, d = _pixel_rays(cam, sub)
        c = torch.tensor(centre)
        t, hit, p = _hits(scene, o, d)
        on_sphere = hit & ((p - c).norm(dim=-1) - radius).abs().lt(1e-3)
        n = (p - c) / radius
        w1, ok1 = _refract(d, n, 1.0 / ior)
        # The second crossing of the sphere from inside: t = -2 (p - c) . w1 along w1.
        t2 = -2 * ((p - c) * w1).sum(-1)
        q = p + t2[:, None] * w1
        w2, ok2 = _refract(w1, -(q - c) / radius, ior)
        _, hit3, r = _hits(scene, q + 1e-4 * w2, w2)
        floor = hit3 & (r[:, 1] - floor_y).abs().lt(1e-3)
        ok = on_sphere & ok1 & ok2 & floor
    return ok.reshape(cam.num_pixels, sub * sub).all(-1).reshape(cam.height, cam.width)


def pool_floor_mask(scene, ior=1.33, half=1.5, floor_y=-1.0, sub: int = 4):
    """``(H, W)`` bool: pixels whose camera rays (all ``sub^2``) meet the water (``y = 0``,
    ``|x|, |z| < half``) and, refracted at the flat surface, the pool floor (``y = floor_y``):
    the pixels lit by the sun only through sun-water-floor-water-eye caustic paths."""
    cam = scene.camera
    with torch.no_grad():
        o, d = _pixel_rays(cam, sub)
        t, hit, p = _hits(scene, o, d)
        water = hit & p[:, 1].abs().lt(1e-3) & (p[:, 0].abs() < half) & (p[:, 2].abs() < half)
        n = torch.tensor([0.0, 1.0, 0.0]).expand_as(d)
        w, ok = _refract(d, n, 1.0 / ior)
        _, hit2, q = _hits(scene, p + 1e-4 * w, w)
        floor = hit2 & (q[:, 1] - floor_y).abs().lt(1e-3)
        m = water & ok & floor
    return m.reshape(cam.num_pixels, sub * sub).all(-1).reshape(cam.height, cam.width)


# -- Mitsuba ------------------------------------------------------------------------------

def _mitsuba_scene(xml: Path, res: int):
    """``(mi, drjit, scene, variant)`` for ``xml`` at ``res x res``, or ``(None, None, None, why)``."""
    os.environ.setdefault("DRJIT_LIBLLVM_PATH", "/usr/lib/x86_64-linux-gnu/libLLVM-15.so")
    try:
        import drjit as dr
        import mitsuba as mi
    except ImportError as err:
        return None, None, None, f"mitsuba not importable ({err})"
    text = xml.read_text().replace('name="width" value="128"', f'name="width" value="{res}"')
    text = text.replace('name="height" value="128"', f'name="height" value="{res}"')
    why = []
    for variant in ("llvm_ad_rgb", "scalar_rgb"):
        # A failing LLVM kernel compile can abort the process (not an exception): try each
        # variant in a child process first.
        probe = subprocess.run([sys.executable, "-c", (
            "import sys, mitsuba as mi; mi.set_variant(sys.argv[1]); "
            "mi.render(mi.load_string(sys.stdin.read()), spp=1).numpy()"), variant],
            input=text, capture_output=True, text=True, timeout=600)
        if probe.returncode != 0:
            tail = (probe.stderr.strip().splitlines() or ["no message"])[-1][:160]
            why.append(f"{variant}: the render failed (exit {probe.returncode}: {tail})")
            continue
        try:
            mi.set_variant(variant)
            sc = mi.load_string(text)
            dr.set_thread_count(1)
            mi.render(sc, spp=MITSUBA_CHUNK_SPP, seed=0).numpy()      # warm-up (kernel compile)
            return mi, dr, sc, variant + (f" ({'; '.join(why)})" if why else "")
        except Exception as err:                              # variant not built / no LLVM
            why.append(f"{variant}: {str(err).strip().splitlines()[0][:120] if str(err).strip() else repr(err)}")
    return None, None, None, "; ".join(why)


def _mitsuba_run(mi, sc, seconds: float, seed: int, reference, interval: float, mask):
    """Mitsuba ``path`` renders of ``MITSUBA_CHUNK_SPP`` spp with fresh seeds, averaged, until
    ``seconds`` pass; returns the run's entry (as the others')."""
    start, cpu0 = time.perf_counter(), _cpu()
    acc, n, k, curve, next_eval = None, 0, 0, [], interval
    while n == 0 or time.perf_counter() - start < seconds:
        img = torch.tensor(mi.render(sc, spp=MITSUBA_CHUNK_SPP, seed=10007 * seed + k).numpy())[..., :3]
        acc = img.double() if acc is None else acc + img.double()
        n += MITSUBA_CHUNK_SPP
        k += 1
        el = time.perf_counter() - start
        if el >= next_eval:
            curve.append({"seconds": el, "spp": n, "rel_mse": relative_mse((acc / k).float(), reference)})
            next_eval = el + interval
    image = (acc / k).float()
    wall, cpu = time.perf_counter() - start, _cpu() - cpu0
    curve.append({"seconds": wall, "spp": n, "rel_mse": relative_mse(image, reference)})
    return _entry(seed, image, reference, wall, cpu, curve, mask, paths=n * image.shape[0] * image.shape[1])


# -- runs ------------------------------------------------------------------------------------

def _entry(seed, image, reference, wall, cpu, curve, mask=None, paths=None, result=None):
    e = {"seed": seed, "seconds": wall, "cpu_seconds": cpu, "rel_mse": relative_mse(image, reference),
         "curve": curve, "mean": image.double().mean((0, 1)).tolist()}
    if mask is not None:
        e["rel_mse_mask"] = masked_rel_mse(image, reference, mask)
    if paths is not None:
        e["paths"] = paths
    r = result
    if r is not None and getattr(r, "bootstrap", None) is not None and r.stats is not None:
        e.update(b=r.bootstrap.b, b_se=r.bootstrap.b_se, acceptance=float(r.stats.acceptance.mean()),
                 stuck_fraction=r.stats.stuck_fraction, startup_z=r.stats.startup_z,
                 chain_steps=r.evaluations)
    elif r is not None and isinstance(getattr(r, "stats", None), dict) and "acceptance" in r.stats:
        acc = r.stats["acceptance"]           # mlt: per mutation
        e["mutation_acceptance"] = acc if isinstance(acc, dict) else float(acc)
    return e


def _render_one(scene, name, seconds, seed, reference, mask=None):
    """One equal-time run of integrator ``name`` (``pssmlt_lum``: pssmlt on the luminance)."""
    integ, opts = (("pssmlt", MCMCOptions(film_balance=False)) if name == "pssmlt_lum"
                   else (name, None))
    cpu0 = _cpu()
    r = render(scene, integ, seconds=seconds, seed=seed, reference=reference,
               interval=seconds / 8, workers=1, options=opts)
    cpu = _cpu() - cpu0
    return _entry(seed, r.image, reference, r.seconds, cpu, r.curve, mask, paths=r.paths, result=r)


def _write_json(path: Path, obj) -> None:
    atomic_write_bytes(path, json.dumps(obj, indent=1).encode())


def _settings(quick: bool, res=None, seconds=None, seeds=None, pool_seconds=None):
    s = dict(res=32, seconds=4.0, seeds=2, pool_res=32, pool_seconds=20.0, pool_mc_seconds=10.0,
             ref_seconds=30.0) if quick else dict(
        res=64, seconds=20.0, seeds=5, pool_res=128, pool_seconds=600.0, pool_mc_seconds=180.0,
        ref_seconds=420.0)
    for k, v in (("res", res), ("seconds", seconds), ("seeds", seeds), ("pool_seconds", pool_seconds)):
        if v is not None:
            s[k] = v
    return s


def direct_view_mask(scene, sub: int = 4):
    """``(H, W)`` bool: pixels whose camera rays (all ``sub^2``) first meet a diffuse,
    non-emitting surface, the pixels light tracing renders completely (it reaches the camera
    only from a diffuse vertex)."""
    cam = scene.camera
    with torch.no_grad():
        o, d = _pixel_rays(cam, sub)
        _, prim = scene.geometry.intersect(o, d, scene.features.spheres)
        hit = prim >= 0
        p = prim.clamp(min=0)
        ok = hit & ~scene.materials.delta[scene.prim_material[p]] & ~scene.lights.emits[p]
    return ok.reshape(cam.num_pixels, sub * sub).all(-1).reshape(cam.height, cam.width)


def caustic_reference(out_dir: Path, s: dict) -> None:
    """The caustic scene's reference at ``res``, made of two unbiased estimators by pixel:
    light tracing where every camera ray of the pixel first meets a diffuse surface
    (:func:`direct_view_mask`; there it converges fastest, caustic on the floor included),
    ``path_mis`` on the rest (the sphere and its outline, where light tracing is black).
    Each is the mean of two independent runs (seeds 9001, 9002; ``ref_seconds`` split as
    one third light tracing, two thirds ``path_mis``); a quarter of the relMSE between the
    two runs estimates the reference's own relMSE."""
    scene = _at_resolution(load_scene(ROOT / SCENES["caustic_sphere"]), s["res"])
    direct = direct_view_mask(scene)
    meta = {"scene": SCENES["caustic_sphere"], "runs": [], "resolution": [s["res"], s["res"]],
            "max_depth": scene.max_depth, "load_average_before": _load(),
            "how": "light tracing on pixels that see a diffuse surface directly, path_mis on the "
                   "others; each the mean of two independent runs",
            "direct_pixels": int(direct.sum())}
    halves = []
    for seed in (9001, 9002):
        parts = {}
        for name, share in (("light", 1 / 3), ("path_mis", 2 / 3)):
            r = render(scene, name, seconds=s["ref_seconds"] * share / 2, seed=seed, workers=1)
            parts[name] = r.image
            meta["runs"].append({"integrator": name, "seed": seed, "seconds": r.seconds,
                                 "cpu_seconds": r.cpu_seconds, "spp": r.spp})
            print(f"[render_mcmc] caustic reference {name} seed {seed}: {r.spp} spp", flush=True)
        halves.append(torch.where(direct[..., None], parts["light"], parts["path_mis"]))
    ref = 0.5 * (halves[0] + halves[1])
    between = relative_mse(halves[0], halves[1])
    mask = sds_mask(scene)
    m = masked_rel_mse(halves[0], halves[1], mask)
    meta.update(rel_mse_between_runs=between, rel_mse_estimate=between / 4,
                rel_mse_mask_between_runs=m, rel_mse_mask_estimate=m / 4,
                mask_pixels=int(mask.sum()), mean=ref.double().mean((0, 1)).tolist(),
                load_average_after=_load(),
                command=f"python scripts/bench/render_mcmc.py --part reference --out {out_dir}")
    write_pfm(out_dir / "render_ref_caustic_sphere.pfm", ref)
    _write_json(out_dir / "render_ref_caustic_sphere.json", meta)


def _scene_reference(name: str, res: int, out_dir: Path, wait: float = 3600.0):
    if name == "caustic_sphere":
        pfm = out_dir / "render_ref_caustic_sphere.pfm"
        t0 = time.perf_counter()
        while not (pfm.exists() and (out_dir / "render_ref_caustic_sphere.json").exists()):
            if time.perf_counter() - t0 > wait:
                raise SystemExit(f"{pfm}: no caustic reference (run --part reference first)")
            time.sleep(10)
        meta = json.loads((out_dir / "render_ref_caustic_sphere.json").read_text())
    else:
        pfm = ROOT / f"benchmarks/render_ref_{name}.pfm"
        meta = json.loads((ROOT / f"benchmarks/render_ref_{name}.json").read_text())
    return _block_mean(read_pfm(pfm), res), meta


def run_scenes(out_dir: Path, s: dict, integrators=None, scenes=None, part: str = "scenes") -> dict:
    """Every integrator (and Mitsuba on the caustic scene) on the three scenes with references
    (``scenes``: a subset of their names; ``part``: the JSON's name, ``render_mcmc_<part>.json``)."""
    torch.set_num_threads(1)
    integrators = integrators or INTEGRATORS
    chosen = {k: v for k, v in SCENES.items() if scenes is None or k in scenes}
    results = {"settings": s, "threads": 1, "load_average": [_load()], "scenes": {}}
    for name, path in chosen.items():
        scene = _at_resolution(load_scene(ROOT / path), s["res"])
        ref, meta = _scene_reference(name, s["res"], out_dir)
        names = list(integrators) + (["pssmlt_lum"] if name != "cornell_spheres" else [])
        mask = sds_mask(scene) if name == "caustic_sphere" else None
        mi = None
        entry = results["scenes"][name] = {"reference": meta, "runs": {n: [] for n in names},
                                           "refused": {}}
        if mask is not None:
            entry["mask_pixels"] = int(mask.sum())
            mi, _, msc, variant = _mitsuba_scene(ROOT / path, s["res"])
            entry["mitsuba"] = {"variant": variant if mi is not None else None,
                                "error": None if mi is not None else variant,
                                "version": getattr(mi, "__version__", None) if mi else None,
                                "chunk_spp": MITSUBA_CHUNK_SPP}
            if mi is not None:
                entry["runs"]["mitsuba_path"] = []
        for seed in range(s["seeds"]):
            for n in list(entry["runs"]):
                if n in entry["refused"]:
                    continue
                try:
                    if n == "mitsuba_path":
                        e = _mitsuba_run(mi, msc, s["seconds"], seed, ref, s["seconds"] / 8, mask)
                    else:
                        e = _render_one(scene, n, s["seconds"], seed, ref, mask)
                except ValueError as err:                 # an integrator that refuses this scene
                    entry["refused"][n] = str(err)
                    print(f"[render_mcmc] {name}/{n}: refused: {err}", flush=True)
                    continue
                e["load"] = _load()
                entry["runs"][n].append(e)
                print(f"[render_mcmc] {name}/{n} seed {seed}: relMSE {e['rel_mse']:.4g} "
                      f"({e['cpu_seconds']:.1f} CPU s, load {e['load']:.1f})", flush=True)
            _write_json(out_dir / f"render_mcmc_{part}.json", results)
    results["load_average"].append(_load())
    _write_json(out_dir / f"render_mcmc_{part}.json", results)
    return results


def run_pool(out_dir: Path, s: dict, integrators=None) -> dict:
    """One long run per integrator on the pool, the black floor and the images tracked over time."""
    torch.set_num_threads(1)
    integrators = integrators or INTEGRATORS
    scene = _at_resolution(load_scene(ROOT / POOL), s["pool_res"])
    mask = pool_floor_mask(scene)
    res = {"settings": s, "threads": 1, "load_average": [_load()], "mask_pixels": int(mask.sum()),
           "runs": {}, "refused": {}}
    images = {}
    order = [n for n in ("pssmlt", "mmlt") if n in integrators] + [
        n for n in integrators if n not in ("pssmlt", "mmlt")]
    for name in order:
        budget = s["pool_seconds"] if name in ("pssmlt", "mmlt") else (
            s["pool_seconds"] / 2 if name in MCMC else s["pool_mc_seconds"])
        interval = budget / 12
        snaps = []
        cpu0, start = _cpu(), time.perf_counter()

        def snap(img, seconds, snaps=snaps, cpu0=cpu0):
            snaps.append((seconds, _cpu() - cpu0, img.clone()))

        try:
            integ = None if name == "mlt" else get_integrator(name)
            if name == "mlt":
                r = render(scene, "mlt", seconds=budget, seed=0)       # refused on this scene today
                snap(r.image, r.seconds)
            elif integ.markov is not None:
                r = render_markov(scene, integ, seconds=budget, seed=0, interval=interval,
                                  snapshot=snap)
            else:                                               # independent passes, averaged
                acc, spp, k = None, 0, 0
                while time.perf_counter() - start < budget:
                    r = render(scene, name, seconds=min(interval, budget - (time.perf_counter() - start)),
                               seed=1000 + k, workers=1)
                    w = r.image.double() * r.spp
                    acc, spp, k = (w if acc is None else acc + w), spp + r.spp, k + 1
                    snap((acc / spp).float(), time.perf_counter() - start)
        except ValueError as err:
            res["refused"][name] = str(err)
            print(f"[render_mcmc] pool/{name}: refused: {err}", flush=True)
            continue
        images[name] = snaps[-1][2]
        res["runs"][name] = {"budget": budget, "seconds": time.perf_counter() - start,
                             "cpu_seconds": _cpu() - cpu0, "load": _load(),
                             "track": [{"seconds": t, "cpu_seconds": c,
                                        "black_floor": float((img.amax(-1)[mask] == 0).float().mean())}
                                       for t, c, img in snaps],
                             "mean": images[name].double().mean((0, 1)).tolist()}
        res["runs"][name]["_snaps"] = snaps
        print(f"[render_mcmc] pool/{name}: black floor {res['runs'][name]['track'][-1]['black_floor']:.3f}",
              flush=True)
    # relMSE over time: the two long chains against each other's final image, the rest
    # against their mean.
    finals = {n: images[n] for n in ("pssmlt", "mmlt") if n in images}
    if finals:
        mean_ref = sum(finals.values()) / len(finals)
        for name, run in res["runs"].items():
            other = {"pssmlt": "mmlt", "mmlt": "pssmlt"}.get(name)
            ref = finals[other] if other in finals else mean_ref
            run["reference"] = other if other in finals else "+".join(finals)
            for pt, (_, _, img) in zip(run["track"], run.pop("_snaps")):
                pt["rel_mse"] = relative_mse(img, ref)
        if len(finals) == 2:
            res["rel_mse_between_long_runs"] = relative_mse(finals["pssmlt"], finals["mmlt"])
    for run in res["runs"].values():
        run.pop("_snaps", None)
    res["load_average"].append(_load())
    write_pfm(out_dir / "render_mcmc_pool_pssmlt.pfm", images.get("pssmlt", torch.zeros(1, 1, 3)))
    _pool_strip(out_dir / "render_mcmc_pool.png", images, res)
    _write_json(out_dir / "render_mcmc_pool.json", res)
    return res


def profile_pssmlt(out_dir: Path, iterations: int = 24) -> dict:
    """Where a ``pssmlt`` step's CPU time goes on the Cornell box (128 x 128, default settings):
    cProfile with a process-time timer (so other jobs' load does not count), the cumulative
    time of the tracer, the proposal, the rest of the Metropolis step and the bookkeeping of
    ``run_chains`` (splats, diagnostics), and ``path_mis``'s CPU time for as many paths
    (``--part profile``)."""
    import cProfile
    import pstats

    torch.set_num_threads(1)
    scene = load_scene(ROOT / SCENES["cornell_box"])
    opts = MCMCOptions(max_iterations=iterations)
    prof = cProfile.Profile(time.process_time)
    c0 = _cpu()
    prof.enable()
    r = render(scene, "pssmlt", spp=max(1, iterations * opts.chains // scene.camera.num_pixels),
               seed=0, options=opts)
    prof.disable()
    total = _cpu() - c0
    st = pstats.Stats(prof).stats

    def cum(file, fn):
        return sum(v[3] for k, v in st.items() if k[2] == fn and k[0].endswith(file))

    chains, trace, step = cum("pssmlt.py", "run_chains"), cum("pathtracer.py", "path_trace"), \
        cum("mh.py", "_mh_step")
    boot = cum("pssmlt.py", "bootstrap")
    c1 = _cpu()
    pm = render(scene, "path_mis", spp=iterations * opts.chains // scene.camera.num_pixels, seed=0,
                workers=1)
    res = {"iterations": r.stats.iterations, "chains": opts.chains, "cpu_total": total,
           "bootstrap": boot, "run_chains": chains,
           # the bootstrap is almost all tracing: the tracer's time in the chains is the rest
           "path_trace_in_chains": trace - boot,
           "proposal": cum("pss.py", "sample"), "mh_rest": None, "bookkeeping": chains - step,
           "path_mis_cpu": _cpu() - c1, "path_mis_paths": pm.paths, "load": _load(),
           "note": "cProfile adds a few per cent to every call; the shares are what matters"}
    res["mh_rest"] = step - res["proposal"] - res["path_trace_in_chains"]
    _write_json(out_dir / "render_mcmc_profile.json", res)
    return res


# -- figures ----------------------------------------------------------------------------------

def _pool_strip(path: Path, images: dict, res: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not images:
        return
    fig, axes = plt.subplots(1, len(images), figsize=(2.4 * len(images), 2.9), squeeze=False,
                             layout="constrained")
    for ax, (name, img) in zip(axes[0], images.items()):
        run = res["runs"][name]
        ax.imshow(tonemap(img))
        ax.set_title(f"{name}\n{run['seconds']:.0f} s, floor black "
                     f"{100 * run['track'][-1]['black_floor']:.0f}%", fontsize=8)
        ax.axis("off")
    atomic_save_figure(fig, path, dpi=100)


def _scene_figure(path: Path, name: str, entry: dict) -> None:
    """relMSE against CPU seconds, every run of every integrator (thin) and seed 0 (thick)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4.2), layout="constrained")
    cmap = plt.get_cmap("tab20")
    for i, (n, runs) in enumerate(entry["runs"].items()):
        color = cmap(i % 20)
        for r in runs:
            scale = r["cpu_seconds"] / max(r["seconds"], 1e-9)     # wall -> CPU, per run
            pts = [(c["seconds"] * scale, c["rel_mse"]) for c in r["curve"] if c["rel_mse"] > 0]
            if pts:
                t, e = zip(*pts)
                ax.loglog(t, e, "-", color=color, lw=1.6 if r["seed"] == 0 else 0.5,
                          alpha=1.0 if r["seed"] == 0 else 0.4, label=n if r["seed"] == 0 else None)
    log_ticks(ax)
    ax.set(xlabel="CPU seconds (wall time x the run's CPU share)", ylabel="relative MSE",
           title=f"{name}: relMSE against CPU time")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    atomic_save_figure(fig, path, dpi=110)


def _pool_figure(path: Path, res: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4), layout="constrained")
    for i, (n, run) in enumerate(res["runs"].items()):
        t = [p["seconds"] for p in run["track"]]
        a.semilogx(t, [100 * p["black_floor"] for p in run["track"]], "o-", ms=3, label=n, color=f"C{i}")
        if "rel_mse" in run["track"][0]:
            b.loglog(t, [p["rel_mse"] for p in run["track"]], "o-", ms=3, label=n, color=f"C{i}")
    log_ticks(a)
    log_ticks(b)
    a.axhline(25, color="k", lw=0.8, ls="--")
    a.set(xlabel="wall-clock seconds", ylabel="% of the floor black", title="pool: black floor")
    b.set(xlabel="wall-clock seconds", ylabel="relative MSE", title="pool: relMSE against the long runs")
    for ax in (a, b):
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    atomic_save_figure(fig, path, dpi=110)


# -- Markdown ---------------------------------------------------------------------------------

# Readings of the run committed in benchmarks/render_mcmc.json (load average 17-27 on 2 CPUs:
# each run got about 2.5 CPU seconds of its 18 s). A new run needs new readings.
NOTES: dict = {
    "commands": "`--part scenes --seconds 18` beside `--part reference` then `--part pool`, "
                "then `--part profile`, all with `--out runs/full11`, the results copied here "
                "and this page made by `--markdown-only --out benchmarks` (about 60 minutes); "
                "two threads were not measured: at a load average of 17-27 on 2 CPUs a second "
                "thread measures the contention, not the renderer",
    "cornell_box": [
        "Reading. `pssmlt` is 5.1x `path_mis` per CPU-second, `pssmlt_lum` (the same chains on "
        "the luminance alone) 7.5x: the film-balanced target is worth 1.5x here, because a chain "
        "on the luminance spends about half its steps on the light (0.7 % of the pixels, 54 % of "
        "the image's luminance) where relMSE has nothing to gain. What is left: the bootstrap "
        "(2^17 paths, 0.9 CPU s) is a third of a 2.5-CPU-second run and is not splatted into the "
        "image; a chain's proposal costs about 1.7x a `path_mis` path in the tracer (the "
        "profile below: chain states are the bright paths, which live longer, and a batch of "
        "32768 rows pays more per-operation overhead than `path_mis`'s waves of 65536); and "
        "successive chain states are correlated. b's error (1.3 %) and start-up drift (z near 0) "
        "and stuck chains (none) are not the problem. The gradient chains pay for autograd "
        "through the tracer (MALA one backward pass per step, HMC four). `mmlt` and `mlt` are "
        "far behind at this budget (their runs had barely begun: `mlt` relMSE above 0.5)."],
    "cornell_spheres": [
        "Reading. BDPT matches `path_mis` (1.04x) and `pssmlt` is 3.2x; `mlt` returned NaN "
        "images in 3 of 5 runs in this run. The cause, since fixed: its bidirectional mutation "
        "could propose a path with two equal vertices in a row (a new vertex after a mirror lands"
        " on the light vertex that follows), whose f is 0/0, and a rejected proposal's NaN still "
        "reached the film through a zero weight. Such proposals are now invalid, non-finite "
        "proposals are rejected with f = 0, and a non-finite splat is an error "
        "(`tests/test_render_mlt_finite.py`); five 18-s runs at 64x64 after the fix are finite."],
    "caustic_sphere": [
        "Reading. The primary-sample-space chains fail on this scene: b's relative error is "
        "14 % (a few bootstrap paths reach the small light through the glass, with luminance "
        "hundreds of times b), and resampling the starts in proportion to c puts hundreds of "
        "chains on each such path, where they stay for a short run: in a separate check one "
        "floor pixel came out at 60x its light-traced value. The film-balanced target makes "
        "this worse (`pssmlt` 4.0 against `pssmlt_lum` 2.2 relMSE x CPU s): dark pixels weigh "
        "more, so a rare bright path in one draws more chains. `mmlt`'s start-up z of -8 says "
        "its chains were still drifting from their starts. Light tracing is the best estimator "
        "for every pixel that sees a diffuse surface directly (floor caustic included) but "
        "leaves the sphere black; BDPT has both and is the best on the whole image, 0.47x "
        "Mitsuba's `path` per CPU-second (its range is wide: 0.0094-0.17 against Mitsuba's "
        "0.11-0.23); on the pixels that see the floor through the sphere `path_mis` is the best "
        "(0.73x Mitsuba, BDPT 1.1x). Mitsuba's `path` (C++, `scalar_rgb`) is 1.7x as efficient "
        "as our `path_mis` (torch) on the whole image."],
    "pool": [
        "Reading. These runs got 16-83 CPU seconds each (one thread at load average 23), not "
        "the 1,200 of ten minutes on two free cores. BDPT is a Monte Carlo integrator that does "
        "cover the floor (1.9 % black after 188 s): a light subpath from the sun refracts into "
        "the water onto the floor, a camera subpath refracts onto the floor, and the two join "
        "there, diffuse to diffuse under the water; but with fireflies (relMSE 7e3 against the "
        "chains' mean). `path_mis` left 34 % black at 181 s, still falling; `path` and light "
        "tracing leave the floor black. Of the chains, `mmlt` (BDPT's techniques) covered the "
        "floor in about 200 s; `pssmlt` (camera paths only: the sun is found by a BSDF sample "
        "through the water) still had 32 % black after 600 s, and the gradient chains about "
        "90 % after 300 s. With no converged image to compare with, the relMSE column measures "
        "disagreement with the two long chains' images, which are themselves unconverged: a "
        "mostly black floor agrees with `pssmlt`'s (light tracing, the gradient chains), and "
        "the fireflies of `path`, `path_mis` and BDPT disagree with everything."],
}

def _summary(runs: list, key: str = "rel_mse") -> dict:
    """Medians and ranges over seeds of ``key`` and of ``key`` x CPU seconds (NaN runs left out)."""
    runs = [r for r in runs if r[key] == r[key]] or runs
    e = [r[key] for r in runs]
    ec = [r[key] * r["cpu_seconds"] for r in runs]
    return {"median": _median(e), "min": min(e), "max": max(e), "median_x_cpu": _median(ec),
            "min_x_cpu": min(ec), "max_x_cpu": max(ec), "cpu": _median([r["cpu_seconds"] for r in runs])}


def markdown(results: dict, out_dir: Path) -> str:
    sc, pool = results.get("scenes"), results.get("pool")
    s = (sc or pool)["settings"]
    md = ["## Rendering: every integrator, error against time (Markov chains included)", ""]
    if s.get("quick"):
        md += ["A quick run: small, few seeds, not a result.", ""]
    goals = []
    if sc:
        lb, la = sc["load_average"][0], sc["load_average"][-1]
        md += [f"Equal time: {s['seconds']:g} s of wall-clock time per run at {s['res']} x {s['res']} "
               f"(depth 8), one thread, {s['seeds']} seeds, integrators in turns within each seed; "
               f"load average {lb:.1f} at the start, {la:.1f} at the end, on this "
               f"{os.cpu_count()}-CPU machine shared with other jobs, so a run gets only part of a CPU "
               "(the CPU-seconds column). `relMSE x CPU s` (median over seeds) is the error per unit "
               "of work: for an unbiased Monte Carlo estimator relMSE falls as 1 / time, so it is "
               "about constant, and it does not depend on the share of the CPU a run got. Ratios are "
               "to `path_mis` on that column. `python scripts/bench/render_mcmc.py` (parts "
               "`reference`, `scenes`, `pool`, `profile`; see its docstring)"
               + (f"; this run: {NOTES['commands']}" if "commands" in NOTES and not s.get("quick")
                  else "") + ".", ""]
        long = results.get("scenes_long")
        blocks = [(name, entry, s, "") for name, entry in sc["scenes"].items()]
        if long:
            blocks += [(name, entry, long["settings"], "_long") for name, entry in long["scenes"].items()]
        for name, entry, s, tag in blocks:
            ref = entry["reference"]
            if tag:
                md += [f"### {name}, longer runs", "",
                       f"The same at {s['seconds']:g} s of wall-clock time per run, {s['seeds']} seeds, "
                       f"for the integrators below only; load average {long['load_average'][0]:.1f} at "
                       f"the start, {long['load_average'][-1]:.1f} at the end.", ""]
            else:
                md += [f"### {name}", ""]
            if name == "caustic_sphere":
                md += [f"Reference (rendered here, {s['res']} x {s['res']}): {ref['how']} ("
                       + ", ".join(f"{r['integrator']} seed {r['seed']} {r['spp']} spp in {r['cpu_seconds']:.0f} CPU s"
                                   for r in ref["runs"])
                       + f"); relMSE between the two {ref['rel_mse_between_runs']:.3g}, so the "
                       f"reference's own relMSE is about {ref['rel_mse_estimate']:.2g} over the image and "
                       f"{ref['rel_mse_mask_estimate']:.2g} over the {entry['mask_pixels']} pixels that see "
                       "the floor through the sphere (a quarter of the relMSE between the runs). "
                       "The `mask` column is relMSE over those pixels.", ""]
            else:
                md += [f"Reference: `benchmarks/render_ref_{name}.pfm`, {ref['spp']} spp of "
                       f"`{ref['integrator']}` at {ref['resolution'][0]} x {ref['resolution'][1]}, "
                       f"averaged over {ref['resolution'][0] // s['res']} x {ref['resolution'][0] // s['res']} "
                       "blocks (its relMSE falls by the block's pixel count).", ""]
            if entry.get("mitsuba"):
                m = entry["mitsuba"]
                md += [f"Mitsuba {m.get('version') or ''} `path` ({m['variant']}, one thread, "
                       f"renders of {m['chunk_spp']} spp with fresh seeds averaged until the budget is "
                       "spent)" if m["variant"] else f"Mitsuba unavailable: {m['error']}", ""]
            has_mask = name == "caustic_sphere"
            head = "| integrator | median relMSE (range) | relMSE x CPU s (range) | vs `path_mis` | CPU s |"
            if has_mask:
                head += " mask relMSE (range) | mask vs Mitsuba |"
            head += " acceptance | stuck | start-up z |"
            md += [head, "|" + "---|" * (head.count("|") - 1)]
            summ = {n: _summary(r) for n, r in entry["runs"].items() if r}
            base = summ.get("path_mis")
            mits = summ.get("mitsuba_path")
            mits_mask = _summary(entry["runs"]["mitsuba_path"], "rel_mse_mask") if mits else None
            for n, r in entry["runs"].items():
                if not r:
                    continue
                x = summ[n]
                row = (f"| `{n}` | {x['median']:.3g} ({x['min']:.3g}-{x['max']:.3g}) | "
                       f"{x['median_x_cpu']:.3g} ({x['min_x_cpu']:.3g}-{x['max_x_cpu']:.3g}) | "
                       f"{x['median_x_cpu'] / base['median_x_cpu']:.2f}x | {x['cpu']:.1f} |")
                if has_mask:
                    xm = _summary(r, "rel_mse_mask")
                    row += (f" {xm['median']:.3g} ({xm['min']:.3g}-{xm['max']:.3g}) | "
                            + (f"{xm['median_x_cpu'] / mits_mask['median_x_cpu']:.3g}x |" if mits else "— |"))
                if "acceptance" in r[0]:
                    row += (f" {_median([q['acceptance'] for q in r]):.2f} | "
                            + (f"{100 * _median([q['stuck_fraction'] for q in r]):.1f} % | "
                               f"{_median([q['startup_z'] for q in r]):.2f} |" if "stuck_fraction" in r[0]
                               else "— | — |"))
                else:
                    row += " — | — | — |"
                md.append(row)
            for n, why in entry.get("refused", {}).items():
                md.append(f"| `{n}` | refused: {why} |")
            nan = [n for n, r in entry["runs"].items() if any(q["rel_mse"] != q["rel_mse"] for q in r)]
            if nan:
                md += ["", "NaN: " + ", ".join(
                    f"`{n}` gave an image with NaN in {sum(q['rel_mse'] != q['rel_mse'] for q in entry['runs'][n])} "
                    f"of {len(entry['runs'][n])} runs (its medians are over the others)" for n in nan) + "."]
            md += ["", f"![relMSE against CPU time](render_mcmc_{name}{tag}.png)", "",
                   f"Figure `render_mcmc_{name}{tag}.png`: relMSE against CPU seconds (each run's wall-clock "
                   "curve scaled by its CPU share), log-log, one colour per integrator, seed 0 thick "
                   "and the other seeds thin.", ""]
            chain_b = {n: _median([q["b_se"] / q["b"] for q in r]) for n, r in entry["runs"].items()
                       if r and "b_se" in r[0]}
            if chain_b:
                md += ["Error from b: the bootstrap's relative standard error of b (median over seeds) "
                       "scales the chains' part of the image as a whole, adding about its square to "
                       "relMSE: " + ", ".join(f"`{n}` {100 * v:.2g} % (~{v * v:.1g})"
                                              for n, v in chain_b.items()) + ".", ""]
            md += NOTES.get(name + tag, [])
            if name == "cornell_box":
                worst = max((summ[n]["median_x_cpu"] / base["median_x_cpu"], n) for n in summ
                            if n in MCMC and n != "pssmlt_lum")
                goals.append((f"Cornell box ({s['seconds']:g} s runs): no MCMC integrator worse than 2x "
                              "`path_mis` (relMSE x CPU s)",
                              worst[0] <= 2.0, f"worst `{worst[1]}` {worst[0]:.2f}x; " + ", ".join(
                                  f"`{n}` {summ[n]['median_x_cpu'] / base['median_x_cpu']:.2f}x"
                                  for n in summ if n in MCMC)))
            if has_mask and mits:
                best = min((summ[n]["median_x_cpu"] / mits["median_x_cpu"], n) for n in summ
                           if n != "mitsuba_path")
                bestm = min((_summary(entry["runs"][n], "rel_mse_mask")["median_x_cpu"]
                             / mits_mask["median_x_cpu"], n) for n in summ if n != "mitsuba_path")
                goals.append(("Caustic scene, whole image <= 0.1x Mitsuba `path` (relMSE x CPU s)",
                              best[0] <= 0.1, f"best `{best[1]}` {best[0]:.3g}x"))
                goals.append(("Caustic scene, pixels seeing the floor through the sphere <= 0.5x Mitsuba",
                              bestm[0] <= 0.5, f"best `{bestm[1]}` {bestm[0]:.3g}x"))
    if pool:
        ps = pool["settings"]
        md += ["### pool", "",
               f"{ps['pool_res']} x {ps['pool_res']}, one long run per integrator on one thread "
               f"(`pssmlt` and `mmlt` {ps['pool_seconds']:.0f} s, the gradient chains half that, the "
               f"Monte Carlo integrators {ps['pool_mc_seconds']:.0f} s as independent passes averaged); "
               f"load average {pool['load_average'][0]:.1f} at the start, {pool['load_average'][-1]:.1f} "
               f"at the end. The floor mask is the {pool['mask_pixels']} pixels whose camera rays all "
               "refract at the flat water surface onto the floor; 'black' is a pixel of that mask "
               "with no energy yet. relMSE: `pssmlt` against `mmlt`'s final image and the other way "
               "round, every other integrator against their mean"
               + (f"; relMSE between the two long runs' final images "
                  f"{pool['rel_mse_between_long_runs']:.3g}." if "rel_mse_between_long_runs" in pool
                  else "."), "",
               "| integrator | seconds | CPU s | floor black at the end | relMSE at the end | "
               "floor black over time |", "|---|---|---|---|---|---|"]
        for n, run in pool["runs"].items():
            tr = run["track"]
            md.append(f"| `{n}` | {run['seconds']:.0f} | {run['cpu_seconds']:.0f} | "
                      f"{100 * tr[-1]['black_floor']:.1f} % | "
                      f"{tr[-1].get('rel_mse', math.nan):.3g} | "
                      + ", ".join(f"{p['seconds']:.0f} s: {100 * p['black_floor']:.0f} %"
                                  for p in tr[:: max(1, len(tr) // 4)]) + " |")
        for n, why in pool.get("refused", {}).items():
            md.append(f"| `{n}` | refused: {why} | | | | |")
        md += [""] + NOTES.get("pool", [])
        md += ["", "![pool](render_mcmc_pool.png)", "",
               "Figure `render_mcmc_pool.png`: the pool's final image of every integrator, "
               "tonemapped, titled with its time and black-floor share.", "",
               "![pool over time](render_mcmc_pool_time.png)", "",
               "Figure `render_mcmc_pool_time.png`: left, the share of the floor still black "
               "against wall-clock time (dashed: 25 %); right, relMSE against the long runs' "
               "final images.", ""]
        mc = [n for n in ("path", "path_mis", "light", "bdpt") if n in pool["runs"]]
        if mc:
            black = {n: pool["runs"][n]["track"][-1]["black_floor"] for n in mc}
            goals.append(("Pool: every Monte Carlo integrator leaves >= 25 % of the floor black",
                          all(v >= 0.25 for v in black.values()),
                          ", ".join(f"`{n}` {100 * v:.1f} % at {pool['runs'][n]['seconds']:.0f} s"
                                    for n, v in black.items())))
        ch = [n for n in ("pssmlt", "mmlt") if n in pool["runs"]]
        if ch:
            # Converged: the floor covered and two independent long runs agreeing.
            goals.append(("Pool: a converged image from the chains in 10 minutes",
                          all(pool["runs"][n]["track"][-1]["black_floor"] < 0.01 for n in ch)
                          and pool.get("rel_mse_between_long_runs", 1.0) < 0.05,
                          ", ".join(f"`{n}` floor black {100 * pool['runs'][n]['track'][-1]['black_floor']:.1f} % "
                                    f"after {pool['runs'][n]['seconds']:.0f} s ({pool['runs'][n]['cpu_seconds']:.0f} "
                                    "CPU s on one thread)" for n in ch)
                          + (f"; relMSE between the two {pool['rel_mse_between_long_runs']:.3g}, so no two "
                             "independent images agree yet" if "rel_mse_between_long_runs" in pool else "")))
    prof = results.get("profile")
    if prof:
        it = prof["iterations"]
        per = {k: prof[k] / it for k in ("path_trace_in_chains", "proposal", "mh_rest", "bookkeeping")}
        step = prof["run_chains"] / it
        pm = prof["path_mis_cpu"] / prof["path_mis_paths"] * prof["chains"]
        md += ["### Where a `pssmlt` step's time goes (Cornell box, 128 x 128)", "",
               f"`--part profile`: {prof['chains']} chains x {it} iterations under cProfile with a "
               f"process-time timer (load {prof['load']:.1f}; cProfile adds a few per cent per call). "
               "CPU milliseconds per iteration, i.e. per chain step of every chain:", "",
               "| part | ms per iteration | share |", "|---|---|---|"]
        for k, label in (("path_trace_in_chains", "`path_trace(u)` of the proposals"),
                         ("proposal", "Kelemen proposal (small and large steps)"),
                         ("mh_rest", "the rest of the core's MH step (accept / reject)"),
                         ("bookkeeping", "splats, MIS weights, diagnostics (`run_chains`)")):
            md.append(f"| {label} | {1000 * per[k]:.0f} | {100 * per[k] / step:.0f} % |")
        md += [f"| all of an iteration | {1000 * step:.0f} | 100 % |",
               f"| bootstrap, once per run ({prof['cpu_total'] - prof['run_chains']:.2f} s with "
               "set-up) | — | — |",
               f"| `path_mis`, as many paths as one iteration has chain steps | {1000 * pm:.0f} | — |",
               ""]
    if goals:
        md += ["### Goals", "", "| goal | met | measured |", "|---|---|---|"]
        md += [f"| {g} | {'met' if ok else 'not met'} | {why} |" for g, ok, why in goals]
        md.append("")
    return "\n".join(md)


def write_outputs(out_dir: Path) -> str:
    """Join the parts' JSON in ``out_dir`` into ``render_mcmc.json`` / ``.md`` and the figures."""
    results = {}
    for part in ("scenes", "scenes_long", "pool", "profile"):
        p = out_dir / f"render_mcmc_{part}.json"
        if p.exists():
            results[part] = json.loads(p.read_text())
    if not results:
        raise SystemExit(f"{out_dir}: no render_mcmc_scenes.json or render_mcmc_pool.json")
    for part, tag in (("scenes", ""), ("scenes_long", "_long")):
        for name, entry in results.get(part, {}).get("scenes", {}).items():
            _scene_figure(out_dir / f"render_mcmc_{name}{tag}.png", name, entry)
    if "pool" in results:
        _pool_figure(out_dir / "render_mcmc_pool_time.png", results["pool"])
    _write_json(out_dir / "render_mcmc.json", results)
    text = markdown(results, out_dir)
    atomic_write_bytes(out_dir / "render_mcmc.md", (text.strip() + "\n").encode())
    return text


def run(out_dir: Path, quick: bool = False) -> str:
    """The whole section in one process (``scripts/benchmark.py render_mcmc``)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    s = _settings(quick)
    s["quick"] = quick
    caustic_reference(out_dir, s)
    run_scenes(out_dir, s)
    run_pool(out_dir, s)
    profile_pssmlt(out_dir)
    return write_outputs(out_dir)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="small and short, into runs/bench-quick")
    ap.add_argument("--part", choices=["reference", "scenes", "pool", "profile", "all"], default="all")
    ap.add_argument("--res", type=int, default=None, help="resolution of the three reference scenes")
    ap.add_argument("--seconds", type=float, default=None, help="budget per run")
    ap.add_argument("--seeds", type=int, default=None)
    ap.add_argument("--pool-seconds", type=float, default=None, help="the long pool runs' budget")
    ap.add_argument("--integrators", default=None, help="comma-separated subset")
    ap.add_argument("--scenes", default=None, help="comma-separated subset of the reference scenes")
    ap.add_argument("--long", action="store_true",
                    help="write the scenes part as render_mcmc_scenes_long.json (a second, longer run)")
    ap.add_argument("--out", type=Path, default=ROOT / "runs/bench-quick")
    ap.add_argument("--markdown-only", action="store_true",
                    help="join the parts' JSON already in --out into render_mcmc.md / .json")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    if args.quick and args.out.resolve() == (ROOT / "benchmarks").resolve():
        ap.error("--quick results never go to benchmarks/")
    if not args.markdown_only:
        st = _settings(args.quick, args.res, args.seconds, args.seeds, args.pool_seconds)
        st["quick"] = args.quick
        integ = args.integrators.split(",") if args.integrators else None
        if args.part in ("reference", "all"):
            caustic_reference(args.out, st)
        if args.part in ("scenes", "all"):
            run_scenes(args.out, st, integ, args.scenes.split(",") if args.scenes else None,
                       "scenes_long" if args.long else "scenes")
        if args.part in ("pool", "all"):
            run_pool(args.out, st, integ)
        if args.part in ("profile", "all"):
            profile_pssmlt(args.out)
    print(write_outputs(args.out))
