"""MLT on scenes with mirrors and glass: the caustic perturbation's ratio against a
finite-difference Jacobian of the specular chain, each mutation leaves the target
invariant, the chain perturbations are skipped on a diffuse-only scene."""

import math
import os

import pytest
import torch
from test_render_bdpt import _luminance, _scene

from diffusion_course.render import render
from diffusion_course.render.geometry import offset_origin
from diffusion_course.render.loader import load_scene
from diffusion_course.render.mlt import MLTConfig, _contribution, has_specular, mlt_bootstrap, mlt_step
from diffusion_course.render.mlt_chains import caustic_perturbation, path_structure
from diffusion_course.render.path_specular import specular_step
from diffusion_course.render.sampling import coordinate_frame

SEED_OFFSET = int(os.environ.get("DC_SEED_OFFSET", "0"))


def _gen(seed):
    return torch.Generator().manual_seed(seed + SEED_OFFSET)


def test_caustic_ratio_against_the_chain_jacobian(monkeypatch):
    """The Metropolis ratio of the caustic perturbation two ways: f~(y) T(y->x) / (f~(x) T(x->y))
    with the module's T (étendue: d mu~ = dA(x_s) |cos_s| dsigma(w_s) / G(x_1, x_2)), and with the
    Jacobian |d(x_1, x_2) / d(x_s, w_s)| of the traced chain by finite differences. The move is
    symmetric in (x_s, w_s), so both must agree. A float64 scene with ray offsets of 1e-10
    (the default 1e-4 offsets bend re-traced chains by ~1e-3 relative, amplified near
    caustics) and differences of 1e-6: agreement to 1e-5 (1e-8 measured). A T without the
    G ratio, or with |cos_s| left out, is off by far more (cosines differ by ~1e-2)."""
    import diffusion_course.render.geometry as geometry
    monkeypatch.setattr(geometry, "RAY_EPSILON", 1e-10)
    scene = load_scene("configs/scenes/glass_table.yaml", dtype=torch.float64)
    state, _, _ = mlt_bootstrap(scene, MLTConfig(chains=3000, bootstrap=1 << 13), _gen(1))
    yp, yq, ok, log_t = caustic_perturbation(scene, state.points, state.prims, state.length, _gen(2))
    f_y = _contribution(scene, yp, yq, state.length)
    use = (ok & (_luminance(f_y) > 0)).nonzero().squeeze(1)
    assert len(use) >= 10
    use = use[:40]
    delta, refl, ng = path_structure(scene, state.points[use], state.prims[use], state.length[use])
    logs = []
    for pts, prm in ((state.points[use], state.prims[use]), (yp[use], yq[use])):
        ar = torch.arange(pts.shape[1])
        s = torch.where(~delta & (ar >= 1), ar, 99).amin(1)
        jac = torch.zeros(len(use), dtype=torch.float64)
        for steps in torch.unique(s - 1).tolist():          # one batch per chain length
            r = (s - 1 == steps).nonzero().squeeze(1)
            rows = torch.arange(len(r))
            xs, ps = pts[r, s[r]], prm[r, s[r]]
            w = pts[r, s[r] - 1] - xs
            w = w / w.norm(dim=1, keepdim=True)
            # branches from x_s towards the camera: vertices s-1 .. 1
            br = torch.stack([refl[r, int(i)] for i in range(steps, 0, -1)], 1) if steps else None
            jac[r] = _fd_jacobian(scene, xs, ps, w, br, steps, prm[r])
        logs.append(torch.log(jac))
    log_t_fd = logs[1] - logs[0]
    err = (log_t[use] - log_t_fd).abs()
    assert err.max() < 1e-5, (log_t[use], log_t_fd)
    assert (log_t[use].abs() > 1e-3).float().mean() > 0.5       # the ratio is not trivially 1


def _fd_jacobian(scene, xs, prim_s, w, refl, steps, prims, eps=1e-6):
    """Central differences of the chain map in orthonormal tangent coordinates (area at x_s, x_1, x_2; solid angle at
    w_s): ``|d(x_1, x_2) / d(x_s, w_s)|`` ``(N,)``, x_1 and x_2 on the
    primitives of the path (``prims[:, 0]``, ``prims[:, 1]``)."""
    ns = scene.geometry.normal(xs, prim_s)
    s_, t_ = coordinate_frame(ns)
    a_, b_ = coordinate_frame(w)

    def trace(x, d):
        o, n_o = x, ns
        hits = []
        for i in range(steps + 1):
            o = offset_origin(o, n_o, d, scene.geometry.extent)
            t, prim = scene.geometry.intersect(o, d)
            q = o + t[:, None] * d
            nq = scene.geometry.normal(q, prim.clamp(min=0))
            hits.append(q)
            if i < steps:
                d, _, _, _ = specular_step(scene, scene.prim_material[prim.clamp(min=0)], nq, -d, refl[:, i])
                o, n_o = q, nq
        return hits[-1], hits[-2]
    x1, x2 = trace(xs, w)
    f1s, f1t = coordinate_frame(scene.geometry.normal(x1, prims[:, 0]))
    f2s, f2t = coordinate_frame(scene.geometry.normal(x2, prims[:, 1]))
    cols = []
    for dx, dw in ((s_, None), (t_, None), (None, a_), (None, b_)):
        out = []
        for sign in (1.0, -1.0):
            xp = xs if dx is None else xs + sign * eps * dx
            wp = w if dw is None else w + sign * eps * dw
            p1, p2 = trace(xp, wp / wp.norm(dim=1, keepdim=True))
            out.append(torch.stack([((p1 - x1) * f1s).sum(1), ((p1 - x1) * f1t).sum(1),
                                    ((p2 - x2) * f2s).sum(1), ((p2 - x2) * f2t).sum(1)], 1))
        cols.append((out[0] - out[1]) / (2 * eps))
    return torch.linalg.det(torch.stack(cols, 2)).abs()
