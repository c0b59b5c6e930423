"""Mitsuba 3 XML scene files, translated into this renderer's scene description.

:func:`xml_to_dict` reads the subset of Mitsuba 3's scene format that this
renderer can draw and returns the same dictionary a YAML scene file parses to,
so one validator (``loader.scene_from_dict``) builds both, and a scene written
either way renders the same image (tested). Supported:

* ``<integrator type="path|ptracer">`` with ``max_depth``, ``rr_depth``;
* ``<sensor type="perspective">`` with ``fov``, ``fov_axis``, a ``to_world``
  (``lookat`` or any transform), ``<film>`` ``width``/``height`` (a box
  ``rfilter`` only), and a ``<sampler>`` (its sample count is the caller's choice);
* ``<bsdf>`` ``diffuse`` (``reflectance``), ``conductor`` (``material="none"``:
  a perfect mirror, with ``specular_reflectance``), ``roughconductor`` (GGX,
  ``alpha``, ``eta``/``k`` as RGB, ``specular_reflectance``), ``dielectric``
  (``int_ior``, ``ext_ior``), by ``id`` and ``<ref>`` or inline;
* ``<shape>`` ``rectangle``, ``cube``, ``sphere`` (``center``, ``radius``),
  ``obj``/``ply`` (``filename``), each with ``to_world`` (``translate``,
  ``rotate``, ``scale``, ``matrix``, ``lookat``), ``flip_normals`` and an
  ``<emitter type="area">`` (``radiance``);
* ``<emitter>`` ``point`` (``position``, ``intensity``) and ``directional``
  (``direction``, ``irradiance``), the latter as a sun of angular diameter
  ``DIRECTIONAL_DIAMETER`` (a delta direction no BSDF sample could hit);
* ``<default>`` parameters and ``$name`` references; colours as ``rgb`` or
  a constant ``spectrum``/``float``.

Everything else -- another plugin type, an unknown parameter, a texture, an
``include`` -- is a ``ValueError`` naming the element (by its path in the
file) and what it does not support. Mitsuba's documented defaults fill what
a file leaves out (a sphere of radius 1 at the origin, a 768 x 576 film, a
diffuse 0.5 material), since a Mitsuba file means exactly that.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

__all__ = ["xml_to_dict", "DIRECTIONAL_DIAMETER"]

DIRECTIONAL_DIAMETER = 0.01          # degrees: a Mitsuba directional emitter's stand-in

_IOR = {"vacuum": 1.0, "air": 1.00028, "water": 1.333, "bk7": 1.5046, "acrylic glass": 1.49,
        "polypropylene": 1.49, "fused quartz": 1.458, "diamond": 2.419}


class _Reader:
    def __init__(self, path):
        self.path = Path(path)
        self.defaults = {}

    # -- values ---------------------------------------------------------------
    def where(self, el, stack):
        return f"{self.path.name}: <{'/'.join(stack + [el.tag])}" + (
            f" name={el.get('name')!r}" if el.get("name") else "") + ">"

    def attr(self, el, key, stack):
        v = el.get(key)
        if v is not None and v.startswith("$"):
            if v[1:] not in self.defaults:
                raise ValueError(f"{self.where(el, stack)}: undefined parameter {v!r}")
            v = self.defaults[v[1:]]
        return v

    def numbers(self, el, stack, key="value"):
        v = self.attr(el, key, stack)
        try:
            return [float(x) for x in v.replace(",", " ").split()]
        except (AttributeError, ValueError):
            raise ValueError(f"{self.where(el, stack)}: expected numbers in {key}, got {v!r}") from None

    def vector(self, el, stack):
        """A point or vector: ``value="x, y, z"`` or ``x=, y=, z=`` attributes."""
        if el.get("value") is not None:
            v = self.numbers(el, stack)
            if len(v) == 1:
                v = v * 3
        else:
            v = [float(self.attr(el, k, stack) or 0.0) for k in "xyz"]
        if len(v) != 3:
            raise ValueError(f"{self.where(el, stack)}: expected 3 numbers")
        return v

    def params(self, el, stack, allowed):
        """The named parameters of ``el``: ``{name: (tag, element)}``, each checked."""
        out = {}
        for c in el:
            if c.tag in ("bsdf", "emitter", "ref", "film", "sampler", "rfilter", "transform"):
                continue
            name = c.get("name")
            if c.tag not in ("float", "integer", "boolean", "string", "rgb", "spectrum",
                             "point", "vector"):
                raise ValueError(f"{self.where(c, stack)}: element <{c.tag}> is not supported")
            if name not in allowed:
                raise ValueError(f"{self.where(c, stack)}: parameter {name!r} is not supported "
                                 f"by <{el.tag} type={el.get('type')!r}> (supported: {sorted(allowed)})")
            out[name] = c
        return out

    def scalar(self, c, stack):
        v = self.numbers(c, stack)
        if len(v) != 1:
            raise ValueError(f"{self.where(c, stack)}: expected one number")
        return v[0]

    def colour(self, c, stack):
        if c.tag not in ("rgb", "spectrum", "float"):
            raise ValueError(f"{self.where(c, stack)}: expected an rgb, a constant spectrum or a float")
        v = self.numbers(c, stack)
        if c.tag == "spectrum" and len(v) != 1:
            raise ValueError(f"{self.where(c, stack)}: only a constant spectrum (one number) is supported")
        if len(v) == 1:
            v = v * 3
        if len(v) != 3:
            raise ValueError(f"{self.where(c, stack)}: expected 3 numbers")
        return v

    def ior(self, c, stack):
        if c.tag == "string":
            name = self.attr(c, "value", stack)
            if name not in _IOR:
                raise ValueError(f"{self.where(c, stack)}: unknown index of refraction {name!r} "
                                 f"(known: {sorted(_IOR)})")
            return _IOR[name]
        return self.scalar(c, stack)

    # -- transforms -----------------------------------------------------------
    def transform(self, el, stack):
        """Our ``to_world`` list: Mitsuba applies its operations in the order written,
        ours composes left to right with the last acting first, so the list is reversed."""
        ops = []
        for c in el:
            st = stack + [el.tag]
            if c.tag == "translate":
                ops.append({"translate": self.vector(c, st)})
            elif c.tag == "scale":
                if c.get("value") is not None:          # one number or three
                    v = self.vector(c, st)
                else:                                   # x=, y=, z= attributes default to 1
                    v = [float(self.attr(c, k, st) or 1.0) for k in "xyz"]
                ops.append({"scale": v})
            elif c.tag == "rotate":
                axis = self.vector(c, st) if c.get("value") is not None else \
                    [float(self.attr(c, k, st) or 0.0) for k in "xyz"]
                ops.append({"rotate": {"axis": axis, "angle": float(self.attr(c, "angle", st))}})
            elif c.tag == "matrix":
                m = self.numbers(c, st)
                if len(m) == 9:
                    m = m[0:3] + [0] + m[3:6] + [0] + m[6:9] + [0, 0, 0, 0, 1]
                ops.append({"matrix": m})
            elif c.tag == "lookat":
                ops.append({"matrix": _lookat(*(self.vector_attr(c, k, st) for k in
                                                ("origin", "target", "up")))})
            else:
                raise ValueError(f"{self.where(c, st)}: transform <{c.tag}> is not supported")
        return ops[::-1]

    def vector_attr(self, c, key, stack):
        v = self.numbers(c, stack, key) if c.get(key) is not None else [0.0, 1.0, 0.0]
        if len(v) != 3:
            raise ValueError(f"{self.where(c, stack)}: {key} needs 3 numbers")
        return v

    def to_world(self, el, stack):
        ts = [c for c in el if c.tag == "transform"]
        for c in ts:
            if c.get("name") != "to_world":
                raise ValueError(f"{self.where(c, stack)}: only a to_world transform is supported")
        return self.transform(ts[0], stack) if ts else []


def _lookat(origin, target, up):
    """Mitsuba's look-at matrix (row-major): columns left, up, direction, origin."""
    def sub(a, b):
        return [x - y for x, y in zip(a, b)]

    def cross(a, b):
        return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]

    def unit(a):
        n = math.sqrt(sum(x * x for x in a))
        if n == 0:
            raise ValueError("lookat: degenerate origin, target or up")
        return [x / n for x in a]
    d = unit(sub(target, origin))
    left = unit(cross(up, d))
    new_up = cross(d, left)
    return [left[0], new_up[0], d[0], origin[0], left[1], new_up[1], d[1], origin[1],
            left[2], new_up[2], d[2], origin[2], 0, 0, 0, 1]


# -- plugins --------------------------------------------------------------------

def _bsdf(r: _Reader, el, stack):
    """Our material dictionary for a ``<bsdf>``."""
    kind = el.get("type")
    st = stack + [f"bsdf[{kind}]"]
    for c in el:
        if c.tag in ("bsdf", "ref"):
            raise ValueError(f"{r.where(c, st)}: nested <{c.tag}> is not supported "
                             f"(materials are one-sided: no 'twosided' or blends)")
        if c.tag == "texture":
            raise ValueError(f"{r.where(c, st)}: element <texture> is not supported (constant "
                             f"colours only)")
    if kind == "diffuse":
        p = r.params(el, st, {"reflectance"})
        return {"type": "diffuse",
                "reflectance": r.colour(p["reflectance"], st) if "reflectance" in p else 0.5}
    if kind == "conductor":
        p = r.params(el, st, {"material", "specular_reflectance"})
        if "material" not in p or r.attr(p["material"], "value", st) != "none":
            raise ValueError(f"{r.where(el, stack)}: a smooth conductor is supported as a perfect "
                             f"mirror only (string material='none'); use a roughconductor for eta, k")
        refl = r.colour(p["specular_reflectance"], st) if "specular_reflectance" in p else 1.0
        return {"type": "mirror", "reflectance": refl}
    if kind == "roughconductor":
        p = r.params(el, st, {"alpha", "eta", "k", "specular_reflectance", "distribution",
                              "sample_visible"})
        if "distribution" in p and r.attr(p["distribution"], "value", st) != "ggx":
            raise ValueError(f"{r.where(p['distribution'], st)}: only the ggx distribution is supported")
        if "sample_visible" in p and r.attr(p["sample_visible"], "value", st) != "true":
            raise ValueError(f"{r.where(p['sample_visible'], st)}: visible normals are always sampled")
        out = {"type": "roughconductor", "alpha": r.scalar(p["alpha"], st) if "alpha" in p else 0.1}
        for key, ours in (("eta", "eta"), ("k", "k"), ("specular_reflectance", "reflectance")):
            if key in p:
                out[ours] = r.colour(p[key], st)
        if ("eta" in p) != ("k" in p):
            raise ValueError(f"{r.where(el, stack)}: give both eta and k (material presets are not supported)")
        return out
    if kind == "dielectric":
        p = r.params(el, st, {"int_ior", "ext_ior"})
        return {"type": "dielectric",
                "ior": r.ior(p["int_ior"], st) if "int_ior" in p else _IOR["bk7"],
                "ext_ior": r.ior(p["ext_ior"], st) if "ext_ior" in p else _IOR["air"]}
    raise ValueError(f"{r.where(el, stack)}: bsdf type {kind!r} is not supported "
                     f"(supported: conductor, dielectric, diffuse, roughconductor)")


def _shape(r: _Reader, el, stack, materials, bsdf_ids, index):
    kind = el.get("type")
    st = stack + [f"shape[{kind}]"]
    allowed = {"rectangle": set(), "cube": set(), "sphere": {"center", "radius"},
               "obj": {"filename", "face_normals"}, "ply": {"filename", "face_normals"}}
    if kind not in allowed:
        raise ValueError(f"{r.where(el, stack)}: shape type {kind!r} is not supported "
                         f"(supported: {sorted(allowed)})")
    p = r.params(el, st, allowed[kind] | {"flip_normals"})
    out = {"type": kind, "name": el.get("id", f"{kind}_{index}")}
    to_world = r.to_world(el, st)
    if kind == "sphere":
        c = r.vector(p["center"], st) if "center" in p else [0.0, 0.0, 0.0]
        rad = r.scalar(p["radius"], st) if "radius" in p else 1.0
        if to_world:          # a sphere's to_world: translations and one uniform scale only
            raise ValueError(f"{r.where(el, stack)}: a sphere's to_world is not supported "
                             f"(give center and radius)")
        out.update(center=c, radius=rad)
    elif kind in ("obj", "ply"):
        if "filename" not in p:
            raise ValueError(f"{r.where(el, stack)}: missing string filename")
        name = Path(r.attr(p["filename"], "value", st))
        out["filename"] = str(name if name.is_absolute() else (r.path.parent / name).resolve())
    if to_world:
        out["to_world"] = to_world
    if "flip_normals" in p:
        out["flip"] = r.attr(p["flip_normals"], "value", st) == "true"
    mat = None
    for c in el:
        if c.tag == "ref":
            ref = r.attr(c, "id", st)
            if ref not in bsdf_ids:
                raise ValueError(f"{r.where(c, st)}: unknown bsdf id {ref!r}")
            mat = bsdf_ids[ref]
        elif c.tag == "bsdf":
            mat = c.get("id", f"bsdf_shape_{index}")
            materials[mat] = _bsdf(r, c, st)
        elif c.tag == "emitter":
            if c.get("type") != "area":
                raise ValueError(f"{r.where(c, st)}: a shape's emitter must be of type 'area'")
            ep = r.params(c, st + ["emitter[area]"], {"radiance"})
            out["emission"] = r.colour(ep["radiance"], st) if "radiance" in ep else 1.0
    if mat is None:                   # Mitsuba's default material
        materials.setdefault("default", {"type": "diffuse", "reflectance": 0.5})
        mat = "default"
    out["material"] = mat
    return out


def _emitter(r: _Reader, el, stack):
    kind = el.get("type")
    st = stack + [f"emitter[{kind}]"]
    if kind == "point":
        p = r.params(el, st, {"position", "intensity"})
        pos = r.vector(p["position"], st) if "position" in p else None
        ops = r.to_world(el, st)
        if pos is None:               # a point light placed by its to_world translation
            if any(set(op) != {"translate"} for op in ops):
                raise ValueError(f"{r.where(el, stack)}: give a position (or a translate-only to_world)")
            pos = [sum(op["translate"][i] for op in ops) for i in range(3)]
        return {"type": "point", "position": pos,
                "intensity": r.colour(p["intensity"], st) if "intensity" in p else 1.0}
    if kind == "directional":
        p = r.params(el, st, {"direction", "irradiance"})
        if "direction" not in p or r.to_world(el, st):
            raise ValueError(f"{r.where(el, stack)}: give a direction (to_world is not supported)")
        return {"type": "sun", "direction": r.vector(p["direction"], st),
                "irradiance": r.colour(p["irradiance"], st) if "irradiance" in p else 1.0,
                "angular_diameter": DIRECTIONAL_DIAMETER}
    raise ValueError(f"{r.where(el, stack)}: emitter type {kind!r} is not supported here "
                     f"(supported: point, directional; area inside a shape)")


def _sensor(r: _Reader, el, stack):
    if el.get("type") != "perspective":
        raise ValueError(f"{r.where(el, stack)}: sensor type {el.get('type')!r} is not supported "
                         f"(supported: perspective)")
    st = stack + ["sensor[perspective]"]
    p = r.params(el, st, {"fov", "fov_axis"})
    cam = {"fov": r.scalar(p["fov"], st) if "fov" in p else 45.0,
           "fov_axis": r.attr(p["fov_axis"], "value", st) if "fov_axis" in p else "x",
           "resolution": [768, 576]}
    ts = [c for c in el if c.tag == "transform"]
    lookat = [c for t in ts for c in t if c.tag == "lookat"]
    if len(ts) == 1 and len(list(ts[0])) == 1 and lookat:
        c = lookat[0]
        cam.update(position=r.vector_attr(c, "origin", st), target=r.vector_attr(c, "target", st),
                   up=r.vector_attr(c, "up", st))
    else:
        from .loader import _transform        # any other to_world: compose it, read its frame
        m = _transform("sensor.to_world", r.to_world(el, st))
        pos = m[:3, 3]
        cam.update(position=pos.tolist(), target=(pos + m[:3, 2]).tolist(), up=m[:3, 1].tolist())
    for c in el:
        if c.tag == "film":
            fp = r.params(c, st + ["film"], {"width", "height", "pixel_format", "component_format",
                                             "file_format"})
            cam["resolution"] = [int(r.scalar(fp[k], st)) if k in fp else d
                                 for k, d in (("width", 768), ("height", 576))]
            for f in c:
                if f.tag == "rfilter" and f.get("type") != "box":
                    raise ValueError(f"{r.where(f, st + ['film'])}: only the box filter is supported")
        elif c.tag == "sampler":
            r.params(c, st + ["sampler"], {"sample_count", "seed"})
        elif c.tag in ("bsdf", "emitter", "ref"):
            raise ValueError(f"{r.where(c, st)}: <{c.tag}> inside a sensor is not supported")
    return cam


def xml_to_dict(path) -> dict:
    """Read a Mitsuba 3 XML scene file: the scene dictionary of ``loader.scene_from_dict``."""
    r = _Reader(path)
    try:
        root = ET.parse(r.path).getroot()
    except ET.ParseError as err:
        raise ValueError(f"{r.path.name}: not well-formed XML ({err})") from None
    if root.tag != "scene":
        raise ValueError(f"{r.path.name}: expected a <scene> root element, got <{root.tag}>")
    materials, bsdf_ids, shapes, lights = {}, {}, [], []
    camera, render = None, {}
    for el in root:
        kind = el.get("type")
        if el.tag == "default":
            r.defaults[el.get("name")] = el.get("value")
        elif el.tag == "bsdf":
            name = el.get("id", f"bsdf_{len(materials)}")
            materials[name] = _bsdf(r, el, ["scene"])
            bsdf_ids[name] = name
        elif el.tag == "shape":
            shapes.append(_shape(r, el, ["scene"], materials, bsdf_ids, len(shapes)))
        elif el.tag == "emitter":
            lights.append(_emitter(r, el, ["scene"]))
        elif el.tag == "sensor":
            if camera is not None:
                raise ValueError(f"{r.path.name}: more than one <sensor> is not supported")
            camera = _sensor(r, el, ["scene"])
        elif el.tag == "integrator":
            if kind not in ("path", "ptracer"):
                raise ValueError(f"{r.where(el, ['scene'])}: integrator type {kind!r} is not supported "
                                 f"(supported: path, ptracer)")
            p = r.params(el, ["scene", f"integrator[{kind}]"], {"max_depth", "rr_depth",
                                                                "samples_per_pass"})
            for key in ("max_depth", "rr_depth"):
                if key in p:
                    v = int(r.scalar(p[key], ["scene"]))
                    if v < 1:
                        raise ValueError(f"{r.where(p[key], ['scene'])}: {key} = {v}: only a positive "
                                         f"depth is supported (no unbounded paths)")
                    render[key] = v
        else:
            raise ValueError(f"{r.where(el, ['scene'])}: element <{el.tag}> is not supported")
    if camera is None:
        raise ValueError(f"{r.path.name}: no <sensor>")
    d = {"camera": camera, "materials": materials, "shapes": shapes}
    if lights:
        d["lights"] = lights
    if render:
        d["render"] = render
    return d
