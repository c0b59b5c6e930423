"""The BVH against the dense test, and triangle meshes from OBJ and PLY files.

The dense search is the oracle: on random rays through a random triangle and
rectangle soup the BVH finds the same primitive at the bitwise-same distance
(the distance of the primitive found is recomputed by one formula in both),
and the same shadow-ray answers; so every stored scene renders a bitwise-equal
image with the BVH forced on. A 10k-triangle sphere renders like the analytic
sphere it approximates.
"""

import copy
import dataclasses
import math
import time

import numpy as np
import pytest
import torch

from diffusion_course.render.bvh import build_sah
from diffusion_course.render.geometry import Geometry
from diffusion_course.render.loader import load_scene, scene_from_dict
from diffusion_course.render.meshio import read_obj, read_ply
from diffusion_course.render.render import render
from diffusion_course.render.sampling import square_to_uniform_sphere


def _soup(n, seed):
    g = torch.Generator().manual_seed(seed)
    q = torch.rand(n, 3, generator=g) * 2 - 1
    e1 = (torch.rand(n, 3, generator=g) - 0.5) * 0.6
    e2 = (torch.rand(n, 3, generator=g) - 0.5) * 0.6
    tri = torch.rand(n, generator=g) < 0.7
    nrm = torch.linalg.cross(e1, e2)
    nrm = nrm / nrm.norm(dim=-1, keepdim=True)
    c = torch.tensor([[0.2, 0.1, -0.3]])           # one sphere: it stays in the dense search
    return Geometry(q, e1, e2, tri, nrm, c, torch.tensor([0.3]), torch.tensor([False]), accel="dense")


def test_bvh_finds_the_dense_hits_on_random_rays():
    dense = _soup(400, 0)
    bvh = dataclasses.replace(dense, accel="bvh")
    assert bvh._bvh is not None and dense._bvh is None
    g = torch.Generator().manual_seed(1)
    o = torch.rand(10_000, 3, generator=g) * 2.4 - 1.2
    d = square_to_uniform_sphere(torch.rand(10_000, 2, generator=g))
    t_ref, prim_ref = dense.intersect(o, d)
    t, prim = bvh.intersect(o, d)
    assert torch.equal(prim, prim_ref) and torch.equal(t, t_ref)
    assert (prim_ref >= 0).float().mean() > 0.3            # the soup is really hit
    dist = 3.0 * torch.rand(10_000, generator=g)
    blocked = dense.occluded(o, d, dist)
    assert torch.equal(bvh.occluded(o, d, dist), blocked)
    assert 0.2 < blocked.float().mean() < 0.9


def test_sah_tree_covers_every_primitive_once():
    g = np.random.default_rng(0)
    lo = g.uniform(-1, 1, (500, 3))
    hi = lo + g.uniform(0, 0.1, (500, 3))
    lo[:40] = lo[0]                                      # coincident boxes: halved, not stuck
    hi[:40] = hi[0]
    node_lo, node_hi, child, start, count, order = build_sah(lo, hi, leaf_size=4)
    leaf = child < 0
    assert count[leaf].max() <= 4
    seen = np.concatenate([order[s:s + c] for s, c in zip(start[leaf], count[leaf])])
    assert np.array_equal(np.sort(seen), np.arange(500))
    for k in np.flatnonzero(~leaf):                      # children inside their parent
        for c in (child[k], child[k] + 1):
            assert (node_lo[c] >= node_lo[k]).all() and (node_hi[c] <= node_hi[k]).all()
            assert count[child[k]] + count[child[k] + 1] == count[k]


@pytest.mark.parametrize("name", ["cornell_box", "cornell_spheres", "pool"])
def test_stored_scenes_render_bitwise_equal_with_the_bvh(name):
    scene = load_scene(f"configs/scenes/{name}.yaml")
    forced = copy.copy(scene)
    forced.geometry = dataclasses.replace(scene.geometry, accel="bvh")
    assert forced.geometry._bvh is not None and scene.geometry._bvh is None
    for integrator in ("path_mis", "light"):
        a = render(scene, integrator, spp=1, seed=5, workers=1).image
        b = render(forced, integrator, spp=1, seed=5, workers=1).image
        assert torch.equal(a, b), integrator


def _uv_sphere(nu, nv, r, c):
    """A UV sphere: ``nu`` segments by ``nv`` rings, ``2 nu (nv - 1)`` triangles."""
    th = np.linspace(0, np.pi, nv + 1)
    ph = np.linspace(0, 2 * np.pi, nu + 1)[:-1]
    tt, pp = np.meshgrid(th, ph, indexing="ij")
    v = np.stack([np.sin(tt) * np.cos(pp), np.cos(tt), np.sin(tt) * np.sin(pp)], -1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(nv), np.arange(nu), indexing="ij")
    a, b = i * nu + j, i * nu + (j + 1) % nu
    # Wound so that the normals point outwards (y is up: (theta, phi) is left-handed).
    upper = np.stack([a, b, a + nu], -1)[1:].reshape(-1, 3)        # (the poles' rings are fans)
    lower = np.stack([b, b + nu, a + nu], -1)[:-1].reshape(-1, 3)
    return v * r + c, np.concatenate([upper, lower])


def _sphere_room(sphere):
    return {"camera": {"position": [0, 0, 3.5], "target": [0, 0, 0], "fov": 40, "resolution": [24, 24]},
            "materials": {"w": {"type": "diffuse", "reflectance": 0.7}},
            "shapes": [{"type": "rectangle", "material": "w", "emission": 8.0,
                        "to_world": [{"translate": [0, 1.5, 0]}, {"rotate": {"axis": [1, 0, 0], "angle": 90}},
                                     {"scale": 0.5}]},
                       {"type": "rectangle", "material": "w",
                        "to_world": [{"translate": [0, -1, 0]}, {"rotate": {"axis": [1, 0, 0], "angle": -90}},
                                     {"scale": 3}]},
                       dict(sphere, material="w")],
            "render": {"max_depth": 3}}


def test_a_10k_triangle_mesh_renders_like_its_sphere(tmp_path):
    """A UV sphere of 9,840 triangles written to OBJ and PLY (binary) files, loaded, and
    rendered on common random numbers beside the analytic sphere: image means agree
    within 1.5 % (measured 0.04-0.3 % over three seeds: the facets' normals differ from
    the sphere's by up to pi / 42 rad and the inscribed polyhedron is slightly smaller,
    which common random numbers do not cancel), in well under a minute."""
    v, f = _uv_sphere(120, 42, 0.6, np.array([0.0, -0.2, 0.0]))
    assert len(f) == 2 * 120 * 41
    obj = tmp_path / "ball.obj"
    obj.write_text("".join(f"v {x} {y} {z}\n" for x, y, z in v)
                   + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f))
    ply = tmp_path / "ball.ply"
    header = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(v)}\nproperty float x\n"
              f"property float y\nproperty float z\nelement face {len(f)}\n"
              "property list uchar int vertex_indices\nend_header\n")
    rec = np.zeros(len(f), np.dtype([("k", "u1"), ("i", "<i4", (3,))]))
    rec["k"], rec["i"] = 3, f
    ply.write_bytes(header.encode() + v.astype("<f4").tobytes() + rec.tobytes())
    vo, fo = read_obj(obj)
    vp, fp = read_ply(ply)
    assert np.array_equal(fo, f) and np.array_equal(fp, f)
    np.testing.assert_allclose(vo, v, rtol=1e-12)
    np.testing.assert_allclose(vp, v, rtol=1e-6, atol=1e-7)
    ref = render(scene_from_dict(_sphere_room({"type": "sphere", "center": [0, -0.2, 0], "radius": 0.6})),
                 "path_mis", spp=16, seed=2, workers=1).image.double().mean()
    for path in (obj, ply):
        start = time.perf_counter()
        scene = scene_from_dict(_sphere_room({"type": path.suffix[1:], "filename": str(path)}))
        assert scene.geometry._bvh is not None
        img = render(scene, "path_mis", spp=16, seed=2, workers=1).image
        assert time.perf_counter() - start < 60
        assert torch.isfinite(img).all()
        assert abs(float(img.double().mean()) / float(ref) - 1) < 0.015


def test_mesh_files_fail_by_name(tmp_path):
    bad = tmp_path / "bad.obj"
    bad.write_text("v 0 0 0\nv 1 0 0\nf 1 2 7\n")
    with pytest.raises(ValueError, match=r"bad.obj:3: face index"):
        read_obj(bad)
    base = _sphere_room({"type": "obj", "filename": str(tmp_path / "missing.obj")})
    with pytest.raises(ValueError, match=r"shapes\[2\]\.filename: cannot read"):
        scene_from_dict(base)
    base["shapes"][2] = {"type": "ply", "material": "w"}
    with pytest.raises(ValueError, match=r"shapes\[2\]\.filename: missing"):
        scene_from_dict(base)
    sliver = tmp_path / "sliver.obj"       # one good, one degenerate triangle: a warning
    sliver.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 2 0 0\nf 1 2 3\nf 1 2 4\n")
    base["shapes"][2] = {"type": "obj", "filename": str(sliver), "material": "w"}
    with pytest.warns(UserWarning, match=r"1 zero-area .* faces\[1\]"):
        assert scene_from_dict(base).geometry.num_planar == 2 + 1
    assert math.isfinite(float(read_obj(sliver)[0].sum()))
