"""Stiff and extreme cases: grazing rays, rays leaving surfaces, total internal reflection,
huge and tiny emitters, pixels that see nothing: correct output, never NaN or inf."""

import math

import pytest
import torch
from test_render_helpers import form_factor_scene, furnace_scene, path_totals

from diffusion_course.render.film import get_integrator
from diffusion_course.render.geometry import offset_origin
from diffusion_course.render.loader import load_scene, scene_from_dict
from diffusion_course.render.render import render

INTEGRATORS = ["path", "path_mis", "light"]


def test_rays_leaving_a_surface_do_not_hit_it_again():
    """Spawned rays at every angle, down to grazing, never re-hit their own surface."""
    scene = load_scene("configs/scenes/cornell_box.yaml")
    g = scene.geometry
    n = 20_000
    gen = torch.Generator().manual_seed(0)
    p = torch.stack([torch.rand(n, generator=gen) * 1.8 - 0.9, torch.full((n,), -1.0),
                     torch.rand(n, generator=gen) * 1.8 - 0.9], -1)           # on the floor (prim 1)
    ng = torch.tensor([[0.0, 1.0, 0.0]]).expand(n, 3)
    elev = torch.logspace(-6, 0, n)                                          # down to 1e-6 rad
    phi = torch.rand(n, generator=gen) * 2 * math.pi
    d = torch.stack([torch.cos(elev) * torch.cos(phi), torch.sin(elev), torch.cos(elev) * torch.sin(phi)], -1)
    t, prim = g.intersect(offset_origin(p, ng, d), d)
    hit = prim >= 0                                # the rest leave through the open front
    assert (prim != 1).all() and hit.float().mean() > 0.5 and (t[hit] > 0).all()


def test_grazing_camera_rays_give_finite_images():
    d = {"camera": {"position": [0, 1e-4, 3], "target": [0, 1e-4, 0], "fov": 60, "resolution": [8, 8]},
         "materials": {"w": {"type": "diffuse", "reflectance": 0.8}},
         "shapes": [{"type": "rectangle", "material": "w",
                     "to_world": [{"rotate": {"axis": [1, 0, 0], "angle": -90}}, {"scale": 10}]},
                    {"type": "sphere", "center": [0, 2, 0], "radius": 0.5, "material": "w", "emission": 5}]}
    scene = scene_from_dict(d)
    for name in INTEGRATORS:
        img = render(scene, name, spp=4).image
        assert torch.isfinite(img).all() and (img >= 0).all()


def test_total_internal_reflection_inside_a_glass_sphere():
    """Camera inside a glass sphere in an emitting furnace: every path escapes eventually,
    and with no absorption the image is exactly the furnace radiance (energy is conserved:
    Fresnel + TIR, and the eta^2 radiance scaling in and out cancels)."""
    d = {"camera": {"position": [0, 0, 0], "target": [0, 0, -1], "fov": 60, "resolution": [4, 4]},
         "materials": {"glass": {"type": "dielectric", "ior": 1.5},
                       "black": {"type": "diffuse", "reflectance": 0.0}},
         "shapes": [{"type": "sphere", "center": [0, 0, 0], "radius": 0.5, "material": "glass"},
                    {"type": "sphere", "center": [0, 0, 0], "radius": 3.0, "material": "black", "flip": True, "emission": 2.0}],
         "render": {"max_depth": 200, "rr_depth": 200}}
    scene = scene_from_dict(d)
    totals = path_totals(scene, "path", 4000, seed=0)[0]
    # Radiance inside glass is eta^2 times the outside radiance (n^2 law): 2 * 1.5^2.
    # Paths lost at depth 200 are rare (TIR orbits are unstable): 1% slack.
    assert abs(totals[:, 0].mean().item() - 2.0 * 1.5 ** 2) < 0.01 * 4.5
    assert torch.isfinite(totals).all()


@pytest.mark.parametrize("radiance", [1e6, 1e-6])
@pytest.mark.parametrize("name", INTEGRATORS)
def test_extreme_emitters_scale_linearly(radiance, name):
    """Radiance 1e6 or 1e-6: the image is that factor times the radiance-1 image (same u)."""
    base = path_totals(form_factor_scene(radiance=1.0), name, 3000, seed=4)[0]
    big = path_totals(form_factor_scene(radiance=radiance), name, 3000, seed=4)[0]
    assert torch.isfinite(big).all()
    torch.testing.assert_close(big, base * radiance, rtol=1e-4, atol=1e-30)


def test_pixels_that_see_nothing_are_black():
    d = {"camera": {"position": [0, 0, 5], "target": [0, 0, 0], "fov": 30, "resolution": [16, 16]},
         "materials": {"w": {"type": "diffuse", "reflectance": 0.5}},
         "shapes": [{"type": "sphere", "center": [0, 0, 0], "radius": 0.5, "material": "w",
                     "emission": 1.0}]}
    scene = scene_from_dict(d)
    for name in INTEGRATORS:
        img = render(scene, name, spp=8).image
        assert torch.isfinite(img).all()
        assert (img[0, 0] == 0).all() and (img[-1, -1] == 0).all()          # corners: empty space
        assert img[8, 8, 0] > 0.5                                              # the sphere's centre


def test_invalid_render_requests():
    scene = furnace_scene()
    with pytest.raises(ValueError, match="spp"):
        render(scene, "path", spp=0)
    with pytest.raises(ValueError, match="exactly one"):
        render(scene, "path")
    with pytest.raises(ValueError, match="integrator"):
        render(scene, "no_such_integrator", spp=1)
    integ = get_integrator("path_mis")
    with pytest.raises(ValueError, match="u: expected shape"):
        integ.trace(scene, torch.rand(4, 3))
