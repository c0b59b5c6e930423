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
