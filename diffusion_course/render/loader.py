"""Scene files (YAML, JSON or Mitsuba 3 XML) to :class:`~.scene.Scene`, validated on load.

The only place where names map to constructors. A scene file has the keys

``camera``: ``position, target, up, fov`` (degrees), ``fov_axis`` (``x`` (default),
    ``y``, ``diagonal``, ``smaller``, ``larger``: the axis ``fov`` is measured along), ``resolution: [w, h]``;
``materials``: name -> ``{type: diffuse|mirror|dielectric|roughconductor, ...}``
    (``reflectance``; ``ior`` and ``ext_ior`` (default 1); ``alpha, eta, k``; optional ``normal_waves``:
    list of ``{amplitude, wavelength, direction: [x, y, z], phase}``);
``shapes``: list of ``{type: rectangle|cube|sphere|mesh|obj|ply, material, emission?,
    two_sided? (an emitter lighting both sides; default its front only), flip?, ...}``
    (rectangle: ``to_world`` applied to Mitsuba's ``[-1, 1]^2`` square with normal
    ``+z``, or ``origin, edge1, edge2``; cube: ``to_world`` of ``[-1, 1]^3``;
    sphere: ``center, radius`` (both required); mesh: ``vertices, faces`` (+ ``to_world``);
    obj / ply: ``filename`` (relative to the scene file; + ``to_world``), read by ``meshio.py``);
``lights`` (optional): ``{type: point, position, intensity}`` or
    ``{type: sun, direction (of travel), irradiance, angular_diameter (degrees)}``;
``render`` (optional): ``max_depth`` (path segments), ``rr_depth``, ``options`` (a mapping
    from integrator names to their settings, ``options.py``: e.g. ``{bdpt: {heuristic:
    balance}, pssmlt: {chains: 8192}, mlt: {p_lens: 0.3}}``).

``to_world`` is a list of ``{translate: [x, y, z]}``, ``{rotate: {axis, angle}}``,
``{scale: s or [sx, sy, sz]}``, ``{matrix: [16 numbers, row-major]}`` composed left to right as matrices (so the last
one acts first on points, like Mitsuba's ``T.translate(..).rotate(..).scale(..)``).
Every error is a ``ValueError`` naming the entry and key.
"""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import torch

from diffusion_course.errors import did_you_mean, read_yaml

from .camera import PinholeCamera
from .geometry import Geometry
from .lights import Lights
from .materials import KINDS, MaterialTable
from .meshio import read_mesh
from .options import scene_options
from .scene import NormalWaves, Scene

__all__ = ["load_scene", "scene_from_dict"]

_MATERIAL_KEYS = {
    "diffuse": {"reflectance"},
    "mirror": {"reflectance"},
    "dielectric": {"ior", "ext_ior"},
    "roughconductor": {"alpha", "eta", "k", "reflectance"},
}


def _keys(where, d, allowed, required=()):
    if not isinstance(d, dict):
        raise ValueError(f"{where}: expected a mapping, got {type(d).__name__}")
    unknown = set(d) - set(allowed) - set(required)
    if unknown:
        hint = did_you_mean(sorted(unknown)[0], [*allowed, *required])
        raise ValueError(f"{where}: unknown key(s) {sorted(unknown)}{hint}")
    missing = [k for k in required if k not in d]
    if missing:
        raise ValueError(f"{where}: missing key(s) {missing}")


def _num(where, v, lo=-math.inf, hi=math.inf, lo_open=False):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{where}: expected a finite number, got {v!r}")
    if v < lo or v > hi or (lo_open and v == lo):
        raise ValueError(f"{where}: {v} is out of range ({lo}{', exclusive' if lo_open else ''}, {hi})")
    return float(v)


def _vec3(where, v, lo=-math.inf, hi=math.inf):
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        v = [v, v, v]
    if not isinstance(v, (list, tuple)) or len(v) != 3:
        raise ValueError(f"{where}: expected 3 numbers, got {v!r}")
    return [_num(f"{where}[{i}]", x, lo, hi) for i, x in enumerate(v)]


def _transform(where, ops):
    """4x4 matrix (float64) from a ``to_world`` list."""
    m = torch.eye(4, dtype=torch.float64)
    if not isinstance(ops, list):
        raise ValueError(f"{where}: expected a list of transforms")
    for i, op in enumerate(ops):
        w = f"{where}[{i}]"
        if not isinstance(op, dict) or len(op) != 1:
            raise ValueError(f"{w}: expected one of translate/rotate/scale/matrix")
        (kind, val), = op.items()
        t = torch.eye(4, dtype=torch.float64)
        if kind == "translate":
            t[:3, 3] = torch.tensor(_vec3(f"{w}.translate", val), dtype=torch.float64)
        elif kind == "scale":
            s = _vec3(f"{w}.scale", val)
            if min(abs(x) for x in s) == 0.0:     # (tiny is fine: scenes of any size)
                raise ValueError(f"{w}.scale: zero scale makes the shape degenerate")
            t[:3, :3] = torch.diag(torch.tensor(s, dtype=torch.float64))
        elif kind == "matrix":
            if (not isinstance(val, list) or len(val) != 16
                    or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in val)):
                raise ValueError(f"{w}.matrix: expected 16 numbers (row-major 4x4)")
            t = torch.tensor(val, dtype=torch.float64).reshape(4, 4)
            if not bool(torch.isfinite(t).all()) or t[3].tolist() != [0, 0, 0, 1]:
                raise ValueError(f"{w}.matrix: expected finite numbers with last row 0 0 0 1")
            if float(torch.det(t[:3, :3])) == 0.0:
                raise ValueError(f"{w}.matrix: singular matrix makes the shape degenerate")
        elif kind == "rotate":
            _keys(f"{w}.rotate", val, (), ("axis", "angle"))
            axis = torch.tensor(_vec3(f"{w}.rotate.axis", val["axis"]), dtype=torch.float64)
            if axis.norm() < 1e-12:
                raise ValueError(f"{w}.rotate.axis: zero axis")
            x, y, z = (axis / axis.norm()).tolist()
            a = math.radians(_num(f"{w}.rotate.angle", val["angle"]))
            c, s = math.cos(a), math.sin(a)
            # Rodrigues' rotation matrix about the unit axis (x, y, z).
            t[:3, :3] = torch.tensor([
                [c + x * x * (1 - c), x * y * (1 - c) - z * s, x * z * (1 - c) + y * s],
                [y * x * (1 - c) + z * s, c + y * y * (1 - c), y * z * (1 - c) - x * s],
                [z * x * (1 - c) - y * s, z * y * (1 - c) + x * s, c + z * z * (1 - c)]],
                dtype=torch.float64)
        else:
            raise ValueError(f"{w}: unknown transform {kind!r}")
        m = m @ t
    return m


def _apply(m, p, vector=False):
    p = torch.as_tensor(p, dtype=torch.float64)
    return p @ m[:3, :3].T + (0 if vector else m[:3, 3])


# Faces of [-1, 1]^3 as (corner, edge1, edge2), edge1 x edge2 pointing outwards.
_CUBE = [((-1, -1, 1), (2, 0, 0), (0, 2, 0)), ((-1, -1, -1), (0, 2, 0), (2, 0, 0)),
         ((1, -1, -1), (0, 2, 0), (0, 0, 2)), ((-1, -1, -1), (0, 0, 2), (0, 2, 0)),
         ((-1, 1, -1), (0, 0, 2), (2, 0, 0)), ((-1, -1, -1), (2, 0, 0), (0, 0, 2))]


# Positions in _CUBE of the faces at x = -1, +1, y = -1, +1, z = -1, +1 (Geometry.box_faces).
_CUBE_SLAB_ORDER = (3, 2, 5, 4, 1, 0)


def _mesh_block(where, m, verts, faces, from_file):
    """Triangles ``(q, e1, e2)`` ``(F, 3)`` each of a mesh with ``to_world`` matrix ``m``.

    Inline meshes (``from_file=False``) name their bad face in the error; a
    degenerate triangle in a mesh file is dropped with a warning (scanned meshes
    often hold a few), an inline one is an error.
    """
    v = torch.as_tensor(verts, dtype=torch.float64)
    f = torch.as_tensor(faces, dtype=torch.long)
    v = _apply(m, v)
    q = v[f[:, 0]]
    e1, e2 = v[f[:, 1]] - q, v[f[:, 2]] - q
    bad = torch.linalg.cross(e1, e2).norm(dim=-1) <= 1e-10 * e1.norm(dim=-1) * e2.norm(dim=-1)
    if bool(bad.any()):
        j = int(bad.nonzero()[0])
        if not from_file:
            raise ValueError(f"{where}.faces[{j}]: zero-area (degenerate) shape")
        warnings.warn(f"{where}: {int(bad.sum())} zero-area (degenerate) triangles dropped, "
                      f"the first faces[{j}]", stacklevel=4)
        keep = ~bad
        if not bool(keep.any()):
            raise ValueError(f"{where}: every triangle is degenerate")
        q, e1, e2 = q[keep], e1[keep], e2[keep]
    return q, e1, e2


def _inline_mesh(where, shape):
    verts, tris = shape["vertices"], shape["faces"]
    if not isinstance(verts, list) or not isinstance(tris, list) or not tris:
        raise ValueError(f"{where}: vertices and faces must be non-empty lists")
    v = [_vec3(f"{where}.vertices[{i}]", x) for i, x in enumerate(verts)]
    for j, f in enumerate(tris):
        if (not isinstance(f, list) or len(f) != 3
                or not all(isinstance(i, int) and not isinstance(i, bool) and 0 <= i < len(v)
                           for i in f)):
            raise ValueError(f"{where}.faces[{j}]: expected 3 vertex indices in [0, {len(v)})")
    return v, tris


def _planar_faces(where, shape, base_dir=None):
    """A block ``(origin, e1, e2, is_triangle)`` of ``(k, 3)`` float64 tensors and a
    bool: the planar primitives of a shape entry."""
    kind = shape["type"]
    m = _transform(f"{where}.to_world", shape.get("to_world", []))
    flipped_by_m = bool(torch.det(m[:3, :3]) < 0)
    if kind in ("mesh", "obj", "ply"):
        if kind == "mesh":
            q, e1, e2 = _mesh_block(where, m, *_inline_mesh(where, shape), from_file=False)
        else:
            path = Path(shape["filename"])
            if not path.is_absolute() and base_dir is not None:
                path = Path(base_dir) / path
            if path.suffix.lower() != "." + kind:
                raise ValueError(f"{where}.filename: a {kind} shape needs a .{kind} file, got {path.name}")
            try:
                verts, tris = read_mesh(path)
            except OSError as err:
                raise ValueError(f"{where}.filename: cannot read {path} ({err})") from None
            q, e1, e2 = _mesh_block(where, m, verts, tris, from_file=True)
        return q, e1, e2, True
    faces = []
    if kind == "rectangle":
        if "origin" in shape:
            q, e1, e2 = (torch.tensor(_vec3(f"{where}.{k}", shape[k]), dtype=torch.float64)
                         for k in ("origin", "edge1", "edge2"))
            faces.append((_apply(m, q), _apply(m, e1, True), _apply(m, e2, True)))
        else:
            faces.append((_apply(m, (-1, -1, 0)), _apply(m, (2, 0, 0), True),
                          _apply(m, (0, 2, 0), True)))
    elif kind == "cube":
        for q, e1, e2 in _CUBE:
            faces.append((_apply(m, q), _apply(m, e1, True), _apply(m, e2, True)))
    out = []
    for q, e1, e2 in faces:
        # Relative to the edges' own lengths (collinear or zero edges), so a tiny
        # shape is fine; what float32 cannot resolve at the scene's size is
        # caught once the scene's extent is known (scene_from_dict).
        if torch.linalg.cross(e1, e2).norm() <= 1e-10 * float(e1.norm() * e2.norm()):
            raise ValueError(f"{where}: zero-area (degenerate) shape")
        if flipped_by_m:
            e1, e2 = e2, e1          # a mirroring transform must not turn the normal inside out
        out.append((q, e1, e2))
    q, e1, e2 = (torch.stack(x) for x in zip(*out))
    return q, e1, e2, False


# A length below RESOLVABLE times the scene's extent (its largest coordinate) is
# under float32's resolution there (2^-24 = 6e-8): such a shape cannot be hit
# or sampled reliably. Relative, so a scene of any size loads the same.
RESOLVABLE = 1e-7


def _check_resolvable(planar, spheres):
    """Named error for a primitive too small for float32 at the scene's extent."""
    mags = [float(torch.stack([q, q + e1, q + e2, q + e1 + e2]).abs().max())
            for q, e1, e2, *_ in planar]
    mags += [max(abs(x) for x in c) + r for c, r, *_ in spheres]
    extent = max(mags + [0.0])
    for _, e1, e2, *_, i in planar:
        if bool((torch.linalg.cross(e1, e2).norm(dim=-1) <= (RESOLVABLE * extent) ** 2).any()):
            raise ValueError(f"shapes[{i}]: zero-area (degenerate) shape at the scene's extent "
                             f"{extent:g} (float32 cannot resolve it)")
    for _, r, *_, i in spheres:
        if r <= RESOLVABLE * extent:
            raise ValueError(f"shapes[{i}].radius: zero-area (degenerate) sphere at the scene's "
                             f"extent {extent:g} (float32 cannot resolve it)")


def _material(where, d):
    kind = d.get("type") if isinstance(d, dict) else None
    if kind not in _MATERIAL_KEYS:
        raise ValueError(f"{where}.type: expected one of {sorted(_MATERIAL_KEYS)}, got {kind!r}")
    _keys(where, d, _MATERIAL_KEYS[kind] | {"normal_waves"}, ("type",))
    p = {}
    if kind in ("diffuse", "mirror", "roughconductor"):
        p["reflectance"] = _vec3(f"{where}.reflectance", d.get("reflectance", 1.0 if kind != "diffuse"
                                                                else 0.5), 0.0, 1.0)
    if kind == "dielectric":
        # The interface only sees the relative index interior / exterior (Mitsuba's
        # int_ior / ext_ior): the renderer's media are all the exterior's.
        ext = _num(f"{where}.ext_ior", d.get("ext_ior", 1.0), 0.0, 10.0, lo_open=True)
        p["ior"] = _num(f"{where}.ior", d.get("ior", 1.5), 0.0, 10.0, lo_open=True) / ext
    if kind == "roughconductor":
        p["alpha"] = _num(f"{where}.alpha", d.get("alpha", 0.1), 1e-3, 1.0)
        p["eta"] = _vec3(f"{where}.eta", d.get("eta", 0.0), 0.0, 100.0)
        p["k"] = _vec3(f"{where}.k", d.get("k", 1.0), 0.0, 100.0)
    waves = []
    for j, w in enumerate(d.get("normal_waves", []) or []):
        ww = f"{where}.normal_waves[{j}]"
        _keys(ww, w, ("phase",), ("amplitude", "wavelength", "direction"))
        direction = torch.tensor(_vec3(f"{ww}.direction", w["direction"]), dtype=torch.float64)
        if direction.norm() < 1e-12:
            raise ValueError(f"{ww}.direction: zero vector")
        lam = _num(f"{ww}.wavelength", w["wavelength"], 0.0, math.inf, lo_open=True)
        waves.append((_num(f"{ww}.amplitude", w["amplitude"]),
                      (direction / direction.norm() * (2 * math.pi / lam)).tolist(),
                      _num(f"{ww}.phase", w.get("phase", 0.0))))
    return kind, p, waves


def _horizontal_fov(axis, fov, width, height):
    """The horizontal field of view (degrees) of ``fov`` measured along ``axis``
    (Mitsuba's ``fov_axis``: x, y, diagonal, smaller or larger)."""
    axes = ("x", "y", "diagonal", "smaller", "larger")
    if axis not in axes:
        raise ValueError(f"camera.fov_axis: expected one of {list(axes)}, got {axis!r}")
    if axis == "smaller":
        axis = "x" if width <= height else "y"
    elif axis == "larger":
        axis = "x" if width >= height else "y"
    along = {"x": width, "y": height, "diagonal": math.hypot(width, height)}[axis]
    if axis == "x":
        return fov
    tan_x = math.tan(math.radians(fov) / 2) * width / along
    return math.degrees(2 * math.atan(tan_x))


def scene_from_dict(d: dict, device=None, dtype=torch.float32, name: str = "scene",
                    base_dir=None) -> Scene:
    """Validate a scene description (the parsed file) and build the :class:`Scene`.

    ``base_dir``: the directory relative mesh file names are read from (the
    scene file's; default the working directory)."""
    _keys("scene", d, ("lights", "render", "materials"), ("camera", "shapes"))
    kw = dict(device=device, dtype=dtype)
    # -- materials ---------------------------------------------------------
    mats = d.get("materials", {}) or {}
    if not isinstance(mats, dict):
        raise ValueError("materials: expected a mapping name -> material")
    names = list(mats)
    parsed = [_material(f"materials.{n}", mats[n]) for n in names]
    order = [c.kind for c in KINDS]
    params = {k: [] for k in order}
    kind_of, index_of = [], []
    for kind, p, _ in parsed:
        kind_of.append(order.index(kind))
        index_of.append(len(params[kind]))
        params[kind].append(p)

    def col(kind, key, shape):
        rows = [p[key] for p in params[kind]]
        return torch.tensor(rows, **kw).reshape((len(rows),) + shape)

    kinds = {
        "diffuse": KINDS[0](col("diffuse", "reflectance", (3,))),
        "mirror": KINDS[1](col("mirror", "reflectance", (3,))),
        "dielectric": KINDS[2](col("dielectric", "ior", ())),
        "roughconductor": KINDS[3](col("roughconductor", "alpha", ()), col("roughconductor", "eta", (3,)),
                                   col("roughconductor", "k", (3,)),
                                   col("roughconductor", "reflectance", (3,))),
    }
    table = MaterialTable(kinds, torch.tensor(kind_of, dtype=torch.long, device=device),
                          torch.tensor(index_of, dtype=torch.long, device=device), names)
    nw = max([len(w) for _, _, w in parsed] + [1])
    amp = torch.zeros(len(names), nw, **kw)
    kvec = torch.zeros(len(names), nw, 3, **kw)
    phase = torch.zeros(len(names), nw, **kw)
    for i, (_, _, waves) in enumerate(parsed):
        for j, (a, k, ph) in enumerate(waves):
            amp[i, j], kvec[i, j], phase[i, j] = a, torch.tensor(k, **kw), ph
    waves = NormalWaves(amp, kvec, phase) if any(w for _, _, w in parsed) else None
    # -- shapes ------------------------------------------------------------
    shapes = d["shapes"]
    if not isinstance(shapes, list) or not shapes:
        raise ValueError("shapes: expected a non-empty list")
    planar, spheres = [], []            # (entry's primitives, material id, emission, shape index)
    two_sided = set()                   # shape indices of two-sided emitters
    num_planar = 0
    boxes = []                          # (world -> [-1, 1]^3 map (3, 4), face ids (6,))
    for i, s in enumerate(shapes):
        where = f"shapes[{i}]"
        kind = s.get("type") if isinstance(s, dict) else None
        extra = {"rectangle": ("to_world", "origin", "edge1", "edge2"), "cube": ("to_world",),
                 "sphere": ("center", "radius"), "mesh": ("vertices", "faces", "to_world"),
                 "obj": ("filename", "to_world"), "ply": ("filename", "to_world")}
        if kind not in extra:
            raise ValueError(f"{where}.type: expected one of {sorted(extra)}, got {kind!r}")
        _keys(where, s, extra[kind] + ("emission", "two_sided", "flip", "name"), ("type", "material"))
        if s["material"] not in names:
            raise ValueError(f"{where}.material: unknown material {s['material']!r}")
        mat = names.index(s["material"])
        emission = _vec3(f"{where}.emission", s["emission"], 0.0) if "emission" in s else None
        flip = s.get("flip", False)
        if not isinstance(flip, bool):
            raise ValueError(f"{where}.flip: expected true or false")
        if not isinstance(s.get("two_sided", False), bool):
            raise ValueError(f"{where}.two_sided: expected true or false")
        if s.get("two_sided") and emission is None:
            raise ValueError(f"{where}.two_sided: only an emitter (a shape with emission) is two-sided")
        if s.get("two_sided"):
            two_sided.add(i)
        if kind == "sphere":
            for key in ("radius", "center"):      # no silent unit sphere at the origin
                if key not in s:
                    raise ValueError(f"{where}.{key}: missing (a sphere needs a center and a radius)")
                if key == "radius":
                    r = _num(f"{where}.radius", s["radius"], 0.0, math.inf)
                    if r == 0.0:
                        raise ValueError(f"{where}.radius: zero-area (degenerate) sphere")
            c = _vec3(f"{where}.center", s["center"])
            spheres.append((c, r, flip, mat, emission, i))
        else:
            if kind == "rectangle" and "origin" in s and not {"edge1", "edge2"} <= set(s):
                raise ValueError(f"{where}: origin needs edge1 and edge2")
            if kind in ("obj", "ply") and "filename" not in s:
                raise ValueError(f"{where}.filename: missing (the {kind} file to read)")
            if kind == "cube":        # its faces, in _CUBE's order, also form one box
                to_local = torch.linalg.inv(_transform(f"{where}.to_world", s.get("to_world", [])))
                boxes.append((to_local[:3].tolist(), [num_planar + j for j in _CUBE_SLAB_ORDER]))
            q, e1, e2, tri = _planar_faces(where, s, base_dir)
            if flip:
                e1, e2 = e2, e1
            planar.append((q, e1, e2, tri, mat, emission, i))
            num_planar += q.shape[0]
    _check_resolvable(planar, spheres)
    t = lambda rows, shape: torch.tensor(rows, **kw).reshape((len(rows),) + shape)  # noqa: E731
    cat = lambda k: (torch.cat([p[k] for p in planar]) if planar        # noqa: E731
                     else torch.zeros(0, 3, dtype=torch.float64)).to(**kw)
    sizes = [p[0].shape[0] for p in planar]
    e1, e2 = cat(1), cat(2)
    n = torch.linalg.cross(e1, e2)
    geom = Geometry(cat(0), e1, e2,
                    torch.tensor([p[3] for p in planar], dtype=torch.bool, device=device).repeat_interleave(
                        torch.tensor(sizes, dtype=torch.long, device=device)).reshape(-1),
                    n / n.norm(dim=-1, keepdim=True).clamp_min(1e-30),
                    t([s[0] for s in spheres], (3,)), t([s[1] for s in spheres], ()),
                    torch.tensor([s[2] for s in spheres], dtype=torch.bool, device=device).reshape(-1),
                    t([b[0] for b in boxes], (3, 4)) if boxes else None,
                    torch.tensor([b[1] for b in boxes], dtype=torch.long, device=device)
                    if boxes else None)
    counts = sizes + [1] * len(spheres)
    prim_material = torch.tensor([p[4] for p in planar] + [s[3] for s in spheres],
                                 dtype=torch.long, device=device).repeat_interleave(
                                     torch.tensor(counts, dtype=torch.long, device=device))
    # Area lights: one per emitting shape entry, over all of its primitives.
    emit, first = {}, 0
    for entry, k in zip(planar + spheres, counts):
        if entry[-2] is not None:
            emit.setdefault(entry[-1], (entry[-2], []))[1].extend(range(first, first + k))
        first += k
    area_prims = [torch.tensor(ids, dtype=torch.long, device=device) for _, ids in emit.values()]
    area_rad = t([le for le, _ in emit.values()], (3,))
    area_two = [i in two_sided for i in emit]
    # -- bounds (for the sun's light-tracing disk) -----------------------------
    pts = torch.cat([x for q, e1, e2, *_ in planar for x in (q, q + e1, q + e2, q + e1 + e2)]) \
        if planar else torch.zeros(0, 3, dtype=torch.float64)
    lo = [pts.min(0).values] if len(pts) else []
    hi = [pts.max(0).values] if len(pts) else []
    for c, r, *_ in spheres:
        lo.append(torch.tensor(c, dtype=torch.float64) - r)
        hi.append(torch.tensor(c, dtype=torch.float64) + r)
    lo, hi = torch.stack(lo).min(0).values, torch.stack(hi).max(0).values
    center = (lo + hi) / 2
    bounds = (center.to(**kw), float((hi - lo).norm() / 2) * 1.01)   # relative: any scale
    # -- lights ----------------------------------------------------------------
    pts_pos, pts_int, sun_dir, sun_rad, sun_cos, sun_sin2 = [], [], [], [], [], []
    for i, light in enumerate(d.get("lights", []) or []):
        where = f"lights[{i}]"
        kind = light.get("type") if isinstance(light, dict) else None
        if kind == "point":
            _keys(where, light, (), ("type", "position", "intensity"))
            pts_pos.append(_vec3(f"{where}.position", light["position"]))
            pts_int.append(_vec3(f"{where}.intensity", light["intensity"], 0.0))
        elif kind == "sun":
            _keys(where, light, (), ("type", "direction", "irradiance", "angular_diameter"))
            dvec = torch.tensor(_vec3(f"{where}.direction", light["direction"]), dtype=torch.float64)
            if dvec.norm() < 1e-12:
                raise ValueError(f"{where}.direction: zero vector")
            ang = _num(f"{where}.angular_diameter", light["angular_diameter"], 0.0, 90.0, lo_open=True)
            alpha = math.radians(ang) / 2
            irr = _vec3(f"{where}.irradiance", light["irradiance"], 0.0)
            sun_dir.append((dvec / dvec.norm()).tolist())
            # Uniform radiance L in a cone of half-angle alpha gives the
            # irradiance E = pi L sin^2(alpha) on a plane facing the cone.
            sun_rad.append([e / (math.pi * math.sin(alpha) ** 2) for e in irr])
            sun_cos.append(math.cos(alpha))
            sun_sin2.append(math.sin(alpha) ** 2)
        else:
            raise ValueError(f"{where}.type: expected 'point' or 'sun', got {kind!r}")
    lights = Lights(geom, area_prims, area_rad, t(pts_pos, (3,)), t(pts_int, (3,)),
                    t(sun_dir, (3,)), t(sun_rad, (3,)), t(sun_cos, ()), bounds, t(sun_sin2, ()),
                    area_two)
    if lights.count == 0:
        raise ValueError("scene: no emitter (give a shape an 'emission' or add 'lights')")
    # -- camera and render settings ----------------------------------------------
    cam = d["camera"]
    _keys("camera", cam, ("up", "fov_axis"), ("position", "target", "fov", "resolution"))
    pos = _vec3("camera.position", cam["position"])
    tgt = _vec3("camera.target", cam["target"])
    up = _vec3("camera.up", cam.get("up", [0, 1, 0]))
    fwd = torch.tensor(tgt, dtype=torch.float64) - torch.tensor(pos, dtype=torch.float64)
    if fwd.norm() < 1e-12:
        raise ValueError("camera.target: equals camera.position")
    if torch.linalg.cross(fwd / fwd.norm(), torch.tensor(up, dtype=torch.float64)).norm() < 1e-6:
        raise ValueError("camera.up: parallel to the viewing direction (or zero)")
    fov = _num("camera.fov", cam["fov"], 0.0, 179.0, lo_open=True)
    res = cam["resolution"]
    if (not isinstance(res, list) or len(res) != 2
            or not all(isinstance(r, int) and not isinstance(r, bool) and 0 < r <= 16384 for r in res)):
        raise ValueError(f"camera.resolution: expected [width, height] positive integers, got {res!r}")
    fov = _horizontal_fov(cam.get("fov_axis", "x"), fov, *res)
    camera = PinholeCamera(pos, tgt, up, fov, res, **kw)
    rend = d.get("render", {}) or {}
    _keys("render", rend, ("max_depth", "rr_depth", "options"))
    max_depth = rend.get("max_depth", 8)
    rr_depth = rend.get("rr_depth", 5)
    for key, v in (("max_depth", max_depth), ("rr_depth", rr_depth)):
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise ValueError(f"render.{key}: expected a positive integer, got {v!r}")
    scene = Scene(geom, table, prim_material, lights, camera, waves, max_depth, rr_depth, name)
    from .film import INTEGRATORS          # the registry names each integrator's settings class
    scene.options = scene_options(rend.get("options"), INTEGRATORS)
    return scene


def load_scene(path, device=None, dtype=torch.float32) -> Scene:
    """Read a ``.yaml``/``.yml``/``.json`` scene file, or a Mitsuba 3 ``.xml`` file
    (``mitsuba_xml.py``: the subset this renderer draws), and build the :class:`Scene`."""
    path = Path(path)
    if path.suffix.lower() == ".xml":
        from .mitsuba_xml import xml_to_dict
        return scene_from_dict(xml_to_dict(path), device=device, dtype=dtype, name=path.stem,
                               base_dir=path.parent)
    text = path.read_text()
    if path.suffix.lower() == ".json":
        d = json.loads(text)
    elif path.suffix.lower() in (".yaml", ".yml"):
        d = read_yaml(path, "scene file")  # a syntax error names the file, line and column
    else:
        raise ValueError(f"scene file {path}: expected .yaml, .yml, .json or .xml")
    if not isinstance(d, dict):
        raise ValueError(f"scene file {path}: expected a mapping at the top level")
    return scene_from_dict(d, device=device, dtype=dtype, name=path.stem, base_dir=path.parent)
