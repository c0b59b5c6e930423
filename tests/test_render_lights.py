"""Emitter selection by power and solid-angle sampling of sphere lights.

Oracles: irradiance from a sphere light in closed form (``pi L sin^2 theta_max``
at a point facing its centre), the normalization of the NEE density
(``integral of pdf_li over all directions = 1`` when nothing occludes), the
agreement of ``sample_li``'s density with ``pdf_li_area`` on its own samples,
and, for selection by power, the same image mean as the uniform choice with a
lower variance. Tolerances are k standard errors, stated where used.
"""

import math
import warnings

import pytest
import torch

from diffusion_course.render import geometry as geometry_module
from diffusion_course.render.film import get_integrator
from diffusion_course.render.loader import load_scene, scene_from_dict
from diffusion_course.render.render import render
from diffusion_course.render.sampling import square_to_uniform_sphere

FLOOR = {"type": "rectangle", "material": "w",
         "to_world": [{"rotate": {"axis": [1, 0, 0], "angle": -90}}, {"scale": 2}]}


def _down_light(x, radiance, half=0.1):
    return {"type": "rectangle", "material": "w", "emission": radiance,
            "to_world": [{"translate": [x, 1, 0]}, {"rotate": {"axis": [1, 0, 0], "angle": 90}},
                         {"scale": half}]}


def _scene(shapes, res=16, max_depth=2):
    return scene_from_dict({
        "camera": {"position": [0, 2.5, 2.5], "target": [0, 0, 0], "fov": 50, "resolution": [res, res]},
        "materials": {"w": {"type": "diffuse", "reflectance": 0.5}},
        "shapes": shapes, "render": {"max_depth": max_depth}})


def _sphere_light_scene(flip=False):
    return _scene([FLOOR, {"type": "sphere", "material": "w", "center": [0.3, 1.0, 0.2],
                           "radius": 0.25, "emission": 4.0, "flip": flip},
                   _down_light(-0.5, 10.0)])


def test_selection_follows_power():
    scene = _scene([FLOOR, _down_light(-0.5, 100.0), _down_light(0.5, 1.0)])
    torch.testing.assert_close(scene.lights.select_pdf, torch.tensor([100.0, 1.0]) / 101.0)
    lone = load_scene("configs/scenes/cornell_box.yaml").lights
    assert lone.select_pdf.tolist() == [1.0]


def test_power_selection_is_unbiased_and_lowers_variance():
    """One light 100x brighter than the other: choosing by power gives the same image
    mean as the uniform choice (within 4 standard errors of their difference) and a
    per-path variance several times lower (the dim light's rows no longer waste half
    the samples)."""
    scene = _scene([FLOOR, _down_light(-0.5, 100.0), _down_light(0.5, 1.0)])
    integ = get_integrator("path_mis")
    n = 60_000
    u = torch.rand(n, integ.dimension(scene), generator=torch.Generator().manual_seed(0))
    values = {}
    for name, weights in (("power", scene.lights.power), ("uniform", torch.ones(2))):
        scene.lights.set_selection(weights)
        values[name] = integ.trace(scene, u)[1].double().mean(-1)
    a, b = values["power"], values["uniform"]
    se = math.sqrt(float(a.var() + b.var()) / n)
    assert abs(float(a.mean() - b.mean())) < 4 * se
    assert float(a.var()) < 0.5 * float(b.var())


def test_sphere_light_irradiance_matches_the_closed_form():
    """E = pi L sin^2(theta_max) at points facing the sphere's centre: the NEE estimate
    (weight times cos) averages to it within 4 standard errors; solid-angle sampling has
    a far lower variance there than sampling the sphere's area uniformly would."""
    scene = _sphere_light_scene()
    lights = scene.lights
    n = 40_000
    g = torch.Generator().manual_seed(1)
    c, r, radiance = torch.tensor([0.3, 1.0, 0.2]), 0.25, 4.0
    p = torch.tensor([0.2, 0.0, 0.1]).expand(n, 3)
    axis = (c - p[0]) / (c - p[0]).norm()
    # Both lights are one primitive each: emitter e is area_prims[e]. The sphere only:
    lights.set_selection((lights.area_prims >= scene.geometry.num_planar).float())
    ls = lights.sample_li(p, torch.rand(n, 3, generator=g), ("area",), spheres=True)
    est = (ls.weight[:, 0] * (ls.wi @ axis).clamp_min(0)).double()
    exact = math.pi * radiance * (r / float((c - p[0]).norm())) ** 2
    se = float(est.std()) / math.sqrt(n)
    assert abs(float(est.mean()) - exact) < 4 * se + 1e-6 * exact
    assert float(est.std()) < 0.05 * exact           # uniform-area sampling: about 1.1x E
    # Every sampled point is on the sphere's visible cap, in the cone.
    torch.testing.assert_close((ls.point - c).norm(dim=-1), torch.full((n,), r), atol=1e-5, rtol=0)
    assert bool(((ls.point - p) * (ls.point - c)).sum(-1).le(1e-6).all())


@pytest.mark.parametrize("flip", [False, True])
def test_nee_density_agrees_with_pdf_li_and_integrates_to_one(flip):
    """``sample_li``'s density equals ``pdf_li_area`` at its own samples, and the
    solid-angle density integrates to one over the sphere of directions: mean of
    ``4 pi pdf_li`` over uniform directions is 1 within 4 standard errors (from a
    point that sees both lights whole; a flipped sphere light is area sampled)."""
    scene = _sphere_light_scene(flip)
    lights, geom = scene.lights, scene.geometry
    n = 200_000
    g = torch.Generator().manual_seed(2)
    p = torch.tensor([0.0, 0.0, 0.0]).expand(n, 3) + torch.tensor([0.0, 1e-3, 0.0])
    ls = lights.sample_li(p, torch.rand(n, 3, generator=g), ("area",), spheres=True)
    t, prim = geom.intersect(p, ls.wi)
    ok = ls.pdf > 0
    pdf = lights.pdf_li_area(p[ok], ls.point[ok], ls.normal[ok], prim[ok])
    torch.testing.assert_close(pdf, ls.pdf[ok], rtol=2e-3, atol=0)
    d = square_to_uniform_sphere(torch.rand(n, 2, generator=g))
    t, prim = geom.intersect(p, d)
    on_light = (prim >= 0) & lights.emits[prim.clamp(min=0)]
    y = p + t.clamp(max=1e3)[:, None] * d
    ny = geom.normal(y, prim.clamp(min=0))
    val = torch.where(on_light, 4 * math.pi * lights.pdf_li_area(p, y, ny, prim.clamp(min=0)),
                      torch.zeros(n)).double()
    se = float(val.std()) / math.sqrt(n)
    assert abs(float(val.mean()) - 1.0) < 4 * se


def test_no_sphere_point_is_drawn_when_no_light_is_a_sphere(monkeypatch):
    """The glass-and-mirror Cornell box has spheres, but its only light is a rectangle:
    next-event estimation never warps a sample onto a sphere. (The spy can fail: on
    a scene with a sphere light it is called.)"""
    calls = []
    real = geometry_module.square_to_uniform_sphere
    monkeypatch.setattr(geometry_module, "square_to_uniform_sphere",
                        lambda u: calls.append(1) or real(u))
    scene = load_scene("configs/scenes/cornell_spheres.yaml")
    get_integrator("path_mis").trace(scene, torch.rand(256, get_integrator("path_mis").dimension(scene)))
    assert not calls
    furnace = _sphere_light_scene(flip=True)       # seen from inside: area sampled
    get_integrator("path_mis").trace(furnace, torch.rand(256, get_integrator("path_mis").dimension(furnace)))
    assert calls


def test_light_tracer_warns_when_pixels_see_only_delta_surfaces():
    mirror_only = scene_from_dict({
        "camera": {"position": [0, 1, 3], "target": [0, 0, 0], "fov": 40, "resolution": [8, 8]},
        "materials": {"m": {"type": "mirror"}, "w": {"type": "diffuse", "reflectance": 0.5}},
        "shapes": [{"type": "rectangle", "material": "m",
                    "to_world": [{"rotate": {"axis": [1, 0, 0], "angle": -90}}, {"scale": 20}]},
                   {"type": "sphere", "material": "w", "center": [0, 3, 5], "radius": 0.5,
                    "emission": 1.0}]})
    with pytest.warns(UserWarning, match="only delta"):
        img = render(mirror_only, "light", spp=1, workers=1).image
    assert float(img.sum()) == 0.0                    # what the warning is about
    with warnings.catch_warnings():
        warnings.simplefilter("error")                # a diffuse scene: no warning
        render(_scene([FLOOR, _down_light(0.0, 1.0)], res=8), "light", spp=1, workers=1)


@pytest.mark.parametrize("diameter", [0.53, 0.01])
def test_small_suns_give_their_irradiance_exactly(diameter):
    """A sun of irradiance E over a plane tilted by theta: every NEE sample's weight
    times its cosine is E cos(theta) up to the cone's width (the weight is L / pdf =
    2 E / (1 + cos alpha), no Monte Carlo error), and every sampled direction is
    inside the cone by ``sun_escaped``'s test with the same density. At 0.01 degrees
    ``1 - cos`` is below float32's resolution: computed from the cosine, the density
    was infinite."""
    theta = math.radians(30)
    d = {"camera": {"position": [0, 2, 3], "target": [0, 0, 0], "fov": 40, "resolution": [8, 8]},
         "materials": {"w": {"type": "diffuse", "reflectance": 0.5}},
         "shapes": [FLOOR],
         "lights": [{"type": "sun", "direction": [math.sin(theta), -math.cos(theta), 0],
                     "irradiance": 2.0, "angular_diameter": diameter}]}
    lights = scene_from_dict(d).lights
    n = 4000
    p = torch.zeros(n, 3)
    ls = lights.sample_li(p, torch.rand(n, 3, generator=torch.Generator().manual_seed(3)), ("sun",))
    alpha = math.radians(diameter) / 2
    got = ls.weight[:, 0].double() * ls.wi[:, 1].double()
    assert float((got / (2.0 * math.cos(theta)) - 1).abs().max()) < 2 * alpha + 1e-5
    le, pdf = lights.sun_escaped(ls.wi)
    inside = le[:, 0] > 0
    # (float32 directions carry ~1e-7 rad of rounding: a sliver at the rim, 1e-7 / alpha
    # wide in relative terms, may fall outside; the old cosine test lost them all.)
    assert float(inside.float().mean()) > 0.99
    torch.testing.assert_close(pdf[inside], ls.pdf[inside], rtol=1e-6, atol=0)


def _path_totals(scene, name, n, seed):
    """Per-path contributions to the image mean ``(n,)`` (light paths: all their splats)."""
    integ = get_integrator(name)
    u = torch.rand(n, integ.dimension(scene), generator=torch.Generator().manual_seed(seed))
    _, value, path = integ.trace(scene, u)
    return torch.zeros(n, dtype=torch.float64).index_add_(0, path, value.double().mean(-1))


@pytest.mark.parametrize("name", ["path_mis", "light"])
def test_a_two_sided_light_is_its_two_sides_added(name):
    """Emission is linear: the image of a two-sided light between a floor and a ceiling
    is the image with its front side plus the image with its back side (the same
    geometry flipped), within 4 standard errors of the difference (independent runs)."""
    def room(**light):
        return _scene([FLOOR,
                       {"type": "rectangle", "material": "w",
                        "to_world": [{"translate": [0, 2, 0]}, {"rotate": {"axis": [1, 0, 0], "angle": 90}},
                                     {"scale": 2}]},
                       dict(_down_light(0.0, 5.0, half=0.3), **light)], res=8, max_depth=3)
    n = 40_000
    two = _path_totals(room(two_sided=True), name, n, 0)
    front = _path_totals(room(), name, n, 1)
    back = _path_totals(room(flip=True), name, n, 2)
    assert room(two_sided=True).lights.two_sided and not room().lights.two_sided
    diff = float(two.mean() - front.mean() - back.mean())
    se = math.sqrt(float(two.var() + front.var() + back.var()) / n)
    assert abs(diff) < 4 * se
    assert float(back.mean()) > 0.1 * float(front.mean())        # both sides really count


def test_two_sided_needs_an_emission():
    with pytest.raises(ValueError, match=r"shapes\[0\]\.two_sided"):
        _scene([dict(FLOOR, two_sided=True), _down_light(0.0, 1.0)])
