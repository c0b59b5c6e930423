"""Report chapters of the course's rendering part: path space, MIS, the limits of path
sampling (course Sections 3.1-3.3; Metropolis light transport, 3.4, is ``rendering_mlt.py``).

Everything is rendered by ``diffusion_course.render``; integrators are taken
by name from its registry (``render.INTEGRATORS``, path-space ``mlt`` included), so an
integrator registered later appears in Fig. 6 without a change.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import torch

from ..atomic import atomic_write_text
from ..render import INTEGRATORS, Path as LightPath, load_scene, render
from ..render.camera import PinholeCamera
from ..render.imageio import read_pfm, tonemap
from ..render.path_space import measurement_contribution, path_mis_weights, technique_pdfs
from ..render.sampling import coordinate_frame, square_to_cosine_hemisphere, to_world
from .plotting import figure, log_ticks
from .results import ChapterResult, Measure, Table

__all__ = ["path_space", "mis", "path_limits", "markov_settings"]

ROOT = Path(__file__).resolve().parents[2]
SCENES = ROOT / "configs" / "scenes"


def _scene(name: str, res: int | None = None):
    scene = load_scene(SCENES / f"{name}.yaml")
    if res is not None:
        cam = scene.camera
        scene.camera = PinholeCamera(cam.position.tolist(), (cam.position + cam.forward).tolist(),
                                     cam.up.tolist(), math.degrees(2 * math.atan(cam.tan_x)),
                                     [res, res])
    return scene


def _one_thread(fn):
    """Render on one thread (restored afterwards): small waves gain little from two, and on a
    shared machine two threads' barriers can cost tenfold."""
    def wrapped(ctx):
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            return fn(ctx)
        finally:
            torch.set_num_threads(threads)
    wrapped.__doc__, wrapped.__name__ = fn.__doc__, fn.__name__
    return wrapped


def _lum(rgb: torch.Tensor) -> torch.Tensor:
    return 0.2126 * rgb[..., 0] + 0.7152 * rgb[..., 1] + 0.0722 * rgb[..., 2]


# ---------------------------------------------------------------------------
# 3.1 Path space (Fig. 5): one real path of the Cornell box, its vertices and terms


def _camera_paths(scene, n: int, g: torch.Generator) -> LightPath:
    """``n`` paths x_1 (camera ray), x_2 (cosine sampling at x_1), x_3 (a point on the light)."""
    film = 0.1 + 0.8 * torch.rand(n, 2, generator=g)
    o, d = scene.camera.generate_ray(film)
    t, prim1 = scene.geometry.intersect(o, d)
    o, d, t, prim1 = o[prim1 >= 0], d[prim1 >= 0], t[prim1 >= 0], prim1[prim1 >= 0]
    x1 = o + t[:, None] * d
    n1 = scene.geometry.normal(x1, prim1)
    n1 = torch.where((n1 * d).sum(1, keepdim=True) > 0, -n1, n1)
    s, tt = coordinate_frame(n1)
    w = to_world(square_to_cosine_hemisphere(torch.rand(len(x1), 2, generator=g)), s, tt, n1)
    t2, prim2 = scene.geometry.intersect(x1 + 1e-4 * n1, w)
    hit = prim2 >= 0  # the room is open toward the camera: some bounces leave it
    x1, n1, w, t2, prim1, prim2 = x1[hit], n1[hit], w[hit], t2[hit], prim1[hit], prim2[hit]
    n = len(x1)
    x2 = x1 + 1e-4 * n1 + t2[:, None] * w
    light = int(scene.lights.prim_pdf_area.argmax())
    x3, _ = scene.geometry.sample_point(torch.full((n,), light), torch.rand(n, 2, generator=g))
    prim3 = torch.full((n,), light)
    return LightPath(torch.stack([x1, x2, x3], 1), torch.stack([prim1, prim2, prim3], 1)), light


def path_space(ctx) -> ChapterResult:
    """Fig. 5: a four-vertex path (pinhole, two surface points, the light) with its terms."""
    scene = _scene("cornell_box")
    g = torch.Generator().manual_seed(3)
    with ctx.clock() as c:
        paths, light = _camera_paths(scene, 4096, g)
        f = measurement_contribution(scene, paths)
        pdfs = technique_pdfs(scene, paths)
    seg = (paths.points[:, 1] - paths.points[:, 0]).norm(dim=1)
    # A floor point whose bounce crosses the room: every vertex and edge is visible in the figure.
    ok = (_lum(f) > 0) & (paths.prims[:, 1] != light) & (paths.points[:, 0, 1] < -0.9) & (seg > 1.0)
    idx = torch.nonzero(ok).flatten()
    pick = idx[_lum(f[idx]).argsort()[len(idx) // 2]]  # the median path that lands on the floor
    one = LightPath(paths.points[pick:pick + 1], paths.prims[pick:pick + 1])
    f1, p1 = f[pick], {k: v[pick:pick + 1] for k, v in pdfs.items()}
    weights = {h: path_mis_weights(p1, heuristic=h) for h in ("balance", "power")}
    pts = torch.cat([scene.camera.position[None], one.points[0]])          # x_0 .. x_3
    normals = [None] + [scene.geometry.normal(one.points[0, i:i + 1], one.prims[0, i:i + 1])[0]
                        for i in range(3)]
    geo = []
    for i in range(3):  # G(x_i, x_{i+1}) = |cos_i| |cos_{i+1}| / |x_i - x_{i+1}|^2 (x_0: no cosine)
        v = pts[i + 1] - pts[i]
        d2 = float((v * v).sum())
        u = v / d2 ** 0.5
        ci = 1.0 if normals[i] is None else abs(float((normals[i] * u).sum()))
        geo.append(ci * abs(float((normals[i + 1] * u).sum())) / d2)
    fig, axes = figure(2, width=4.6, height=4.2)
    ax = axes[0]
    ax.plot([-1, 1, 1, -1, -1], [-1, -1, 1, 1, -1], color="gray", lw=1)      # the room, side view
    ax.plot([-0.19 + 0.01, 0.19 + 0.01], [0.99, 0.99], color="gold", lw=4, label="area light")
    zs, ys = pts[:, 2].numpy(), pts[:, 1].numpy()
    ax.plot(zs, ys, "-o", color="tab:red", ms=5)
    for i, (z, y) in enumerate(zip(zs, ys)):
        ax.annotate(f"x{i}", (z, y), textcoords="offset points", xytext=(6, 4), fontsize=10)
    for i in range(3):
        zm, ym = (zs[i] + zs[i + 1]) / 2, (ys[i] + ys[i + 1]) / 2
        ax.annotate(f"G={geo[i]:.2g}", (zm, ym), fontsize=8, color="tab:blue")
    ax.set(xlabel="z (depth; camera at z = 3.9)", ylabel="y (height)", xlim=(-1.2, 4.1),
           ylim=(-1.2, 1.3), title="a real path of the Cornell box, side view")
    ax.legend(fontsize=8, loc="lower right")
    names = list(p1)
    axes[1].bar(range(3), [float(weights["balance"][k]) for k in names], width=0.4,
                label="balance heuristic")
    axes[1].bar([i + 0.4 for i in range(3)], [float(weights["power"][k]) for k in names],
                width=0.4, label="power heuristic")
    axes[1].set_xticks([i + 0.2 for i in range(3)], ["path tracing", "next-event", "light tracing"])
    axes[1].set(ylabel="MIS weight w_i(x)", xlabel="technique that could sample this path",
                title="the weights of its three techniques", ylim=(0, 1.05))
    axes[1].legend(fontsize=8)
    rows = [[f"x{i}", ", ".join(f"{v:.3f}" for v in pts[i].tolist()),
             "pinhole" if i == 0 else ("light" if i == 3 else f"primitive {int(one.prims[0, i - 1])}")]
            for i in range(4)]
    numbers = [Measure("f(x), luminance of the measurement contribution", float(_lum(f1)), "",
                       c.seconds)]
    numbers += [Measure(f"area density p_{k}(x)", float(v), "") for k, v in p1.items()]
    numbers += [Measure(f"G(x{i}, x{i + 1})", geo[i], "1/m²") for i in range(3)]
    return ChapterResult(
        text=["A pixel's value is an integral over light paths: sequences of points from the "
              "camera to a light. The integrand, the measurement contribution f(x), multiplies "
              "the emitted radiance, a geometry term G for every edge (two cosines over the "
              "squared distance, times visibility), the BSDF at every inner vertex and the "
              "camera's importance. This path was traced by the renderer (a camera ray, one "
              "cosine-sampled bounce, a point on the light); its f and the area densities of the "
              "three techniques that could have made it are computed by render.path_space."],
        equation=["I_j = ∫_Ω f_j(x) dμ(x),   x = x_0 x_1 … x_k",
                  "f(x) = L_e(x_k → x_{k-1}) G(x_k ↔ x_{k-1}) Π_{i=1}^{k-1} f_s(x_{i+1} → x_i → "
                  "x_{i-1}) G(x_i ↔ x_{i-1}) · W(x_1 → x_0)",
                  "G(x ↔ y) = V(x ↔ y) |cos θ_x| |cos θ_y| / ‖x - y‖²"],
        figures=[ctx.figure(fig, "light_path.png", "Fig. 5: a path x0 (pinhole) … x3 (light) with "
                            "the geometry term of each edge, and the MIS weights of the "
                            "techniques that could sample it.")],
        numbers=numbers,
        tables=[Table("The path's vertices", ["vertex", "position (x, y, z)", "on"], rows)])


# ---------------------------------------------------------------------------
# 3.2 MIS: the Cornell box with BSDF sampling only against NEE + MIS, error against time


def _labelled_image(ax, image: torch.Tensor, title: str) -> None:
    ax.imshow(tonemap(image))
    ax.set_title(title, fontsize=9)
    ax.axis("off")


@_one_thread
def mis(ctx) -> ChapterResult:
    """Path tracing with and without next-event estimation + MIS, against the stored reference."""
    res_px, seconds = ctx.size(32, 64, 128), ctx.size(0.6, 5.0, 20.0)
    scene = _scene("cornell_box", res_px)
    ref_path = ROOT / "benchmarks" / "render_ref_cornell_box.pfm"
    if ref_path.exists():
        full = read_pfm(ref_path)
        f = full.shape[0] // res_px
        ref = full.reshape(res_px, f, res_px, f, 3).mean((1, 3))    # box filter to this size
        ref_note = f"the stored reference {ref_path.name}"
    else:
        ref = render(scene, "path_mis", seconds=3 * seconds, seed=99).image
        ref_note = "a longer render made on the spot"
    fig, axes = figure(3, width=3.6, height=3.5)
    numbers, curves = [], {}
    labels = {"path": "BSDF sampling only", "path_mis": "next-event + MIS"}
    for ax, name in zip(axes, ("path", "path_mis")):
        r = render(scene, name, seconds=seconds, seed=0, reference=ref, interval=seconds / 8)
        curves[name] = r.curve
        err = r.curve[-1]["rel_mse"]
        numbers.append(Measure(f"{labels[name]}: relative MSE after {r.spp} spp", err, "",
                               r.seconds))
        _labelled_image(ax, r.image, f"{labels[name]}\n{r.spp} spp, {r.seconds:.1f} s, "
                                     f"rel. MSE {err:.3g}")
    ax = axes[2]
    for name, curve in curves.items():
        pts = [(p["seconds"], p["rel_mse"]) for p in curve if p["rel_mse"] > 0]
        t, e = zip(*pts)
        line, = ax.loglog(t, e, "o-", ms=3, label=labels[name])
        ax.loglog([t[0], t[-1]], [e[0], e[0] * t[0] / t[-1]], "--", color=line.get_color(), lw=0.8)
    ax.set(xlabel="wall-clock seconds", ylabel="relative MSE", title="error against time "
           "(dashed: slope -1)")
    log_ticks(ax)
    ax.legend(fontsize=8)
    ratio = curves["path"][-1]["rel_mse"] / max(curves["path_mis"][-1]["rel_mse"], 1e-30)
    numbers.append(Measure("error ratio at equal time, BSDF only / MIS", ratio))
    atomic_write_text(ctx.out_dir / "cornell_box_error.json",
                      json.dumps({"reference": ref_note, "curves": curves}, indent=1))
    return ChapterResult(
        text=["Several sampling techniques can make the same path: continuing the camera path "
              "by BSDF sampling until it happens to hit the light, or connecting a vertex to a "
              "point chosen on the light (next-event estimation). Multiple importance sampling "
              "weights each technique's sample so that the weights sum to one for every path; "
              "the balance heuristic takes each technique's share of the summed densities. Each "
              "technique then covers the paths it samples well, and the estimator stays "
              f"unbiased. Reference: {ref_note}."],
        equation=["F = Σ_i (1/n_i) Σ_j w_i(X_ij) f(X_ij) / p_i(X_ij),   Σ_i w_i(x) = 1",
                  "balance heuristic: w_i(x) = n_i p_i(x) / Σ_k n_k p_k(x)"],
        figures=[ctx.figure(fig, "cornell_mis.png", f"The Cornell box at {res_px}x{res_px}, "
                            f"{seconds:g} s each, and relative MSE against time.")],
        numbers=numbers)


# ---------------------------------------------------------------------------
# 3.3 Limits of path sampling (Fig. 6): the pool at equal time with every integrator


def markov_settings(ctx) -> dict:
    """``{integrator: options}`` (``render``'s ``options``) with small chain counts and
    bootstraps for short budgets: the defaults (32768 chains, 2^17 bootstrap paths for the
    primary-sample-space chains) cost seconds before the first mutation, more than a demo
    budget's whole render. The full budget (10 to 15 s a render) keeps the defaults: on its
    64x64 Cornell box, pssmlt for 10 s with 32768 chains had 0.58 to 0.69 times the relative
    MSE of 8192 chains (equal wall time, three seeds)."""
    from ..render.pss_kernels import MCMCOptions
    default = MCMCOptions()
    chains = ctx.size(256, 1024, default.chains)
    boot = ctx.size(1 << 12, 1 << 14, default.bootstrap)
    pss = {"chains": chains, "bootstrap": boot}
    return {**{name: pss for name in ("pssmlt", "mala_pss", "hmc_pss", "mmlt")},
            "mlt": {"chains": ctx.size(128, 256, 512), "bootstrap": boot // 4}}


def _pool_at_equal_time(ctx, names: list[str], fname: str, caption: str):
    res_px, seconds = ctx.size(16, 32, 96), ctx.size(0.1, 0.4, 15.0)
    scene = _scene("pool", res_px)
    ncols = min(4, len(names))
    nrows = math.ceil(len(names) / ncols)
    fig, axes = figure(ncols, nrows, width=3.0, height=3.3)
    axes = list(axes.flat) if hasattr(axes, "flat") else list(axes)
    numbers, settings = [], markov_settings(ctx)
    for ax, name in zip(axes, names):
        r = render(scene, name, seconds=seconds, seed=0, options=settings.get(name))
        lit = float((_lum(r.image) > 0).double().mean())
        numbers.append(Measure(f"{name}: paths per second ({r.spp} spp)", r.paths_per_second, "",
                               r.seconds))
        numbers.append(Measure(f"{name}: fraction of pixels with any light", lit))
        _labelled_image(ax, r.image, f"{name}: {r.spp} spp in {r.seconds:.1f} s")
    for ax in axes[len(names):]:
        ax.remove()
    fig.suptitle(f"the pool under a small sun, {res_px}x{res_px}, about {seconds:g} s each")
    return ctx.figure(fig, fname, caption), numbers


@_one_thread
def path_limits(ctx) -> ChapterResult:
    """Fig. 6: the pool's caustics with every registered integrator at equal time (the
    Markov-chain ones included)."""
    names = list(INTEGRATORS)
    fig, numbers = _pool_at_equal_time(ctx, names, "pool_equal_time.png",
                                       "Fig. 6: the pool rendered with " + ", ".join(names) +
                                       " for the same wall time (each stops at the first whole "
                                       "pass or chain round after it, so times differ a little).")
    return ChapterResult(
        text=["Light from a small sun refracts through the rippled water, lands on the diffuse "
              "pool floor and refracts again on its way to the eye: a specular-diffuse-specular "
              "path. Path tracing must hit the 0.5° sun after the water by chance; next-event "
              "estimation is blocked by the water; light tracing must hit the pinhole. "
              "Bidirectional path tracing (bdpt) combines both ends and reaches the floor "
              "through the water, but as speckle. The Markov chains in primary sample space "
              "(pssmlt, and its gradient versions mala_pss and hmc_pss) sample the same "
              "integrand as path_mis, so they must first find a caustic path before they can "
              "explore it, and their bootstrap takes part of the short budget. At equal time "
              "every panel leaves the caustics dark or speckled: no sampler here converges in "
              "reasonable time, so the pool has no reference image.",
              "Path-space MLT (mlt) starts its chains from bidirectional paths and moves them "
              "through the water with the multi-chain perturbation, which rotates the direction "
              "at the floor and re-traces it through the rippled surface to the sun."],
        equation=["P(hit the sun) ≈ solid angle / 2π ≈ 6·10⁻⁵ / 6.28 ≈ 10⁻⁵ per bounce"],
        figures=[fig], numbers=numbers)
