"""Bidirectional path tracing: its weights are path_space's, each technique is unbiased,
the combination matches path tracing, the furnace, depth and stiff extremes."""

import math
import os
import pathlib
from statistics import NormalDist

import pytest
import torch
from test_render_helpers import furnace_scene, light_variant_scene
from test_render_helpers import path_totals as _path_totals

from diffusion_course.render import render
from diffusion_course.render.bdpt import bdpt_dimension, bdpt_trace
from diffusion_course.render.camera import PinholeCamera
from diffusion_course.render.film import bdpt_integrator, get_integrator
from diffusion_course.render.loader import load_scene, scene_from_dict
from diffusion_course.render.path_space import (
    Path,
    measurement_contribution,
    strategy_pdfs,
    strategy_weights,
    technique_pdfs,
    vertex_pdfs,
)
from diffusion_course.render.pathtracer import path_dimension, path_trace

SCENES = ["cornell_box", "cornell_spheres"]


def _scene(name, res=12, **render_opts):
    scene = load_scene(f"configs/scenes/{name}.yaml")
    c = scene.camera
    fov = math.degrees(2 * math.atan(c.tan_x))
    scene.camera = PinholeCamera(c.position.tolist(), (c.position + c.forward).tolist(),
                                 c.up.tolist(), fov, [res, res])
    for k, v in render_opts.items():
        setattr(scene, k, v)
    return scene


# DC_SEED_OFFSET (tests/conftest.py) shifts every seed of this module.
SEED_OFFSET = int(os.environ.get("DC_SEED_OFFSET", "0"))


def _u(n, dim, seed):
    return torch.rand(n, dim, generator=torch.Generator().manual_seed(seed + SEED_OFFSET))


def path_totals(scene, name, n, seed):
    return _path_totals(scene, name, n, seed=seed + SEED_OFFSET)


def _luminance(x):
    return x @ torch.tensor([0.2126, 0.7152, 0.0722], dtype=x.dtype)


def _pt_by_length(scene, n, depth, seed):
    """Per-path luminance of path tracing with NEE + MIS for paths of exactly ``k`` segments,
    ``k = 1 .. depth``: ``(depth, n)`` (common random numbers: max depth k minus k - 1)."""
    u = _u(n, path_dimension(depth, True), seed)
    prev = torch.zeros(n, dtype=torch.float64)
    out = []
    for k in range(1, depth + 1):
        cur = _luminance(path_trace(scene, u, max_depth=k)[1].double())
        out.append(cur - prev)
        prev = cur
    return torch.stack(out)


def _se(x):
    return x.std().item() / math.sqrt(x.numel())


# -- the weights are path_space's, the values f / p ------------------------------------------

@pytest.mark.parametrize("heuristic,light", [("balance", "area"), ("power", "area"), ("power", "waves"),
                                             ("power", "point"), ("power", "sun"), ("balance", "two_sided")])
def test_weights_and_values_are_those_of_path_space(heuristic, light):
    """On the traced paths, every technique's weight equals path_space.strategy_weights from
    scratch, its unweighted value equals f(x) / p_s(x), and the weights of all techniques
    of a path sum to one: with an area light, a point light (a delta in position), the sun
    (its direction measured in solid angle) and a two-sided area light (whose side a light
    subpath picks by a coin flip: half the emission density, on both faces), and with
    perturbed shading normals on a diffuse wall (BSDFs about them, the light side's adjoint
    correction: both integrators measure the path tracer's f)."""
    if light == "area":
        scene = _scene("cornell_box", rr_depth=100)
    elif light == "waves":
        scene = light_variant_scene("area", res=12, max_depth=5, waves=True)
    else:
        scene = light_variant_scene(light, res=12, max_depth=5)
    # Every technique must make some of the paths. The rarest are camera paths that hit
    # the light: 1 in 410 rows for (0, 6) on the box, 1 in 580 with the waves, 1 in 620 for
    # (0, 2) with the two-sided light (measured on 30000 rows). 1500 rows expect 2.4 to 3.7
    # of each and miss one in 3 to 9 % of the seeds; 12000 expect 19 or more (a miss: 6e-9).
    rec = []
    bdpt_trace(scene, _u(12000, bdpt_dimension(5), 1), heuristic=heuristic, max_depth=5, record=rec)
    if light in ("area", "two_sided", "waves"):
        assert {(r["s"], r["t"]) for r in rec} == {(s, k + 1 - s) for k in range(1, 6) for s in range(k + 1)}
    else:      # a point light and the sun are never seen by the pinhole (t = 1, s = 1)
        assert {(r["s"], r["t"]) for r in rec if r["s"] > 0} == {
            (s, k + 1 - s) for k in range(1, 6) for s in range(1, k + 1)} - {(1, 1)}
        assert all(bool((r["prims"][:, -1] < 0).all()) for r in rec)
    for r in rec:
        live = r["value"].amax(-1) > 0
        path = Path(r["points"][live], r["prims"][live])
        pc, pl, conn = vertex_pdfs(scene, path)
        w = strategy_weights(pc, pl, conn, heuristic)
        torch.testing.assert_close(w[:, r["s"]], r["weight"][live], rtol=1e-4, atol=1e-6)
        torch.testing.assert_close(w.sum(1), torch.ones(len(w)), rtol=1e-5, atol=1e-5)
        ref = measurement_contribution(scene, path) / strategy_pdfs(pc, pl, conn)[:, r["s"], None].float()
        # A few paths graze an edge, where the two visibility tests may disagree. Light
        # subpaths carry the adjoint correction of the directions they traced (from offset
        # ray origins), f that of the directions between the vertices: with perturbed
        # normals the two differ by about 1e-3 in 90 % of the paths and 1.4 % in 99 %
        # (measured), and a direction near grazing may fall on either side of the geometric
        # surface (1 % of the paths): wider tolerances there.
        rtol, share = (2e-2, 0.97) if light == "waves" else (1e-3, 0.99)
        close = ((ref - r["value"][live]).abs() <= rtol * ref.abs() + 1e-7).all(-1)
        assert close.float().mean() > share, (r["s"], r["t"])


def test_weights_sum_to_one_on_random_paths_with_delta_vertices():
    """Random vertex chains on the spheres scene's surfaces (glass and mirror included), the
    last vertex on the light: balance and power weights sum to one wherever a technique can
    make the path, techniques joining a delta vertex have zero weight, and s = 0, 1, k are
    path_space's camera, NEE and light-tracing densities."""
    scene = _scene("cornell_spheres")
    g = torch.Generator().manual_seed(3)
    n, k = 4000, 4
    geom = scene.geometry
    light = int(scene.lights.area_prims[0])
    prims = torch.randint(0, geom.num_primitives, (n, k), generator=g)
    prims[:, -1] = light
    pts, _ = geom.sample_point(prims.reshape(-1), torch.rand(n * k, 2, generator=g))
    path = Path(pts.reshape(n, k, 3), prims)
    pc, pl, conn = vertex_pdfs(scene, path)
    p = strategy_pdfs(pc, pl, conn)
    some = (p > 0).any(1)
    assert some.float().mean() > 0.3
    for h in ("balance", "power"):
        w = strategy_weights(pc, pl, conn, h)
        torch.testing.assert_close(w.sum(1)[some], torch.ones(int(some.sum())), rtol=1e-5, atol=1e-5)
    # The product written out, technique by technique.
    for s_ in range(k + 1):
        t_ = k + 1 - s_
        direct = pc[:, :t_].double().prod(1) * pl[:, t_:].double().prod(1)
        if s_ >= 1:
            direct = direct * (conn[:, t_ - 1] & conn[:, t_])
        torch.testing.assert_close(p[:, s_], direct)
    delta = scene.materials.delta[scene.prim_material[prims]]
    # s = 1 joins x_{k-1} to the light: zero wherever x_{k-1} is glass or a mirror.
    assert (p[delta[:, -2], 1] == 0).all() and delta[:, -2].any()
    tech = technique_pdfs(scene, path)
    torch.testing.assert_close(tech["camera"], p[:, 0].float())
    torch.testing.assert_close(tech["nee"], p[:, 1].float())
    torch.testing.assert_close(tech["light"], p[:, k].float())


# -- unbiased -------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["cornell_box", "two_sided"])
def test_each_technique_alone_is_unbiased(name):
    """Cornell box (diffuse: every technique makes every path), depth 3, no roulette: each
    (s, t) alone, unweighted, against path tracing's paths of the same length, within 3.26
    joint standard errors of the luminance image mean; also with the light lowered to mid-height
    and emitting from both faces (a light subpath picks a face by a coin flip).

    Nine techniques are checked per scene, so each gets the bound that keeps the chance of
    any false failure at 1 % (Bonferroni: 3.26 s.e.; 3 s.e. each would fail 2.4 % of the
    seeds with Gaussian errors, more here: the s = 0 techniques are sums of ~100 light
    hits, and a seed with few hits has both a low mean and a low sample s.e.)."""
    depth = 3
    scene = _scene("cornell_box", rr_depth=100) if name == "cornell_box" else \
        light_variant_scene(name, res=12, max_depth=depth)
    n = 12000
    rec = []
    bdpt_trace(scene, _u(n, bdpt_dimension(depth), 11), max_depth=depth, record=rec)
    ref = _pt_by_length(scene, 60000, depth, seed=12)
    bound = NormalDist().inv_cdf(1 - 0.01 / (2 * len(rec)))
    assert len(rec) == 9
    for r in rec:
        k = r["s"] + r["t"] - 1
        est = torch.zeros(n, dtype=torch.float64)
        est[r["rows"]] = _luminance(r["value"].double())
        se = math.sqrt(_se(est) ** 2 + _se(ref[k - 1]) ** 2)
        assert abs(est.mean().item() - ref[k - 1].mean().item()) < bound * se, (r["s"], r["t"])


@pytest.mark.parametrize("name", SCENES + ["two_sided", "point", "sun"])
def test_weighted_techniques_add_up_to_path_tracing_per_length(name):
    """The MIS-weighted techniques of each length k <= 3 sum to path tracing's length-k image
    mean (3 joint standard errors; on the spheres scene glass and mirrors leave some paths
    to one technique); also with a two-sided light, a point light and the sun.

    The spheres' values are heavy-tailed, and a sample standard error is only as good as the
    number of tail values it saw. Path tracing finds the light behind a mirror or the glass
    only by BSDF sampling: of length 3, 1 path in ~3000, worth 2.5 to 14 (the rest average
    0.013), so 60000 paths saw ~20 of them (11 in one seed: mean and s.e. both low, z = 4.4).
    BDPT sees the light in the mirror sphere only by the camera ray (s = 0): of length 2,
    1 path in ~3400, worth 14, ~3.5 in 12000. Ten times the paths on that scene put ~200
    and ~35 of them in the two estimates (counted below: no other value exceeds 1), where
    the sample s.e. is within ~5 % and ~12 % of the true one."""
    depth = 3
    scene = _scene(name, rr_depth=100) if name in SCENES else light_variant_scene(name, res=12, max_depth=depth)
    n, n_ref = (120000, 600000) if name == "cornell_spheres" else (12000, 60000)
    rec = []
    bdpt_trace(scene, _u(n, bdpt_dimension(depth), 21), max_depth=depth, record=rec)
    ref = _pt_by_length(scene, n_ref, depth, seed=22)
    est = torch.zeros(depth, n, dtype=torch.float64)
    for r in rec:
        est[r["s"] + r["t"] - 2].index_add_(0, r["rows"], _luminance((r["value"] * r["weight"][:, None]).double()))
    if name == "cornell_spheres":
        assert int((ref[2] > 1).sum()) >= 100 and int((est[1] > 1).sum()) >= 12
    for k in range(depth):
        se = math.sqrt(_se(est[k]) ** 2 + _se(ref[k]) ** 2)
        assert abs(est[k].mean().item() - ref[k].mean().item()) <= 3 * se, k + 1


@pytest.mark.parametrize("name", SCENES)
def test_image_mean_matches_path_tracing(name):
    """Full depth (8, roulette from 5): BDPT's image mean against path_mis, 3 joint standard
    errors per channel."""
    scene = _scene(name)
    a = path_totals(scene, "bdpt", 6000, seed=31)[0]
    b = path_totals(scene, "path_mis", 60000, seed=32)[0]
    se = (a.var(0) / len(a) + b.var(0) / len(b)).sqrt()
    assert ((a.mean(0) - b.mean(0)).abs() < 3 * se).all()


@pytest.mark.parametrize("albedo", [0.5, 0.9])
def test_white_furnace_depth_16(albedo):
    """(1 - rho^16) / (1 - rho) inside the closed emitting sphere, 16 segments."""
    scene = furnace_scene(albedo=albedo, max_depth=16, rr_depth=3 if albedo == 0.9 else 100)
    exact = (1 - albedo ** 16) / (1 - albedo)
    tot = path_totals(scene, "bdpt", 1500, seed=41)[0][:, 0]
    assert torch.isfinite(tot).all()
    # Within 4 standard errors (plus a floor: without roulette every technique but t = 1
    # returns rho^(k-1) exactly).
    assert abs(tot.mean().item() - exact) < 4 * _se(tot) + 1e-4 * exact


def test_depth_one_is_the_light_seen_directly():
    """max_depth 1: only the light itself, by the camera ray (s = 0) or by light tracing
    (s = 1, t = 1), against path tracing's direct view of the light (3 standard errors)."""
    scene = _scene("cornell_box", max_depth=1)
    a = path_totals(scene, "bdpt", 20000, seed=51)[0]
    b = path_totals(scene, "path", 20000, seed=52)[0]
    se = (a.var(0) / len(a) + b.var(0) / len(b)).sqrt()
    assert ((a.mean(0) - b.mean(0)).abs() < 3 * se).all()
    assert (a.mean(0) > 0).all()


# -- stiff inputs ------------------------------------------------------------------------------

def _cornell_dict(light_scale=1.0, radiance=1.0):
    import yaml
    with open("configs/scenes/cornell_box.yaml") as f:
        d = yaml.safe_load(f)
    d["camera"]["resolution"] = [8, 8]
    light = d["shapes"][0]
    light["to_world"][-1] = {"scale": [0.23 * light_scale, 0.19 * light_scale, 0.19]}
    light["emission"] = [radiance * x for x in light["emission"]]
    return d


@pytest.mark.parametrize("radiance", [1e-6, 1e6])
def test_radiance_scales_linearly_and_stays_finite(radiance):
    base = scene_from_dict(_cornell_dict())
    scaled = scene_from_dict(_cornell_dict(radiance=radiance))
    u = _u(3000, bdpt_dimension(base.max_depth), 61)
    fa, va, pa = bdpt_trace(base, u)
    fb, vb, pb = bdpt_trace(scaled, u)
    assert torch.isfinite(vb).all()
    assert torch.equal(pa, pb)
    torch.testing.assert_close(vb, va * radiance, rtol=1e-4, atol=0)


def test_tiny_light_is_finite_and_unbiased():
    """A light 1e-3 of the Cornell light's size and 1e6 times brighter (same power): no NaN,
    and the image mean agrees with light tracing's (3 joint standard errors). (Path tracing
    almost never sees so small a light directly: its estimate misses that part in any
    test-sized run, while BDPT's t = 1 technique splats it.)"""
    scene = scene_from_dict(_cornell_dict(light_scale=1e-3, radiance=1e6))
    a = path_totals(scene, "bdpt", 4000, seed=71)[0]
    b = path_totals(scene, "light", 40000, seed=72)[0]
    assert torch.isfinite(a).all()
    se = (a.var(0) / len(a) + b.var(0) / len(b)).sqrt()
    assert ((a.mean(0) - b.mean(0)).abs() < 3 * se).all()


# -- registry, options, pruning -----------------------------------------------------------------

def test_heuristic_and_inputs_are_validated():
    with pytest.raises(ValueError, match="heuristic"):
        bdpt_integrator("cubic")
    scene = _scene("cornell_box", res=4)
    with pytest.raises(ValueError, match="max_depth"):
        bdpt_trace(scene, _u(4, bdpt_dimension(2), 0), max_depth=0)
    with pytest.raises(ValueError, match="u"):
        bdpt_trace(scene, _u(4, 3, 0))
    assert get_integrator(bdpt_integrator("balance")).name == "bdpt"


def test_cli_renders_bdpt_with_a_heuristic(tmp_path):
    from diffusion_course.render.cli import main
    assert main(["--scene", "configs/scenes/cornell_box.yaml", "--integrator", "bdpt", "--option",
                 "heuristic=balance", "--spp", "1", "--resolution", "8", "8", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "cornell_box_bdpt.pfm").exists()


@pytest.mark.parametrize("name", sorted(p.stem for p in pathlib.Path("configs/scenes").glob("*.yaml")))
def test_render_runs_on_every_stored_scene(name):
    scene = _scene(name, res=8)
    res = render(scene, "bdpt", seconds=0.05, batch_paths=256, workers=1)
    assert res.spp >= 1 and torch.isfinite(res.image).all() and res.image.mean() > 0


def test_diffuse_scene_runs_no_delta_sphere_or_sun_code(monkeypatch):
    from diffusion_course.render import geometry, lights, materials
    calls = []
    for owner, attr in [(materials.Dielectric, "sample"), (materials.Mirror, "sample"),
                        (lights.Lights, "sun_escaped"), (geometry.Geometry, "_sphere_t")]:
        orig = getattr(owner, attr)

        def spy(*a, _orig=orig, _name=f"{owner.__name__}.{attr}", **k):
            calls.append(_name)
            return _orig(*a, **k)
        monkeypatch.setattr(owner, attr, spy)
    scene = _scene("cornell_box", res=4)
    bdpt_trace(scene, _u(500, bdpt_dimension(scene.max_depth), 0))
    assert calls == []
    bdpt_trace(_scene("pool", res=4), _u(500, bdpt_dimension(8), 0))
    assert {"Dielectric.sample", "Lights.sun_escaped"} <= set(calls)   # the spy can fail


def _flat_pool():
    """The pool with flat water and without the ladder rail (which shadows part of the floor)."""
    import yaml
    with open("configs/scenes/pool.yaml") as f:
        d = yaml.safe_load(f)
    d["materials"]["water"].pop("normal_waves")
    d["shapes"] = [s for s in d["shapes"] if s.get("name") != "rail"]
    d["camera"]["resolution"] = [8, 8]
    return d


@pytest.mark.slow
def test_pool_floor_receives_the_fresnel_transmitted_sun():
    """Flat water: the sun's power on the pool floor, from BDPT's light subpaths (the first
    vertex after the water), equals E cos(theta_i) T(theta_i) times the part of the floor
    the refracted beam covers, within 1 % (the Monte Carlo error is about 0.3 %; the sun's
    0.27-degree cone changes the closed form by less than 1e-4)."""
    from diffusion_course.render.bdpt import _light_subpaths
    d = _flat_pool()
    scene = scene_from_dict(d)
    sun = d["lights"][0]
    w = torch.tensor(sun["direction"], dtype=torch.float64)
    w = w / w.norm()
    cos_i, n = -w[1].item(), d["materials"]["water"]["ior"]
    cos_t = math.sqrt(1 - (1 - cos_i ** 2) / n ** 2)
    rs = (cos_i - n * cos_t) / (cos_i + n * cos_t)
    rp = (n * cos_i - cos_t) / (n * cos_i + cos_t)
    transmit = 1 - (rs * rs + rp * rp) / 2
    # The refracted beam moves (tan theta_t) sideways per unit of depth (depth 1, floor 3 x 3).
    horiz = torch.stack([w[0], w[2]])
    shift = horiz / horiz.norm() * math.sqrt(1 - cos_t ** 2) / cos_t
    covered = (3 - shift[0].abs()) * (3 - shift[1].abs())
    exact = torch.tensor(sun["irradiance"], dtype=torch.float64) * cos_i * transmit * covered
    water = [i for i, s in enumerate(d["shapes"]) if s["name"] == "water"][0]
    floor = [i for i, s in enumerate(d["shapes"]) if s["name"] == "floor"][0]
    total, n_paths = torch.zeros(3, dtype=torch.float64), 0
    sq = torch.zeros(3, dtype=torch.float64)
    for chunk in range(4):
        u = _u(1 << 18, 5 + 4, 80 + chunk)
        sub, _, _ = _light_subpaths(scene, scene.features, u, 3)
        hit = (sub.length >= 3) & (sub.prim[1] == water) & (sub.prim[2] == floor)
        val = torch.where(hit[:, None], sub.alpha[2].double(), 0.0)
        total += val.sum(0)
        sq += (val * val).sum(0)
        n_paths += len(u)
    est = total / n_paths
    se = (sq / n_paths - est * est).sqrt() / math.sqrt(n_paths)
    assert (se < 0.004 * exact).all()
    assert ((est / exact - 1).abs() < 0.01).all(), (est, exact)


def test_pruned_and_forced_runs_agree():
    """Forcing every feature on (all material kinds, emitter kinds, shading normals) changes
    the code path, not the numbers."""
    from diffusion_course.render.scene import Features
    scene = _scene("cornell_box")
    u = _u(2000, bdpt_dimension(scene.max_depth), 0)
    a = bdpt_trace(scene, u)
    b = bdpt_trace(scene, u, features=Features.everything())
    assert torch.equal(a[2], b[2])
    torch.testing.assert_close(a[1], b[1], rtol=1e-5, atol=1e-7)
