"""Path-space MLT never splats an undefined value: a bidirectional mutation that re-traces a
mirror edge onto the vertex after it (a zero-length edge, f = 0 / 0) is not a proposal, a
proposal whose f is not finite is rejected with f = 0, and a non-finite splat raises."""

import os

import pytest
import torch
from test_render_bdpt import _scene

from diffusion_course.render import mlt
from diffusion_course.render.mlt import MLTOptions, _contribution, _splat, mlt_bootstrap, mlt_step
from diffusion_course.render.mlt_mutations import bidirectional_mutation, path_densities

SEED_OFFSET = int(os.environ.get("DC_SEED_OFFSET", "0"))

# Camera -> a point on the mirror sphere -> the point of the ceiling light its mirror
# direction hits (float32, as the tracer found them at 64 x 64).
_MIRROR_TO_LIGHT = [[-0.3486576378, -0.3209865093, -0.0680174828],
                    [-0.2033737749, 0.9900000095, 0.0496105924]]


def _mirror_light_paths(scene, chains):
    kmax = scene.max_depth
    points = torch.zeros(chains, kmax, 3, dtype=scene.dtype)
    points[:, :2] = torch.tensor(_MIRROR_TO_LIGHT, dtype=scene.dtype)
    prims = torch.zeros(chains, kmax, dtype=torch.long)
    prims[:, 0] = 7                                     # the mirror sphere; 0 is the light
    return points, prims, torch.full((chains,), 2, dtype=torch.long)


def test_bidirectional_mutation_never_proposes_a_zero_length_edge():
    """From camera -> mirror -> light, inserting a camera-side vertex after the mirror vertex
    traces the same mirror ray and lands on the light vertex itself. Such a y (two equal
    consecutive vertices) must come back invalid; the other proposals stay valid."""
    scene = _scene("cornell_spheres", res=64)
    assert bool(scene.materials.delta[scene.prim_material[7]])
    points, prims, length = _mirror_light_paths(scene, 4096)
    f = _contribution(scene, points[:1], prims[:1], length[:1])
    assert float(f.sum()) > 0                            # a path that carries light
    gen = torch.Generator().manual_seed(3 + SEED_OFFSET)
    yp, yq, yk, ok, _, _ = bidirectional_mutation(scene, points, prims, length, gen, 2, scene.max_depth)
    i = torch.arange(1, yp.shape[1], device=yp.device)[None]
    same = ((yp[:, 1:] == yp[:, :-1]).all(-1) & (i < yk[:, None])).any(1)
    assert int(same.sum()) > 0                           # the configuration does occur
    assert not bool((ok & same).any())
    assert int(ok.sum()) > 0.3 * len(ok)                 # and only it is refused
    fy = _contribution(scene, yp[ok], yq[ok], yk[ok])
    assert bool(torch.isfinite(fy).all())
    pc, pl, _ = path_densities(scene, yp[ok], yq[ok], yk[ok])
    assert not bool(torch.isnan(pc).any() | torch.isnan(pl).any())


def test_a_proposal_with_undefined_f_is_rejected_and_splats_nothing(monkeypatch):
    """Plant NaN in every proposal's f: none is accepted, every chain keeps its path, the
    proposals' f is 0 and both expected-value splats stay finite."""
    scene = _scene("cornell_spheres", res=16)
    cfg = MLTOptions(chains=64, bootstrap=1024)
    state, _, _ = mlt_bootstrap(scene, cfg, torch.Generator().manual_seed(5 + SEED_OFFSET))

    def nan_f(scene_, points, prims, length):
        return torch.full((points.shape[0], 3), float("nan"), dtype=points.dtype)
    monkeypatch.setattr(mlt, "_contribution", nan_f)
    gen = torch.Generator().manual_seed(6 + SEED_OFFSET)
    new, prop, info = mlt_step(scene, state, cfg, gen)
    assert not bool(info["accepted"].any()) and bool((info["accept_prob"] == 0).all())
    assert torch.equal(new.points, state.points) and torch.equal(new.f, state.f)
    assert bool((prop.f == 0).all())
    accum = torch.zeros(scene.camera.num_pixels, 3, dtype=torch.float64)
    _splat(accum, scene, state, 1.0 - info["accept_prob"])
    _splat(accum, scene, prop, info["accept_prob"])
    assert bool(torch.isfinite(accum).all()) and float(accum.sum()) > 0


def test_a_non_finite_splat_raises_by_name():
    """A NaN f reaching the film raises, even with splat weight 0 (where 0 * NaN is NaN)."""
    scene = _scene("cornell_spheres", res=16)
    state, _, _ = mlt_bootstrap(scene, MLTOptions(chains=8, bootstrap=512),
                                torch.Generator().manual_seed(7 + SEED_OFFSET))
    state.f[2] = float("nan")
    accum = torch.zeros(scene.camera.num_pixels, 3, dtype=torch.float64)
    with pytest.raises(FloatingPointError, match="mlt: a non-finite value"):
        _splat(accum, scene, state, torch.zeros(8, dtype=torch.float64))
