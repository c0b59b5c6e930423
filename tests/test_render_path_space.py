"""Path space: f(x) and the techniques' area densities agree with the integrators, and
their MIS combination is unbiased against the closed-form direct lighting."""

import math

import torch
from test_render_helpers import form_factor_irradiance, form_factor_scene

from diffusion_course.render.lighttracer import light_trace
from diffusion_course.render.path_space import (
    Path,
    measurement_contribution,
    path_mis_weights,
    technique_pdfs,
)
from diffusion_course.render.sampling import coordinate_frame, square_to_cosine_hemisphere, to_world

LIGHT_PRIM = 1


def _camera_vertex(scene, film):
    o, d = scene.camera.generate_ray(film)
    t, prim = scene.geometry.intersect(o, d)
    return o + t[:, None] * d, prim


def test_mis_combination_of_camera_and_nee_is_unbiased():
    """sum_i mean_i[w_i f / p_i] over the camera and NEE techniques = rho / pi * E(x_1)."""
    scene = form_factor_scene()
    n = 200_000
    g = torch.Generator().manual_seed(0)
    film = torch.full((n, 2), 0.5)
    x1, prim1 = _camera_vertex(scene, film)
    assert (prim1 == 0).all()
    exact = 0.5 / math.pi * form_factor_irradiance(x1[:1, 0].double(), x1[:1, 2].double()).item()
    # Camera technique: cosine sampling from x_1; only paths that hit the light count.
    ng = torch.tensor([[0.0, 1.0, 0.0]]).expand(n, 3)
    s, t = coordinate_frame(ng)
    w = to_world(square_to_cosine_hemisphere(torch.rand(n, 2, generator=g)), s, t, ng)
    th, prim2 = scene.geometry.intersect(x1 + 1e-4 * ng, w)
    hit = prim2 == LIGHT_PRIM
    x2 = x1 + 1e-4 * ng + th[:, None].clamp(max=1e3) * w
    est = torch.zeros(n, dtype=torch.float64)
    path = Path(torch.stack([x1[hit], x2[hit]], 1), torch.stack([prim1[hit], prim2[hit]], 1))
    pdfs = technique_pdfs(scene, path)
    wts = path_mis_weights({k: pdfs[k] for k in ("camera", "nee")})
    est[hit] = (wts["camera"] * measurement_contribution(scene, path)[:, 0] / pdfs["camera"]).double()
    cam_part = est
    # NEE technique: x_2 uniform on the light.
    y, _ = scene.geometry.sample_point(torch.full((n,), LIGHT_PRIM), torch.rand(n, 2, generator=g))
    path = Path(torch.stack([x1, y], 1), torch.stack([prim1, torch.full((n,), LIGHT_PRIM)], 1))
    pdfs = technique_pdfs(scene, path)
    wts = path_mis_weights({k: pdfs[k] for k in ("camera", "nee")})
    nee_part = (wts["nee"] * measurement_contribution(scene, path)[:, 0] / pdfs["nee"]).double()
    total = cam_part.mean() + nee_part.mean()
    se = math.sqrt(cam_part.var() / n + nee_part.var() / n)
    assert abs(total.item() - exact) < 4 * se + 1e-6 * exact          # 4 standard errors
    # A planted error in one density biases the combination beyond that bound.
    biased = cam_part.mean() * 1.1 + nee_part.mean()
    assert abs(biased.item() - exact) > 4 * se


def test_weights_sum_to_one_and_light_technique_matches_light_tracing():
    scene = form_factor_scene()
    n = 20_000
    u = torch.rand(n, 5, generator=torch.Generator().manual_seed(1))
    film, value, rows = light_trace(scene, u, max_depth=2)
    # Rebuild the same light paths: x_2 on the light, x_1 where the emitted ray lands.
    y, ny, w, _, _, _ = scene.lights.sample_emission(u, scene.features.emitters)
    t, prim = scene.geometry.intersect(y + 1e-4 * ny, w)
    x1 = y + 1e-4 * ny + t[:, None] * w
    path = Path(torch.stack([x1[rows], y[rows]], 1),
                torch.stack([prim[rows], torch.full_like(rows, LIGHT_PRIM)], 1))
    f = measurement_contribution(scene, path)
    pdfs = technique_pdfs(scene, path)
    torch.testing.assert_close(f / pdfs["light"][:, None], value, rtol=2e-3, atol=1e-7)
    for heuristic in ("balance", "power"):
        wts = path_mis_weights(pdfs, heuristic=heuristic)
        torch.testing.assert_close(sum(wts.values()), torch.ones(len(rows)), rtol=1e-5, atol=1e-6)
    # Camera and light densities both positive: all three techniques can make these paths.
    assert (pdfs["camera"] > 0).all() and (pdfs["nee"] > 0).all() and (pdfs["light"] > 0).all()
