"""Differential test against Mitsuba 3 (optional: skipped when mitsuba is not installed).

Mitsuba's own Cornell box (``mitsuba.cornell_box()``, checked against Mitsuba 3.9) has the
geometry, materials and camera of ``configs/scenes/cornell_box.yaml``; with a box filter,
max depth 8 and Russian roulette from depth 5 (its ``path`` integrator's default, ours in
the YAML) both renderers estimate the same image, so they must agree in mean and per pixel
within Monte Carlo noise. Sample counts are sized so that a 3% scale error fails the
per-pixel test (it fails at about 3.5 against a bound of 1.37).
"""

import math

import pytest
import torch

try:                                   # absent, or installed without its libraries
    import mitsuba as mi
except ImportError as err:
    pytest.skip(f"mitsuba not importable: {err}", allow_module_level=True)

from test_render_helpers import pixel_stats  # noqa: E402

from diffusion_course.render.camera import PinholeCamera  # noqa: E402
from diffusion_course.render.loader import load_scene  # noqa: E402


def _mitsuba_scene(res):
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
    d["integrator"].update(max_depth=8, rr_depth=5)
    return mi.load_dict(d)


def test_cornell_box_matches_mitsuba():
    res = 12
    ours = load_scene("configs/scenes/cornell_box.yaml")
    assert ours.max_depth == 8
    ours.camera = PinholeCamera([0, 0, 3.9], [0, 0, 0], [0, 1, 0], 39.3077, [res, res])
    mean, var = pixel_stats(ours, "path_mis", 1_000_000, seed=0)
    # Mitsuba's per-pixel noise from independent runs (16 seeds of 512 spp).
    scene = _mitsuba_scene(res)
    runs = torch.stack([torch.tensor(mi.render(scene, spp=512, seed=s).numpy()).double().reshape(-1, 3)
                        for s in range(16)])
    m_mean, m_var = runs.mean(0), runs.var(0) / len(runs)
    z = (mean - m_mean) / (var + m_var).sqrt().clamp_min(1e-12)
    total = (mean - m_mean).sum(0).abs() / (var + m_var).sum(0).sqrt()
    msg = (f"ours {mean.mean(0).tolist()} mitsuba {m_mean.mean(0).tolist()} "
           f"ratio {(mean.mean(0) / m_mean.mean(0)).tolist()} total z {total.tolist()} "
           f"mean z^2 {(z ** 2).mean().item():.3f}")
    assert (total < 4).all(), msg                                # image means: 4 standard errors
    assert abs((z ** 2).mean().item() - 1) < 4 * math.sqrt(2 / z.numel()) + 0.1, msg


@pytest.mark.parametrize("name", ["cornell_box", "caustic_sphere"])
def test_scene_files_render_the_image_mean_of_mitsuba(name):
    """The benchmark's scene files (``configs/scenes/<name>.xml``), loaded by each renderer,
    are the same scene: over 8 seeds of 8 spp at 128 x 128 the image means agree per channel
    within 4 standard errors (from the spread over seeds; the caustic's fireflies make its
    errors the larger)."""
    from diffusion_course.render.render import render
    path = f"configs/scenes/{name}.xml"
    ours = load_scene(path)
    _mitsuba_scene(12)                       # picks a usable variant
    scene = mi.load_file(path)
    a = torch.stack([render(ours, "path_mis", spp=8, seed=s, workers=1).image.double().mean((0, 1))
                     for s in range(8)])
    b = torch.stack([torch.tensor(mi.render(scene, spp=8, seed=s).numpy())[..., :3].double().mean((0, 1))
                     for s in range(8)])
    z = (a.mean(0) - b.mean(0)) / ((a.var(0) + b.var(0)) / 8).sqrt()
    assert (z.abs() < 4).all(), (a.mean(0).tolist(), b.mean(0).tolist(), z.tolist())
