"""The dense ray searches compiled with ``torch.compile`` (``Geometry.compile``) find the
same hits as eager: every stored scene renders bitwise equal both ways."""

import copy

import pytest
import torch

from diffusion_course.render.loader import load_scene
from diffusion_course.render.render import render


@pytest.mark.slow          # compilation takes tens of seconds per scene
@pytest.mark.parametrize("name", ["cornell_box", "cornell_spheres", "pool"])
def test_compiled_searches_render_bitwise_equal(name):
    scene = load_scene(f"configs/scenes/{name}.yaml")
    fast = copy.copy(scene)
    fast.geometry = copy.copy(scene.geometry).compile()
    assert fast.geometry._kernels is not None and scene.geometry._kernels is None
    for integrator in ("path_mis", "light"):
        a = render(scene, integrator, spp=1, seed=5, workers=1).image
        b = render(fast, integrator, spp=1, seed=5, workers=1).image
        assert torch.equal(a, b), integrator
    assert fast.geometry.compile(False)._kernels is None


@pytest.mark.slow
def test_compiled_searches_keep_path_values_and_gradients():
    # Primary-sample-space integrators differentiate path_trace in u: the compiled
    # search must leave both the values and their gradients unchanged.
    from diffusion_course.render.pathtracer import path_dimension, path_trace
    scene = load_scene("configs/scenes/cornell_spheres.yaml")
    fast = copy.copy(scene)
    fast.geometry = copy.copy(scene.geometry).compile()
    u0 = torch.rand(4096, path_dimension(scene.max_depth, True), generator=torch.Generator().manual_seed(2))
    out = []
    for s in (scene, fast):
        u = u0.clone().requires_grad_()
        _, value = path_trace(s, u)
        value.sum().backward()
        out.append((value.detach(), u.grad))
    assert out[0][1].abs().sum() > 0                     # gradients really flow
    assert torch.equal(out[0][0], out[1][0]) and torch.equal(out[0][1], out[1][1])
