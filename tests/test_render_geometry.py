"""Ray intersection: the slab test for boxes against the same boxes as six rectangles.

The rectangles' dense test is the oracle: a box's surface is its six faces, so
both must find the same primitive at the same distance for every ray from
outside the boxes, and agree on every shadow segment. Ties at edges have
probability zero for random rays; distances agree to float32 rounding of the
two formulations, amplified by 1 / cos for grazing rays: within RAY_EPSILON
(1e-4, the offset below which the renderer cannot tell two points apart). (From inside the small box,
whose bottom lies on the floor, the two tie: either answer is the same point.)
"""

import dataclasses

import torch

from diffusion_course.render.geometry import RAY_EPSILON
from diffusion_course.render.loader import load_scene
from diffusion_course.render.sampling import square_to_uniform_sphere


def _rays(n, seed, lo, hi):
    g = torch.Generator().manual_seed(seed)
    o = lo + (hi - lo) * torch.rand(n, 3, generator=g)
    d = square_to_uniform_sphere(torch.rand(n, 2, generator=g))
    return o, d


def test_box_slab_test_matches_the_six_faces():
    scene = load_scene("configs/scenes/cornell_box.yaml")
    boxes = scene.geometry
    assert boxes.box_faces is not None and boxes.box_faces.shape == (2, 6)
    faces = dataclasses.replace(boxes, box_to_local=None, box_faces=None)
    # Origins anywhere in the room outside the boxes.
    o, d = _rays(30000, 0, -0.99, 0.99)
    local = torch.einsum("bij,nj->bni", boxes.box_to_local[:, :, :3], o) + boxes.box_to_local[:, None, :, 3]
    outside = (local.abs().amax(-1) > 1.0).all(0)
    o, d = o[outside], d[outside]
    t_ref, prim_ref = faces.intersect(o, d, False)
    t, prim = boxes.intersect(o, d, False)
    assert torch.equal(prim, prim_ref)
    assert torch.equal(torch.isfinite(t), torch.isfinite(t_ref))
    hit = torch.isfinite(t)
    torch.testing.assert_close(t[hit], t_ref[hit], atol=RAY_EPSILON, rtol=0)
    assert float((t[hit] - t_ref[hit]).abs().median()) < 1e-6      # typically float32 rounding
    box_rows = (prim[:, None] == boxes.box_faces.reshape(1, -1)).any(1)
    assert box_rows.float().mean() > 0.1            # the boxes are really exercised
    # Shadow segments of random lengths: blocked exactly when the faces say so.
    dist = 2.0 * torch.rand(o.shape[0], generator=torch.Generator().manual_seed(1))
    assert torch.equal(boxes.occluded(o, d, dist, False), faces.occluded(o, d, dist, False))


def test_rays_from_inside_a_box_hit_its_exit_face():
    scene = load_scene("configs/scenes/cornell_box.yaml")
    g = scene.geometry
    # The small box is [-1, 1]^3 scaled by 0.3 about (0.335, -0.7, 0.38): from its
    # centre every upward ray leaves through its top or a side, at a distance in
    # [0.3, 0.3 sqrt 3] (downward rays would tie its bottom with the floor).
    n = 5000
    o = torch.tensor([0.335, -0.7, 0.38]).expand(n, 3)
    d = square_to_uniform_sphere(torch.rand(n, 2, generator=torch.Generator().manual_seed(2)))
    d = torch.where(d[:, 1:2] < 0, d * torch.tensor([1.0, -1.0, 1.0]), d)
    t, prim = g.intersect(o, d, False)
    assert bool(torch.isin(prim, g.box_faces[0]).all())
    assert float(t.min()) > 0.3 - 1e-5 and float(t.max()) < 0.3 * 3 ** 0.5 + 1e-5
