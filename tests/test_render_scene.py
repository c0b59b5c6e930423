"""Scene files: the shipped scenes load with the features they use; bad entries fail by name."""

import copy
import json

import pytest
import torch
import yaml

from diffusion_course.render.loader import load_scene, scene_from_dict

BASE = {
    "camera": {"position": [0, 1, 4], "target": [0, 0, 0], "fov": 40, "resolution": [8, 6]},
    "materials": {"white": {"type": "diffuse", "reflectance": 0.5}},
    "shapes": [{"type": "rectangle", "material": "white", "emission": 1.0,
                "to_world": [{"rotate": {"axis": [1, 0, 0], "angle": -90}}]}],
}


def test_shipped_scenes_load_with_their_features():
    cb = load_scene("configs/scenes/cornell_box.yaml")
    assert cb.features.materials == ("diffuse",) and cb.features.emitters == ("area",)
    assert not cb.features.spheres and not cb.features.normal_waves
    assert cb.geometry.num_planar == 6 + 12 and cb.camera.width == 128
    cs = load_scene("configs/scenes/cornell_spheres.yaml")
    assert set(cs.features.materials) == {"diffuse", "dielectric", "mirror"} and cs.features.spheres
    pool = load_scene("configs/scenes/pool.yaml")
    assert pool.features.emitters == ("sun",) and pool.features.normal_waves
    assert "roughconductor" in pool.features.materials


def test_cornell_geometry_matches_mitsuba_layout():
    cb = load_scene("configs/scenes/cornell_box.yaml")
    g = cb.geometry
    # The light: 0.46 x 0.38 at y = 0.99 facing down; the floor faces up at y = -1.
    assert abs(g.areas[0].item() - 0.46 * 0.38) < 1e-6
    torch.testing.assert_close(g.planar_normal[0], torch.tensor([0.0, -1.0, 0.0]), atol=1e-6, rtol=0)
    torch.testing.assert_close(g.planar_normal[1], torch.tensor([0.0, 1.0, 0.0]), atol=1e-6, rtol=0)
    # Box faces point outwards: from the box centre to each face centre is along the normal.
    centre = torch.tensor([0.335, -0.7, 0.38])
    faces = slice(6, 12)
    mid = g.origin[faces] + 0.5 * (g.e1[faces] + g.e2[faces])
    assert ((mid - centre) * g.planar_normal[faces]).sum(-1).min() > 0.29


def test_json_and_yaml_are_equivalent(tmp_path):
    (tmp_path / "s.json").write_text(json.dumps(BASE))
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(BASE))
    a, b = load_scene(tmp_path / "s.json"), load_scene(tmp_path / "s.yaml")
    assert torch.equal(a.geometry.origin, b.geometry.origin)


def _bad(mutate, match):
    d = copy.deepcopy(BASE)
    mutate(d)
    with pytest.raises(ValueError, match=match):
        scene_from_dict(d)


def test_invalid_entries_name_themselves():
    _bad(lambda d: d["shapes"][0].update(colour=1), r"shapes\[0\]: unknown key")
    _bad(lambda d: d["shapes"][0].update(material="gold"), r"shapes\[0\]\.material")
    _bad(lambda d: d["shapes"][0].update(type="torus"), r"shapes\[0\]\.type")
    _bad(lambda d: d["materials"].update(m={"type": "diffuse", "reflectance": 1.5}),
         r"materials\.m\.reflectance")
    _bad(lambda d: d["materials"].update(m={"type": "dielectric", "ior": -1}), r"materials\.m\.ior")
    _bad(lambda d: d["materials"].update(m={"type": "roughconductor", "alpha": 0}),
         r"materials\.m\.alpha")
    _bad(lambda d: d["camera"].update(fov=0), r"camera\.fov")
    _bad(lambda d: d["camera"].update(resolution=[8]), r"camera\.resolution")
    _bad(lambda d: d["camera"].update(target=[0, 1, 4]), r"camera\.target")
    _bad(lambda d: d["camera"].update(up=[0, -1, -4]), r"camera\.up")
    _bad(lambda d: d["shapes"][0].update(emission=[1, -1, 1]), r"shapes\[0\]\.emission")
    _bad(lambda d: d["shapes"][0].update(emission=float("nan")), r"shapes\[0\]\.emission")
    _bad(lambda d: d["shapes"][0].pop("emission"), "no emitter")
    _bad(lambda d: d.update(lights=[{"type": "sun", "direction": [0, -1, 0], "irradiance": 1,
                                     "angular_diameter": 0}]), r"lights\[0\]\.angular_diameter")
    _bad(lambda d: d.update(render={"max_depth": 0}), r"render\.max_depth")
    _bad(lambda d: d.update(extra=1), "scene: unknown key")


def test_degenerate_shapes_fail_at_load():
    _bad(lambda d: d["shapes"].append({"type": "rectangle", "material": "white", "origin": [0, 0, 0],
                                       "edge1": [1, 0, 0], "edge2": [2, 0, 0]}),
         r"shapes\[1\]: zero-area")
    _bad(lambda d: d["shapes"].append({"type": "sphere", "material": "white", "radius": 0.0}),
         r"shapes\[1\]\.radius")
    _bad(lambda d: d["shapes"].append({"type": "mesh", "material": "white",
                                       "vertices": [[0, 0, 0], [1, 0, 0], [2, 0, 0]],
                                       "faces": [[0, 1, 2]]}), r"shapes\[1\]\.faces\[0\]: zero-area")
    _bad(lambda d: d["shapes"].append({"type": "mesh", "material": "white",
                                       "vertices": [[0, 0, 0], [1, 0, 0]], "faces": [[0, 1, 5]]}),
         r"shapes\[1\]\.faces\[0\]")
    _bad(lambda d: d["shapes"][0].update(to_world=[{"scale": [1, 0, 1]}]), r"to_world\[0\]\.scale")
