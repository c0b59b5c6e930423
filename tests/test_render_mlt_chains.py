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
from diffusion_course.render.mlt import MLTOptions, _contribution, has_specular, mlt_bootstrap, mlt_step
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
    caustics) and differences of 1e-6: agreement to 1e-5 (1e-8 typical). A T without the
    G ratio, or with |cos_s| left out, is off by far more (cosines differ by ~1e-2)."""
    import diffusion_course.render.geometry as geometry
    monkeypatch.setattr(geometry, "RAY_EPSILON", 1e-10)
    scene = load_scene("configs/scenes/glass_table.yaml", dtype=torch.float64)
    state, _, _ = mlt_bootstrap(scene, MLTOptions(chains=3000, bootstrap=1 << 13), _gen(1))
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
            xs, ps = pts[r, s[r]], prm[r, s[r]]
            w = pts[r, s[r] - 1] - xs
            w = w / w.norm(dim=1, keepdim=True)
            # branches from x_s towards the camera: vertices s-1 .. 1
            br = torch.stack([refl[r, int(i)] for i in range(steps, 0, -1)], 1) if steps else None
            jac[r] = _fd_jacobian(scene, xs, ps, w, br, steps, prm[r])
        logs.append(torch.log(jac))
    log_t_fd = logs[1] - logs[0]
    err = (log_t[use] - log_t_fd).abs()
    # A few paths sit where the differences straddle an edge or a near-caustic (|J| -> 0):
    # at least 90 % must agree (a wrong formula misses on almost all).
    assert (err < 1e-5).float().mean() >= 0.9, (log_t[use], log_t_fd)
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


@pytest.fixture(scope="module")
def spheres_start():
    """4000 chains resampled from 2^16 BDPT paths of the 8 x 8 spheres scene (close to pi)."""
    scene = _scene("cornell_spheres", res=8)
    return scene, mlt_bootstrap(scene, MLTOptions(chains=4000, bootstrap=1 << 16), _gen(5))[0]


def _stats(scene, s):
    """x_1, the length, log p_cam(x_1) and the number of specular vertices, per chain."""
    n_spec = path_structure(scene, s.points, s.prims, s.length)[0].sum(1)
    return torch.cat([s.points[:, 0].double(), s.length[:, None].double(), torch.log(s.pc[:, 1:2]),
                      n_spec[:, None].double()], 1)


def _shift(scene, state, kinds, steps, seed):
    """Change of the chains' mean statistics over ``steps`` steps from ``state``, and its
    standard error (paired differences over independent chains)."""
    cfg = MLTOptions(chains=state.length.shape[0], **kinds)
    g = _gen(seed)
    before = _stats(scene, state)
    moved = torch.zeros(len(before), dtype=torch.bool)
    for _ in range(steps):
        state, _, info = mlt_step(scene, state, cfg, g)
        moved |= info["accepted"]
    after = _stats(scene, state)
    return after.mean(0) - before.mean(0), (after - before).std(0) / math.sqrt(len(before)), moved


_ONLY = {name: {k: float(k == name) for k in ("p_bidirectional", "p_lens", "p_caustic", "p_multichain")}
         for name in ("p_bidirectional", "p_lens", "p_caustic", "p_multichain")}


@pytest.mark.parametrize("name", list(_ONLY))
def test_each_mutation_leaves_the_target_invariant_with_specular_paths(name, spheres_start):
    """Started (approximately) at pi on the glass-and-mirror scene, a few steps of one mutation
    keep the means of x_1, the length, log p(x_1) and the number of specular vertices, within
    4 standard errors of the paired change; and the mutation does move chains. Few paths
    here have the caustic or multi-chain structure (about 6 %), so for those two this is a
    weak check (a planted T three times too large is not detected in 4 steps): the caustic
    ratio is checked exactly by test_caustic_ratio_against_the_chain_jacobian, and the
    bidirectional and lens perturbations, which move most chains, detect a wrong T
    (tests/test_render_mlt.py::test_a_wrong_transition_density_is_detected)."""
    scene, state = spheres_start
    # At 8 x 8 pixels the default 2-pixel film step is a quarter of the film: the multi-chain
    # perturbation, whose rotated chains must still land on a vertex joined to the kept
    # path, moves a handful of chains with it, so it takes a quarter-pixel step here.
    kinds = dict(_ONLY[name], lens_sigma=0.25 if name == "p_multichain" else 2.0)
    shift, se, moved = _shift(scene, state, kinds, 4, seed=6)
    assert ((shift.abs() < 4 * se) | (se == 0)).all(), (shift, se)
    assert moved.sum() >= 10


def test_chain_perturbations_are_skipped_without_a_specular_chain(monkeypatch):
    """A diffuse-only scene runs neither the caustic nor the multi-chain perturbation (nor the
    lens perturbation through specular chains): they are not among the mutations, not in the
    statistics, never called; on the glass-and-mirror scene they run."""
    import diffusion_course.render.mlt as mlt
    box, spheres = _scene("cornell_box", res=4), _scene("cornell_spheres", res=4)
    cfg = MLTOptions(chains=64, bootstrap=1024, p_caustic=5.0, p_multichain=5.0)
    assert not has_specular(box) and has_specular(spheres)
    assert [k for k, _ in cfg.mutations(has_specular(box))] == ["bidirectional", "lens"]
    assert [k for k, _ in cfg.mutations(True)] == ["bidirectional", "lens", "caustic", "multichain"]
    calls = []
    for name in ("caustic_perturbation", "lens_chain_perturbation"):
        real = getattr(mlt, name)
        monkeypatch.setattr(mlt, name, lambda *a, _real=real, _name=name, **k: calls.append(_name) or _real(*a, **k))
    res = render(box, "mlt", spp=2, options=cfg)
    assert set(res.stats["acceptance"]) == {"bidirectional", "lens"} and calls == []
    res = render(spheres, "mlt", spp=2, options=cfg)
    assert {"caustic_perturbation", "lens_chain_perturbation"} <= set(calls)
    assert set(res.stats["acceptance"]) == {"bidirectional", "lens", "caustic", "multichain"}
    assert torch.isfinite(res.image).all() and res.image.mean() > 0


def _specular_share_bdpt(scene, n, seed):
    """The share of ``b`` carried by paths with a specular vertex, from ``n`` independent BDPT
    samples (each technique's weighted value), and its standard error (delta method)."""
    from diffusion_course.render.bdpt import bdpt_dimension, bdpt_trace
    u = torch.rand(n, bdpt_dimension(scene.max_depth), generator=_gen(seed), dtype=scene.dtype)
    rec = []
    bdpt_trace(scene, u, record=rec)
    spec, tot = torch.zeros(n, dtype=torch.float64), torch.zeros(n, dtype=torch.float64)
    for r in rec:
        w = _luminance((r["value"] * r["weight"][:, None]).double())
        has = scene.materials.delta[scene.prim_material[r["prims"]]].any(1)
        tot.index_add_(0, r["rows"], w)
        spec.index_add_(0, r["rows"], w * has)
    ratio = spec.mean() / tot.mean()
    return float(ratio), float((spec - ratio * tot).std() / (math.sqrt(n) * tot.mean()))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["cornell_spheres", "glass_table"])
def test_image_with_specular_paths_matches_bdpt(name):
    """All four mutations together on the glass and mirror scenes, against BDPT, each within 4
    joint standard errors (MLT's from the spread over its independent chains): the share of the
    image's luminance carried by paths with a specular vertex (BDPT's from 2^18 independent
    samples), and in each 2 x 2 block of the film (BDPT's from 4 independent renders). A
    target that keeps the geometry term after specular vertices fails the first."""
    from test_render_helpers import bdpt_block_shares, mlt_block_shares
    scene = _scene(name, res=8)
    cfg = MLTOptions(chains=4096, bootstrap=1 << 17, lens_sigma=0.5)
    state, b, _ = mlt_bootstrap(scene, cfg, _gen(13))

    def has_spec(s):
        return path_structure(scene, s.points, s.prims, s.length)[0].any(1).double()
    share, spec = mlt_block_shares(scene, state, cfg, _gen(15), extra=has_spec)
    ref_spec, ref_spec_se = _specular_share_bdpt(scene, 1 << 18, 20 + SEED_OFFSET)
    z = (spec.mean() - ref_spec) / math.sqrt(spec.var() / cfg.chains + ref_spec_se ** 2)
    assert abs(z) < 4, (float(spec.mean()), ref_spec, float(z))
    mean, se = share.mean(0), share.std(0) / math.sqrt(cfg.chains)
    refs = torch.stack([bdpt_block_shares(scene, 1500, 16 + k + SEED_OFFSET) for k in range(4)])
    ref, ref_se = refs.mean(0), refs.std(0) / 2.0
    assert ((mean - ref).abs() < 4 * torch.sqrt(se ** 2 + ref_se ** 2)).all(), (mean, ref, se, ref_se)


def test_multichain_ratio_from_the_kernel_densities():
    """The multi-chain perturbation's T ratio two ways: the module's (film term and area terms
    of the rotated vertices) and T(x -> y), T(y -> x) written out per path from the kernels --
    the film Gaussian, the film-to-area density p_cam(y_1), and for every D vertex with a
    specular successor the rotation's solid-angle density p(theta) / (2 pi sin theta) (theta
    log-uniform) times the solid-angle-to-area factor of the rotated vertex."""
    from diffusion_course.render.mlt_chains import lens_chain_perturbation
    from diffusion_course.render.mlt_mutations import path_densities
    scene = _scene("cornell_spheres", res=8)
    state, _, _ = mlt_bootstrap(scene, MLTOptions(chains=4000, bootstrap=1 << 14), _gen(3))
    sigma, th = 0.25, (1e-4, 0.1)
    yp, yq, ok, extra = lens_chain_perturbation(scene, state.points, state.prims, state.length,
                                                _gen(4), sigma, True, th)
    f_y = _contribution(scene, yp, yq, state.length)
    use = (ok & (_luminance(f_y.double()) > 0)).nonzero().squeeze(1)[:30]
    assert len(use) >= 10
    pc_y = path_densities(scene, yp[use], yq[use], state.length[use])[0]
    pc_x = state.pc[use]
    module = torch.log(pc_x[:, 1]) - torch.log(pc_y[:, 1]) + extra[use]
    cam = scene.camera
    delta, _, ng = path_structure(scene, state.points[use], state.prims[use], state.length[use])
    ny = path_structure(scene, yp[use], yq[use], state.length[use])[2]
    scale = torch.tensor([cam.width, cam.height], dtype=torch.float64) / sigma

    def log_film(a, b):                       # the film step's Gaussian density (pixels)
        z = ((a - b).double() * scale)
        return -0.5 * (z ** 2).sum() + 2 * torch.log(scale).sum() - math.log(2 * math.pi)

    def log_rot(w_from, w_to):                # the rotation kernel's solid-angle density
        a, b = w_from.double(), w_to.double()
        theta = torch.atan2(torch.linalg.cross(a, b).norm(), (a * b).sum())
        return -torch.log(theta * math.log(th[1] / th[0])) - torch.log(2 * math.pi * torch.sin(theta))

    explicit = []
    for r in range(len(use)):
        c, k = int(use[r]), int(state.length[use[r]])
        px, py = state.points[c], yp[c]
        fx, fy = cam.project(px[:1])[0][0], cam.project(py[:1])[0][0]
        fwd, bwd = log_film(fy, fx) + torch.log(pc_y[r, 1]), log_film(fx, fy) + torch.log(pc_x[r, 1])
        i = int((~delta[r, :k]).nonzero()[0])          # the first D vertex
        while i + 1 < k and bool(delta[r, i + 1]):     # rotated into the next specular chain
            wx = (px[i + 1] - px[i]) / (px[i + 1] - px[i]).norm()
            wy = (py[i + 1] - py[i]) / (py[i + 1] - py[i]).norm()
            ax = (ng[r, i + 1] * wx).sum().abs() / (px[i + 1] - px[i]).norm() ** 2
            ay = (ny[r, i + 1] * wy).sum().abs() / (py[i + 1] - py[i]).norm() ** 2
            fwd = fwd + log_rot(wx, wy) + torch.log(ay.double())
            bwd = bwd + log_rot(wy, wx) + torch.log(ax.double())
            i = i + 1 + int((~delta[r, i + 1:k]).nonzero()[0])
        explicit.append(bwd - fwd)
    explicit = torch.stack(explicit)
    # float32 vertices: the area terms agree to ~1e-5 relative; the film Gaussians cancel exactly.
    assert torch.allclose(module, explicit, atol=1e-4, rtol=0), (module, explicit)
    assert (extra[use].abs() > 1e-3).any()             # some paths were rotated
