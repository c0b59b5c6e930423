"""Report chapter of the course's Section 3.4, Metropolis light transport.

Fig. 7: the two path-space mutations of ``render.mlt_mutations`` applied to real
chain states of the glass-on-table scene (the start states of ``mlt``'s
bootstrap), drawn in a side view; then an equal-time comparison of the Markov
chains (``pssmlt``, ``mlt``) with path tracing on the Cornell box, against a
reference the chapter renders itself.
"""

from __future__ import annotations

import math

import torch

from ..render import render
from ..render.film import relative_mse
from ..render.mlt import MLTOptions, luminance, mlt_bootstrap
from ..render.mlt_mutations import (bidirectional_log_t, bidirectional_mutation, by_length,
                                     lens_perturbation, path_pdfs)
from ..render.path_space import Path as LightPath, measurement_contribution
from ..samplers.rules import metropolis_log_ratio
from .plotting import figure
from .rendering import _labelled_image, _one_thread, _scene, markov_settings
from .results import ChapterResult, Measure, Table

__all__ = ["mlt", "mutation_examples"]


def _contribution(scene, points, prims, length):
    """``f (C, 3)`` of padded paths, as the chains evaluate it (zero where ``length`` is 0)."""
    def fn(rows, k):
        return (measurement_contribution(scene, LightPath(points[rows, :k], prims[rows, :k])),)
    return by_length(length, fn, [(points.shape[0], 3)], points.dtype)[0]


def _clean(scene, points, prims, length):
    """``(C,)``: every vertex of the padded path lies on a non-delta surface."""
    live = torch.arange(points.shape[1], device=length.device)[None] < length[:, None]
    delta = scene.materials.delta[scene.prim_material[prims]]
    return ~(delta & live).any(1)


def mutation_examples(scene, seed: int = 0, chains: int = 256, bootstrap: int = 4096):
    """One chain state of ``mlt``'s bootstrap, and its proposal under each mutation.

    Returns ``{"bidirectional": (x, y, a), "lens": (x, y, a)}``: ``x`` and ``y`` are the
    vertex arrays ``(k + 1, 3)`` (``x_0`` the pinhole) before and after the mutation and
    ``a`` the Metropolis acceptance probability ``min(1, f(y) T(y->x) / f(x) T(x->y))``
    of the proposal (luminance of ``f``; the transition densities of ``mlt_mutations``).
    Among the chains, the proposal shown is a valid one that carries light and keeps off
    the delta (glass) surfaces, the longest such path for the bidirectional mutation.
    """
    g = torch.Generator().manual_seed(seed)
    cfg = MLTOptions(chains=chains, bootstrap=bootstrap)
    state, _, _ = mlt_bootstrap(scene, cfg, g)
    if state is None:
        raise RuntimeError("mutation_examples: the bootstrap found no path carrying light")
    kmax = scene.max_depth
    cam = scene.camera.position

    def verts(points, k):
        return torch.cat([cam[None], points[:k]]).double()

    out = {}
    yp, yq, yk, ok, (l, d, n, _), _ = bidirectional_mutation(
        scene, state.points, state.prims, state.length, g, cfg.max_delete, kmax)
    fy = _contribution(scene, yp, yq, yk.clamp(min=0))
    good = ok & (luminance(fy.double()) > 0) & _clean(scene, yp, yq, yk) & (yk != state.length)
    if not good.any():
        good = ok & (luminance(fy.double()) > 0) & _clean(scene, yp, yq, yk)
    rows = good.nonzero().squeeze(1)
    i = int(rows[yk[rows].argmax()])
    pc_y, pl_y = path_pdfs(scene, yp[i:i + 1], yq[i:i + 1], yk[i:i + 1])
    sel = slice(i, i + 1)
    fwd = bidirectional_log_t(pc_y, pl_y, state.length[sel], l[sel], d[sel], n[sel], cfg.max_delete, kmax)
    bwd = bidirectional_log_t(state.pc[sel], state.pl[sel], yk[sel], l[sel], n[sel], d[sel],
                              cfg.max_delete, kmax)
    log_fy = torch.log(luminance(fy[sel].double()))
    a = metropolis_log_ratio(log_fy, state.log_lum[sel], bwd, fwd).clamp(max=0).exp()
    out["bidirectional"] = (verts(state.points[i], int(state.length[i])), verts(yp[i], int(yk[i])),
                            float(a), {"l": int(l[i]), "d": int(d[i]), "n": int(n[i])})
    # Lens perturbation: T(y->x)/T(x->y) = p_1(x_1) / p_1(y_1) (mlt_mutations' docstring).
    zp, zq, okz = lens_perturbation(scene, state.points, state.prims, state.length, g, cfg.lens_sigma)
    fz = _contribution(scene, zp, zq, state.length)
    good = okz & (luminance(fz.double()) > 0) & _clean(scene, zp, zq, state.length)
    j = int(good.nonzero().squeeze(1)[0])
    pc_z, _ = path_pdfs(scene, zp[j:j + 1], zq[j:j + 1], state.length[j:j + 1])
    log_t = torch.log(state.pc[j:j + 1, 1]) - torch.log(pc_z[:, 1])
    a = metropolis_log_ratio(torch.log(luminance(fz[j:j + 1].double())), state.log_lum[j:j + 1],
                             log_t, torch.zeros_like(log_t)).clamp(max=0).exp()
    k = int(state.length[j])
    out["lens"] = (verts(state.points[j], k), verts(zp[j], k), float(a), {})
    return out


def _draw_scene(ax):
    """The glass-on-table scene seen from the side (z, y): table, wall, sphere, light, camera."""
    ax.plot([-1.5, 1.5], [0, 0], color="saddlebrown", lw=2, label="table")
    ax.plot([-1.5, -1.5], [0, 3.0], color="gray", lw=2, label="wall")
    t = torch.linspace(0, 2 * math.pi, 100)
    ax.fill(0.35 * torch.cos(t), 0.35 + 0.35 * torch.sin(t), color="lightblue", alpha=0.6,
            label="glass sphere")
    ax.plot([0.35, 0.45], [2.0, 2.0], color="gold", lw=4, label="light")
    ax.plot([3.0], [1.1], "ks", ms=6, label="camera")


def _draw_mutation(ax, x, y, title):
    _draw_scene(ax)
    ax.plot(x[:, 2], x[:, 1], "-o", color="tab:red", ms=4, label="x (before)")
    ax.plot(y[:, 2], y[:, 1], "--o", color="tab:green", ms=4, mfc="none", label="y (proposed)")
    ax.set(xlabel="z (depth)", ylabel="y (height)", xlim=(-1.7, 3.3), ylim=(-0.3, 2.4),
           title=title)
    ax.legend(fontsize=7, loc="upper left")


@_one_thread
def mlt(ctx) -> ChapterResult:
    """Fig. 7 (the mutations on real paths) and pssmlt / mlt against path_mis at equal time."""
    glass = _scene("glass_table", 32)
    with ctx.clock() as c7:
        ex = mutation_examples(glass, seed=0, chains=ctx.size(128, 256, 512),
                               bootstrap=ctx.size(2048, 4096, 16384))
    fig, axes = figure(2, width=4.4, height=3.6)
    xb, yb, ab, ch = ex["bidirectional"]
    _draw_mutation(axes[0], xb, yb, f"bidirectional mutation (l={ch['l']}, d={ch['d']}, "
                   f"n={ch['n']}), a = {ab:.2f}")
    xl, yl, al, _ = ex["lens"]
    _draw_mutation(axes[1], xl, yl, f"lens perturbation (2 pixels), a = {al:.2f}")
    fig7 = ctx.figure(fig, "mlt_mutations.png",
                      "Fig. 7: two mutations of a real chain state of the glass-on-table scene, "
                      "side view; red: the path x before, green: the proposal y, with the "
                      "Metropolis acceptance probability a of the proposal.")
    rows = [[name, str(len(x) - 1), str(len(y) - 1), f"{a:.3f}"]
            for name, (x, y, a, _) in ex.items()]

    # -- equal time on the Cornell box (a scene every integrator accepts) ------------------
    res_px, seconds = ctx.size(12, 24, 64), ctx.size(0.3, 0.6, 10.0)
    ref_factor = ctx.size(3, 4, 10)
    box = _scene("cornell_box", res_px)
    with ctx.clock() as cr:
        ref = render(box, "path_mis", seconds=ref_factor * seconds, seed=99).image
    settings = markov_settings(ctx)
    names = ["path_mis", "pssmlt", "mlt"]
    fig, axes = figure(len(names) + 1, width=3.0, height=3.3)
    numbers = [Measure("Fig. 7: bootstrap and the two mutations", len(ex), "examples", c7.seconds),
               Measure(f"reference: path_mis for {ref_factor}x the time", ref_factor, "", cr.seconds)]
    for ax, name in zip(axes, names):
        r = render(box, name, seconds=seconds, seed=0, options=settings.get(name))
        err = relative_mse(r.image, ref)
        numbers.append(Measure(f"{name}: relative MSE at equal time", err, "", r.seconds))
        _labelled_image(ax, r.image, f"{name}: {r.seconds:.1f} s\nrel. MSE {err:.3g}")
    _labelled_image(axes[-1], ref, f"reference (path_mis)\n{ref_factor * seconds:g} s")
    fig.suptitle(f"the Cornell box at {res_px}x{res_px}, equal time")
    cmp = ctx.figure(fig, "mlt_equal_time.png",
                     f"pssmlt and mlt against path_mis for {seconds:g} s each, relative MSE "
                     f"against a path_mis render {ref_factor}x as long (seed 99).")
    return ChapterResult(
        text=["Metropolis light transport runs Markov chains over paths. Once a chain holds a "
              "path that carries light, mutations explore its neighbourhood and the Metropolis "
              "test keeps the chain's visits proportional to the path's brightness; the image is "
              "the histogram of where the chains have been, scaled by the normalizing constant "
              "b, estimated from independent bidirectional paths.",
              "Fig. 7 shows the two mutations of render.mlt_mutations on start states of the "
              "mlt bootstrap in the glass-on-table scene. The bidirectional mutation deletes d "
              "vertices after x_l and inserts n new ones, traced from both ends and joined; the "
              "lens perturbation moves the film point of the camera ray and re-traces it. Both "
              "paths shown keep off the glass; paths through it are moved by the caustic and "
              "multi-chain perturbations (render.mlt_chains).",
              "The comparison uses the Cornell box, which every integrator accepts. Its reference "
              f"is a path_mis render {ref_factor} times as long with another seed, so about "
              f"1/{ref_factor} of path_mis's own variance is in each error; pssmlt (Kelemen "
              "mutations in primary sample space) and mlt start their chains from a bootstrap "
              "that takes part of their budget. On this diffusely lit box, where independent "
              "paths find the light easily, path_mis is far ahead at equal time (the numbers "
              "below); the Markov chains are for paths that independent sampling rarely finds."],
        equation=["a(x → y) = min(1, f(y) T(y → x) / (f(x) T(x → y)))",
                  "I_j ≈ (b / N) Σ_i h_j(X_i) f(X_i) / lum f(X_i),   b = ∫ lum f dμ",
                  "lens perturbation: T(y → x) / T(x → y) = p_1(x_1) / p_1(y_1)"],
        figures=[fig7, cmp], numbers=numbers,
        tables=[Table("Fig. 7's proposals", ["mutation", "k of x (vertices after x_0)", "k of y",
                                            "acceptance a"], rows)],
        warnings=[f"Short run: {seconds:g} s per integrator at {res_px}x{res_px} pixels; the "
                  "errors rank the integrators at this budget only."]
        if ctx.budget != "full" else [])
