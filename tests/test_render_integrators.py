"""Integrators against closed forms (furnace, form factor), against each other on the
Cornell box, and the "only what the scene needs" pruning."""

import math

import pytest
import torch
from test_render_helpers import (
    form_factor_irradiance,
    form_factor_scene,
    furnace_scene,
    path_totals,
    pixel_stats,
)

from diffusion_course.render.film import get_integrator
from diffusion_course.render.loader import load_scene
from diffusion_course.render.pathtracer import path_dimension, path_trace
from diffusion_course.render.scene import Features

INTEGRATORS = ["path", "path_mis", "light"]


@pytest.mark.parametrize("name", INTEGRATORS)
@pytest.mark.parametrize("albedo", [0.5, 0.9])
def test_white_furnace(name, albedo):
    """Le / (1 - rho) inside a closed emitting sphere (depth 40, Russian roulette from 3)."""
    scene = furnace_scene(albedo=albedo, max_depth=40 if albedo == 0.5 else 120)
    exact = (1 - albedo ** scene.max_depth) / (1 - albedo)
    n = 20_000
    totals = path_totals(scene, name, n, seed=7)[0][:, 0]
    se = totals.std() / math.sqrt(n)
    # Within 4 standard errors (plus a floor where roulette-free parts have zero variance).
    assert abs(totals.mean().item() - exact) < 4 * se.item() + 1e-4 * exact


def test_furnace_is_exact_without_roulette():
    """BSDF sampling in the diffuse furnace is zero-variance: every path sums the series exactly.

    (With NEE the pdfs of both techniques are cos / pi on a sphere, so MIS is
    zero-variance too, up to the ray-origin offset on grazing chords.)"""
    scene = furnace_scene(albedo=0.7, max_depth=12, rr_depth=100)
    exact = (1 - 0.7 ** 12) / 0.3
    totals = path_totals(scene, "path", 2000, seed=1)[0]
    torch.testing.assert_close(totals, torch.full_like(totals, exact), rtol=2e-4, atol=0)
    totals = path_totals(scene, "path_mis", 2000, seed=1)[0]
    assert ((totals - exact).abs() < 2e-4 * exact).float().mean() > 0.97


def test_furnace_rough_conductor_energy():
    """A white rough conductor loses energy to shadowing: strictly below the lossless bound."""
    scene = furnace_scene(material={"type": "roughconductor", "alpha": 0.5}, max_depth=30)
    a = path_totals(scene, "path", 20_000, seed=2)[0][:, 0]
    b = path_totals(scene, "path_mis", 20_000, seed=3)[0][:, 0]
    se = math.sqrt(a.var() / len(a) + b.var() / len(b))
    assert abs(a.mean() - b.mean()) < 4 * se
    assert 1.0 < a.mean() < 30.0


@pytest.mark.parametrize("name", ["path", "path_mis"])
def test_form_factor_direct_lighting_at_a_point(name):
    """rho / pi * E(x) with E the closed-form irradiance under a rectangle, at fixed film points."""
    scene = form_factor_scene()
    cam = scene.camera
    for film_pt in ([0.5, 0.5], [0.2, 0.7], [0.8, 0.3]):
        n = 40_000
        integ = get_integrator(name)
        u = torch.rand(n, integ.dimension(scene), generator=torch.Generator().manual_seed(11))
        u[:, :2] = torch.tensor(film_pt)
        _, value, _ = integ.trace(scene, u)
        o, d = cam.generate_ray(u[:1, :2])
        x = o - d * (o[:, 1:2] / d[:, 1:2])            # where the ray meets the floor y = 0
        exact = 0.5 / math.pi * form_factor_irradiance(x[:, 0].double(), x[:, 2].double()).item()
        v = value[:, 0].double()
        assert abs(v.mean().item() - exact) < 4 * v.std().item() / math.sqrt(n) + 1e-6


def test_form_factor_light_tracing_per_pixel():
    """Light tracing splats match the pixel-averaged closed form, pixel by pixel (chi-square)."""
    scene = form_factor_scene(res=8)
    cam = scene.camera
    mean, var = pixel_stats(scene, "light", 400_000, seed=5)
    # Box-filtered exact pixel values: average the closed form over 16 x 16 points per pixel.
    k = (torch.arange(16, dtype=torch.float64) + 0.5) / 16
    w, h = cam.width, cam.height
    col, row = torch.meshgrid(torch.arange(w), torch.arange(h), indexing="xy")
    s = ((col.reshape(-1, 1, 1) + k[None, :, None]) / w).expand(-1, 16, 16).reshape(-1)
    t = ((row.reshape(-1, 1, 1) + k[None, None, :]) / h).expand(-1, 16, 16).reshape(-1)
    o, d = cam.generate_ray(torch.stack([s, t], -1).float())
    x = o.double() - d.double() * (o[:, 1:2].double() / d[:, 1:2].double())
    exact = (0.5 / math.pi * form_factor_irradiance(x[:, 0], x[:, 2])).reshape(w * h, 256).mean(1)
    z = (mean[:, 0] - exact) / var[:, 0].sqrt().clamp_min(1e-12)
    # 64 pixels: mean z^2 within 4 standard errors of 1 (sd of mean z^2 is sqrt(2/64)).
    assert abs((z ** 2).mean().item() - 1) < 4 * math.sqrt(2 / 64)
    assert z.abs().max() < 5


@pytest.fixture(scope="module")
def cornell_small():
    scene = load_scene("configs/scenes/cornell_box.yaml")
    from diffusion_course.render.camera import PinholeCamera
    scene.camera = PinholeCamera([0, 0, 3.9], [0, 0, 0], [0, 1, 0], 39.3077, [12, 12])
    return scene


def _blocks(x, res, k):
    """Sum ``(res * res, 3)`` pixel values over ``k x k`` blocks: ``((res / k)^2, 3)``."""
    m = res // k
    return x.reshape(m, k, m, k, 3).sum((1, 3)).reshape(m * m, 3)


def test_cornell_box_integrators_agree(cornell_small):
    """Path tracing with and without MIS and light tracing agree, overall and locally."""
    stats = {name: pixel_stats(cornell_small, name, n, seed=i)
             for i, (name, n) in enumerate([("path", 80_000), ("path_mis", 40_000), ("light", 60_000)])}
    ref_mean, ref_var = stats["path_mis"]
    for name, block in (("path", 6), ("light", 2)):
        mean, var = stats[name]
        joint = var + ref_var
        # Image means within 4 joint standard errors (pixels are independent).
        diff = (mean - ref_mean).sum(0)
        assert (diff.abs() < 4 * joint.sum(0).sqrt()).all(), name
        # Locally: the values are heavy-tailed (rare light hits for BSDF sampling, rare
        # large splats for light tracing), so z-scores are taken over pixel blocks
        # (6 x 6 and 2 x 2), where the sums are close to Gaussian: 15 seeds pass.
        z = (_blocks(mean - ref_mean, 12, block) / _blocks(joint, 12, block).sqrt().clamp_min(1e-12))
        # Mean z^2 within 4 standard errors (sqrt(2 / count)) of 1, no |z| beyond 5.
        assert abs((z ** 2).mean().item() - 1) < 4 * math.sqrt(2 / z.numel()), name
        assert z.abs().max() < 5, name


def test_pruned_and_forced_runs_agree(cornell_small):
    """Forcing every feature on changes the code path, not the numbers (same u)."""
    u = torch.rand(3000, path_dimension(8, True), generator=torch.Generator().manual_seed(0))
    a = path_trace(cornell_small, u)[1]
    b = path_trace(cornell_small, u, features=Features.everything())[1]
    torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)


def _trap(monkeypatch, calls, raise_):
    from diffusion_course.render import geometry, lights, materials, scene
    targets = [(materials.Dielectric, "sample"), (materials.Mirror, "sample"),
               (materials.RoughConductor, "sample"), (materials.RoughConductor, "eval"),
               (materials.RoughConductor, "pdf"), (scene.NormalWaves, "shading_normal"),
               (lights.Lights, "sun_escaped"), (geometry.Geometry, "_sphere_t"),
               (materials, "_scatter")]
    for owner, attr in targets:
        orig = getattr(owner, attr)
        label = f"{getattr(owner, '__name__', owner)}.{attr}"

        def spy(*a, _orig=orig, _name=label, **k):
            calls.append(_name)
            if raise_:
                raise AssertionError(f"{_name} reached")
            return _orig(*a, **k)
        monkeypatch.setattr(owner, attr, staticmethod(spy) if owner is materials else spy)


def test_diffuse_only_scene_runs_only_what_it_needs(cornell_small, monkeypatch):
    """The Cornell box (diffuse, one area light, no spheres) never reaches dielectric, mirror,
    microfacet, normal-perturbation, sun or sphere code, nor the per-kind dispatch."""
    calls = []
    _trap(monkeypatch, calls, raise_=True)
    for name in INTEGRATORS:
        integ = get_integrator(name)
        u = torch.rand(2000, integ.dimension(cornell_small))
        integ.trace(cornell_small, u)
    assert calls == []


def test_forced_features_do_reach_the_other_code(cornell_small, monkeypatch):
    """The spy above can fail: forcing every feature on reaches the trapped functions."""
    calls = []
    _trap(monkeypatch, calls, raise_=False)
    integ = get_integrator("path_mis")
    integ.trace(cornell_small, torch.rand(500, integ.dimension(cornell_small)),
                features=Features.everything())
    assert {"Dielectric.sample", "NormalWaves.shading_normal", "Lights.sun_escaped"} <= set(calls)


def test_paths_are_deterministic_functions_of_u_and_differentiable(cornell_small):
    u = torch.rand(256, path_dimension(8, True), generator=torch.Generator().manual_seed(3),
                   dtype=torch.float32)
    a = path_trace(cornell_small, u)[1]
    b = path_trace(cornell_small, u.clone())[1]
    assert torch.equal(a, b)
    # The value is differentiable in u where the path is: autograd through the
    # direct-lighting path of the form-factor scene (float64) matches central
    # differences in the two numbers that place the light sample.
    scene = form_factor_scene(dtype=torch.float64)
    u = torch.rand(64, path_dimension(2, True), generator=torch.Generator().manual_seed(4),
                   dtype=torch.float64)
    u[:, 7:9] = u[:, 7:9] * 0.8 + 0.1                # away from the light's edges
    u.requires_grad_(True)
    val = path_trace(scene, u, nee=True, heuristic="balance")[1][:, 0]
    (g,) = torch.autograd.grad(val.sum(), u)
    assert torch.isfinite(g).all()
    h = 1e-6
    for k in (7, 8):
        du = torch.zeros_like(u)
        du[:, k] = h
        with torch.no_grad():
            fd = (path_trace(scene, u + du, heuristic="balance")[1][:, 0]
                  - path_trace(scene, u - du, heuristic="balance")[1][:, 0]) / (2 * h)
        torch.testing.assert_close(g[:, k], fd, rtol=1e-4, atol=1e-7)
    assert g[:, 7:9].abs().sum() > 0


@pytest.mark.parametrize("light", ["sun", "point"])
@pytest.mark.parametrize("name", ["path_mis", "light"])
def test_sun_and_point_light_over_a_plane(light, name):
    """A diffuse plane under the sun (irradiance E at angle theta) shows rho / pi * E cos(theta);
    under a point light of intensity I, rho / pi * I cos / d^2. Per pixel, pixel-centre values."""
    from diffusion_course.render.loader import scene_from_dict
    lights = ([{"type": "sun", "direction": [0.3, -1.0, 0.2], "irradiance": 2.0, "angular_diameter": 2.0}]
              if light == "sun" else [{"type": "point", "position": [0.2, 1.0, 0.1], "intensity": 3.0}])
    scene = scene_from_dict({
        "camera": {"position": [0, 3, 1], "target": [0, 0, 0], "fov": 30, "resolution": [6, 6]},
        "materials": {"w": {"type": "diffuse", "reflectance": 0.6}},
        "shapes": [{"type": "rectangle", "material": "w",
                    "to_world": [{"rotate": {"axis": [1, 0, 0], "angle": -90}}, {"scale": 5}]}],
        "lights": lights, "render": {"max_depth": 2}})
    cam = scene.camera
    n = 60_000 if name == "light" else 20_000
    mean, var = pixel_stats(scene, name, n, seed=9)
    k = (torch.arange(8, dtype=torch.float64) + 0.5) / 8
    col, row = torch.meshgrid(torch.arange(6), torch.arange(6), indexing="xy")
    s = ((col.reshape(-1, 1, 1) + k[None, :, None]) / 6).expand(-1, 8, 8).reshape(-1)
    t = ((row.reshape(-1, 1, 1) + k[None, None, :]) / 6).expand(-1, 8, 8).reshape(-1)
    o, d = cam.generate_ray(torch.stack([s, t], -1).float())
    x = (o.double() - d.double() * (o[:, 1:2].double() / d[:, 1:2].double()))
    if light == "sun":
        down = torch.nn.functional.normalize(torch.tensor([0.3, -1.0, 0.2], dtype=torch.float64), dim=0)
        exact = torch.full((len(x),), 0.6 / math.pi * 2.0 * -down[1].item(), dtype=torch.float64)
    else:
        v = torch.tensor([0.2, 1.0, 0.1], dtype=torch.float64) - x
        d2 = (v * v).sum(-1)
        exact = 0.6 / math.pi * 3.0 * (v[:, 1] / d2.sqrt()) / d2
    exact = exact.reshape(36, 64).mean(1)
    z = (mean[:, 0] - exact) / var[:, 0].sqrt().clamp_min(1e-12)
    # 36 pixels: mean z^2 within 4 standard errors of 1, none beyond 5 sigma.
    assert abs((z ** 2).mean().item() - 1) < 4 * math.sqrt(2 / 36) and z.abs().max() < 5


def test_shading_normals_light_tracing_matches_path_tracing():
    """A diffuse plane with wavy shading normals under a point light: light tracing needs
    Veach's adjoint correction for shading normals to agree with path tracing."""
    from diffusion_course.render.loader import scene_from_dict
    scene = scene_from_dict({
        "camera": {"position": [0, 2.5, 1.5], "target": [0, 0, 0], "fov": 35, "resolution": [12, 12]},
        "materials": {"w": {"type": "diffuse", "reflectance": 0.7, "normal_waves": [
            {"amplitude": 0.08, "wavelength": 0.6, "direction": [1, 0, 0.3]},
            {"amplitude": 0.05, "wavelength": 0.4, "direction": [-0.2, 0, 1]}]}},
        "shapes": [{"type": "rectangle", "material": "w",
                    "to_world": [{"rotate": {"axis": [1, 0, 0], "angle": -90}}, {"scale": 4}]}],
        "lights": [{"type": "point", "position": [0.5, 1.2, -0.3], "intensity": 2.0}],
        "render": {"max_depth": 2}})
    assert scene.features.normal_waves
    a_mean, a_var = pixel_stats(scene, "path_mis", 30_000, seed=1)
    b_mean, b_var = pixel_stats(scene, "light", 60_000, seed=2)
    z = _blocks(b_mean - a_mean, 12, 2) / _blocks(a_var + b_var, 12, 2).sqrt().clamp_min(1e-12)
    # 108 block values: mean z^2 within 4 standard errors of 1, none beyond 5 sigma.
    assert abs((z ** 2).mean().item() - 1) < 4 * math.sqrt(2 / z.numel()) and z.abs().max() < 5
    # The waves matter: the image differs from the flat plane's by far more than the noise.
    flat = scene_from_dict({**{"camera": {"position": [0, 2.5, 1.5], "target": [0, 0, 0], "fov": 35,
                                          "resolution": [12, 12]}},
                            "materials": {"w": {"type": "diffuse", "reflectance": 0.7}},
                            "shapes": [{"type": "rectangle", "material": "w",
                                        "to_world": [{"rotate": {"axis": [1, 0, 0], "angle": -90}},
                                                     {"scale": 4}]}],
                            "lights": [{"type": "point", "position": [0.5, 1.2, -0.3], "intensity": 2.0}],
                            "render": {"max_depth": 2}})
    f_mean, f_var = pixel_stats(flat, "path_mis", 30_000, seed=3)
    zf = (f_mean - a_mean) / (f_var + a_var).sqrt().clamp_min(1e-12)
    assert (zf ** 2).mean() > 10


@pytest.mark.slow
def test_cornell_box_light_tracing_agrees_precisely(cornell_small):
    """Ten times the samples of the fast agreement test: sensitive enough to catch a
    missing cosine in the sensor importance (mean z^2 near 6 with that bug planted)."""
    ref_mean, ref_var = pixel_stats(cornell_small, "path_mis", 400_000, seed=21)
    mean, var = pixel_stats(cornell_small, "light", 600_000, seed=22)
    z = _blocks(mean - ref_mean, 12, 2) / _blocks(var + ref_var, 12, 2).sqrt().clamp_min(1e-12)
    # 108 block values: mean z^2 within 4 standard errors of 1, none beyond 5 sigma.
    assert abs((z ** 2).mean().item() - 1) < 4 * math.sqrt(2 / z.numel()) and z.abs().max() < 5
