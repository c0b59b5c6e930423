"""Differential test against Mitsuba 3 (optional: skipped when mitsuba is not installed).

Mitsuba's own Cornell box (``mitsuba.cornell_box()``) has the geometry, materials and
camera of ``configs/scenes/cornell_box.yaml``; with a box filter and max depth 8 both
renderers estimate the same image, so they must agree in mean and per pixel within noise.
"""

import math

import pytest
import torch

mi = pytest.importorskip("mitsuba")

from test_render_helpers import pixel_stats  # noqa: E402

from diffusion_course.render.camera import PinholeCamera  # noqa: E402
from diffusion_course.render.loader import load_scene  # noqa: E402


def _mitsuba_image(res, spp, seed):
    for variant in ("scalar_rgb", "llvm_ad_rgb"):
        try:
            mi.set_variant(variant)
            break
        except Exception:
            continue
    else:
        pytest.skip("no usable mitsuba variant")
    d = mi.cornell_box()
    d["sensor"]["film"].update(width=res, height=res, rfilter={"type": "box"})
    d["integrator"]["max_depth"] = 8
    scene = mi.load_dict(d)
    return torch.tensor(mi.render(scene, spp=spp, seed=seed).numpy()).double()


def test_cornell_box_matches_mitsuba():
    res = 12
    ours = load_scene("configs/scenes/cornell_box.yaml")
    ours.camera = PinholeCamera([0, 0, 3.9], [0, 0, 0], [0, 1, 0], 39.3077, [res, res])
    mean, var = pixel_stats(ours, "path_mis", 100_000, seed=0)
    # Mitsuba's per-pixel noise from independent runs (16 seeds).
    runs = torch.stack([_mitsuba_image(res, 64, s).reshape(-1, 3) for s in range(16)])
    m_mean, m_var = runs.mean(0), runs.var(0) / len(runs)
    z = (mean - m_mean) / (var + m_var).sqrt().clamp_min(1e-12)
    total = (mean - m_mean).sum(0).abs() / (var + m_var).sum(0).sqrt()
    assert (total < 4).all()                                     # image means: 4 standard errors
    assert abs((z ** 2).mean().item() - 1) < 4 * math.sqrt(2 / z.numel()) + 0.1
