"""Mitsuba 3 XML scene files: the same scene from XML and from YAML renders the same image.

The XML reader translates into the YAML scene description, so equality is
exact: the same primitives bit for bit, and bitwise-equal images on the same
seed. Every unsupported element or parameter is an error naming it.
"""

import copy
import math

import numpy as np
import pytest
import torch

from diffusion_course.render.loader import load_scene, scene_from_dict
from diffusion_course.render.mitsuba_xml import DIRECTIONAL_DIAMETER, xml_to_dict
from diffusion_course.render.render import render


def _same(a, b, integrators=("path_mis", "light")):
    for key in ("origin", "e1", "e2", "center", "radius"):
        assert torch.equal(getattr(a.geometry, key), getattr(b.geometry, key)), key
    for name in integrators:
        x = render(a, name, spp=1, seed=4, workers=1).image
        y = render(b, name, spp=1, seed=4, workers=1).image
        assert torch.equal(x, y), name


def test_cornell_box_from_xml_and_yaml_renders_the_same_image():
    xml = load_scene("configs/scenes/cornell_box.xml")
    yml = load_scene("configs/scenes/cornell_box.yaml")
    assert xml.max_depth == yml.max_depth == 8 and xml.rr_depth == 5
    assert xml.materials.names == yml.materials.names
    _same(xml, yml)


XML = """<scene version="3.0.0">
  <integrator type="ptracer"><integer name="max_depth" value="5"/></integrator>
  <sensor type="perspective">
    <float name="fov" value="30"/> <string name="fov_axis" value="y"/>
    <transform name="to_world"><lookat origin="0, 1, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
    <film type="hdrfilm"><integer name="width" value="24"/><integer name="height" value="16"/></film>
  </sensor>
  <bsdf type="diffuse" id="floor"><rgb name="reflectance" value="0.6, 0.5, 0.4"/></bsdf>
  <bsdf type="roughconductor" id="metal">
    <float name="alpha" value="0.2"/>
    <rgb name="eta" value="0.2, 0.9, 1.1"/> <rgb name="k" value="3.9, 2.4, 2.1"/>
  </bsdf>
  <shape type="rectangle">
    <transform name="to_world"><scale value="3"/><rotate x="1" angle="-90"/></transform>
    <ref id="floor"/>
  </shape>
  <shape type="sphere">
    <point name="center" x="-0.6" y="0.4" z="0"/> <float name="radius" value="0.4"/>
    <bsdf type="dielectric"><float name="int_ior" value="1.5"/><string name="ext_ior" value="water"/></bsdf>
  </shape>
  <shape type="sphere">
    <point name="center" value="0.7, 0.3, 0.2"/> <float name="radius" value="0.3"/>
    <bsdf type="conductor"><string name="material" value="none"/></bsdf>
  </shape>
  <shape type="ply">
    <string name="filename" value="prism.ply"/>
    <transform name="to_world"><scale value="0.5"/><translate x="0.1" y="0.01" z="0.8"/></transform>
    <ref id="metal"/>
  </shape>
  <shape type="rectangle">
    <boolean name="flip_normals" value="true"/>
    <transform name="to_world"><rotate x="1" angle="-90"/><translate y="2"/></transform>
    <emitter type="area"><rgb name="radiance" value="2, 2, 2"/></emitter>
  </shape>
  <emitter type="point"><point name="position" value="1, 2, 1"/><rgb name="intensity" value="3, 3, 3"/></emitter>
  <emitter type="directional"><vector name="direction" value="0, -1, -0.3"/><float name="irradiance" value="1.5"/></emitter>
</scene>
"""


def _prism_ply(path):
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype="<f4")
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    rec = np.zeros(4, np.dtype([("k", "u1"), ("i", "<i4", (3,))]))
    rec["k"], rec["i"] = 3, f
    header = ("ply\nformat binary_little_endian 1.0\nelement vertex 4\nproperty float x\n"
              "property float y\nproperty float z\nelement face 4\n"
              "property list uchar int vertex_indices\nend_header\n")
    path.write_bytes(header.encode() + v.tobytes() + rec.tobytes())


def test_every_supported_element_matches_its_yaml(tmp_path):
    _prism_ply(tmp_path / "prism.ply")
    (tmp_path / "s.xml").write_text(XML)
    xml = load_scene(tmp_path / "s.xml")
    yml = scene_from_dict({
        "camera": {"position": [0, 1, 4], "target": [0, 0, 0], "up": [0, 1, 0], "fov": 30,
                   "fov_axis": "y", "resolution": [24, 16]},
        "render": {"max_depth": 5},
        "materials": {"floor": {"type": "diffuse", "reflectance": [0.6, 0.5, 0.4]},
                      "metal": {"type": "roughconductor", "alpha": 0.2, "eta": [0.2, 0.9, 1.1],
                                "k": [3.9, 2.4, 2.1]},
                      "glass": {"type": "dielectric", "ior": 1.5, "ext_ior": 1.333},
                      "mirror": {"type": "mirror", "reflectance": 1.0},
                      "default": {"type": "diffuse", "reflectance": 0.5}},
        "shapes": [
            {"type": "rectangle", "material": "floor",
             "to_world": [{"rotate": {"axis": [1, 0, 0], "angle": -90}}, {"scale": 3}]},
            {"type": "sphere", "center": [-0.6, 0.4, 0], "radius": 0.4, "material": "glass"},
            {"type": "sphere", "center": [0.7, 0.3, 0.2], "radius": 0.3, "material": "mirror"},
            {"type": "ply", "filename": str(tmp_path / "prism.ply"), "material": "metal",
             "to_world": [{"translate": [0.1, 0.01, 0.8]}, {"scale": 0.5}]},
            {"type": "rectangle", "material": "default", "emission": 2.0, "flip": True,
             "to_world": [{"translate": [0, 2, 0]}, {"rotate": {"axis": [1, 0, 0], "angle": -90}}]}],
        "lights": [{"type": "point", "position": [1, 2, 1], "intensity": 3.0},
                   {"type": "sun", "direction": [0, -1, -0.3], "irradiance": 1.5,
                    "angular_diameter": DIRECTIONAL_DIAMETER}]})
    # fov measured vertically on a 24 x 16 film: tan(fov_x / 2) = tan(15 deg) * 24 / 16.
    assert math.isclose(xml.camera.tan_x, math.tan(math.radians(15)) * 1.5, rel_tol=1e-12)
    assert xml.features.emitters == ("area", "point", "sun") and xml.max_depth == 5
    glass = xml.materials.kinds["dielectric"].ior
    torch.testing.assert_close(glass, torch.tensor([1.5 / 1.333]))
    _same(xml, yml, ("path_mis",))


@pytest.mark.parametrize("old, new, match", [
    ('<bsdf type="diffuse" id="floor">', '<bsdf type="plastic" id="floor">', r"bsdf type 'plastic'"),
    ('<float name="alpha" value="0.2"/>', '<float name="alpha_u" value="0.2"/>',
     r"parameter 'alpha_u' is not supported"),
    ('<shape type="sphere">', '<shape type="disk">', r"shape type 'disk'"),
    ('<emitter type="point">', '<emitter type="spot">', r"emitter type 'spot'"),
    ('<integrator type="ptracer">', '<integrator type="bdpt">', r"integrator type 'bdpt'"),
    ('value="5"/></integrator>', 'value="-1"/></integrator>', r"no unbounded paths"),
    ('<film type="hdrfilm">', '<film type="hdrfilm"><rfilter type="gaussian"/>', r"box filter"),
    ('<scene version="3.0.0">', '<scene version="3.0.0"><include filename="x.xml"/>',
     r"element <include> is not supported"),
    ('<bsdf type="diffuse" id="floor">', '<bsdf type="twosided" id="floor"><bsdf type="diffuse"/>',
     r"nested <bsdf> is not supported"),
    ('<rgb name="reflectance" value="0.6, 0.5, 0.4"/>',
     '<texture type="bitmap" name="reflectance"/>', r"element <texture> is not supported"),
    ('<float name="fov" value="30"/>', '<float name="fov" value="$fov"/>', r"undefined parameter"),
    ('<string name="material" value="none"/>', '<string name="material" value="Au"/>',
     r"perfect mirror only"),
    ('<shape type="rectangle">\n    <transform name="to_world"><scale value="3"/>',
     '<shape type="rectangle">\n    <transform name="to_world"><shear value="3"/>', r"<shear> is not"),
])
def test_unsupported_xml_is_an_error_naming_it(tmp_path, old, new, match):
    _prism_ply(tmp_path / "prism.ply")
    assert old in XML
    (tmp_path / "s.xml").write_text(XML.replace(old, new, 1))
    with pytest.raises(ValueError, match=match):
        xml_to_dict(tmp_path / "s.xml")


def test_yaml_fov_axis_and_ext_ior():
    base = {"camera": {"position": [0, 0, 3], "target": [0, 0, 0], "fov": 40, "resolution": [30, 20]},
            "materials": {"g": {"type": "dielectric", "ior": 1.5, "ext_ior": 1.25}},
            "shapes": [{"type": "rectangle", "material": "g", "emission": 1.0}]}
    tan = math.tan(math.radians(20))
    for axis, tan_x in (("x", tan), ("y", tan * 1.5), ("smaller", tan * 1.5), ("larger", tan),
                        ("diagonal", tan * 30 / math.hypot(30, 20))):
        d = copy.deepcopy(base)
        d["camera"]["fov_axis"] = axis
        assert math.isclose(scene_from_dict(d).camera.tan_x, tan_x, rel_tol=1e-9), axis
    assert float(scene_from_dict(base).materials.kinds["dielectric"].ior) == pytest.approx(1.2)
    base["camera"]["fov_axis"] = "z"
    with pytest.raises(ValueError, match=r"camera\.fov_axis"):
        scene_from_dict(base)
