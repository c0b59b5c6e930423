"""Scale-robust geometry: a scene renders the same at any size, tiny shapes load.

Scaling every length of a scene (shapes and camera) by ``s`` leaves the image
unchanged: radiance is scale-free, and every density and geometric factor of
a path is a ratio of lengths. The renderer reproduces that only if its ray
offsets and degeneracy thresholds are relative (geometry.py). Before they
were, the Cornell box at 1e-4 was several percent off and a 1e-6 x 1e-6 light
was rejected as zero-area.
"""

import copy

import pytest
import torch
import yaml

from diffusion_course.render.loader import load_scene, scene_from_dict
from diffusion_course.render.render import render

CORNELL = yaml.safe_load(open("configs/scenes/cornell_box.yaml"))


def scaled_cornell(s: float, res: int = 32):
    """The Cornell box with every length times ``s``."""
    d = copy.deepcopy(CORNELL)
    d["camera"]["position"] = [s * x for x in d["camera"]["position"]]
    d["camera"]["target"] = [s * x for x in d["camera"]["target"]]
    d["camera"]["resolution"] = [res, res]
    for shape in d["shapes"]:
        shape["to_world"] = [{"scale": s}] + shape.get("to_world", [])
    return scene_from_dict(d)


@pytest.mark.parametrize("integrator", ["path_mis", "light"])
def test_cornell_box_renders_the_same_at_every_scale(integrator):
    """Image means at scales 1e-6 ... 1e6 agree within 0.1 % on common random numbers.

    With the same seed every scale traces the same primary samples, so the
    images differ only where float32 rounding (which a non-power-of-two scale
    changes) flips a discrete outcome: a ray grazing an edge, a roulette test
    at its threshold. Measured: about 1e-7 relative. The image mean's own Monte
    Carlo standard error here is about 1 % (16 spp, 32 x 32), so without common
    random numbers 0.1 % would need a hundred times the samples; with them it is
    a tolerance with a wide margin that a scale-dependent bias still fails
    (absolute offsets gave -30 % at 1e-6 for path_mis, -49 % for the light tracer).
    """
    means = {}
    for s in (1e-6, 1e-3, 1.0, 1e3, 1e6):
        img = render(scaled_cornell(s), integrator, spp=16, seed=3, workers=1).image
        assert torch.isfinite(img).all()
        means[s] = img.double().mean().item()
    for s, m in means.items():
        assert abs(m / means[1.0] - 1.0) < 1e-3, (s, means)


def test_a_tiny_light_loads_and_lights_like_its_closed_form():
    """A 1e-6 x 1e-6 light at height 1 over a unit-size floor: next-event estimation's
    weight is ``L A cos_l cos_p / d^2`` over the solid angle, exactly for a light this
    small (the light's extent changes cos and d by 1e-6 relative)."""
    side, radiance = 1e-6, 1e12
    d = {"camera": {"position": [0, 3, 3], "target": [0, 0, 0], "fov": 40, "resolution": [8, 8]},
         "materials": {"w": {"type": "diffuse", "reflectance": 0.5}},
         "shapes": [{"type": "rectangle", "material": "w", "emission": radiance,
                     "to_world": [{"translate": [0, 1, 0]}, {"rotate": {"axis": [1, 0, 0], "angle": 90}},
                                  {"scale": side / 2}]},
                    {"type": "rectangle", "material": "w",
                     "to_world": [{"rotate": {"axis": [1, 0, 0], "angle": -90}}]}]}
    scene = scene_from_dict(d)
    area = side * side
    assert abs(scene.geometry.areas[0].item() / area - 1) < 1e-5
    g = torch.Generator().manual_seed(0)
    n = 1000
    p = torch.cat([torch.rand(n, 1, generator=g) - 0.5, torch.zeros(n, 1),
                   torch.rand(n, 1, generator=g) - 0.5], 1)
    ls = scene.lights.sample_li(p, torch.rand(n, 3, generator=g), scene.features.emitters)
    v = torch.tensor([0.0, 1.0, 0.0]) - p
    d2 = (v * v).sum(-1)
    cos = v[:, 1] / d2.sqrt()
    # Incident radiance / pdf times cos_p is the irradiance L A cos_l cos_p / d^2 (cos_l = cos_p).
    expected = radiance * area * cos * cos / d2
    torch.testing.assert_close(ls.weight[:, 0] * cos, expected, rtol=1e-3, atol=0)
    img = render(scene, "path_mis", spp=4, workers=1).image
    assert torch.isfinite(img).all() and img.mean() > 0


def test_a_shape_below_float32_resolution_fails_by_name():
    d = copy.deepcopy(CORNELL)
    d["shapes"].append({"type": "rectangle", "material": "white",
                        "to_world": [{"scale": 1e-9}]})
    with pytest.raises(ValueError, match=r"shapes\[8\]: zero-area .* extent"):
        scene_from_dict(d)
    d["shapes"][-1] = {"type": "sphere", "material": "white", "center": [0, 0, 0], "radius": 1e-9}
    with pytest.raises(ValueError, match=r"shapes\[8\]\.radius: .* extent"):
        scene_from_dict(d)


@pytest.mark.parametrize("missing", ["radius", "center"])
def test_a_sphere_without_radius_or_center_is_an_error_naming_it(missing):
    d = copy.deepcopy(CORNELL)
    sphere = {"type": "sphere", "material": "white", "center": [0, 0, 0], "radius": 0.2}
    del sphere[missing]
    d["shapes"].append(sphere)
    with pytest.raises(ValueError, match=rf"shapes\[8\]\.{missing}: missing"):
        scene_from_dict(d)


def test_stored_scenes_still_load():
    for name in ("cornell_box", "cornell_spheres", "pool"):
        assert load_scene(f"configs/scenes/{name}.yaml").geometry.num_primitives > 0
