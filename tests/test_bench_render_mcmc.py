"""The render_mcmc benchmark's geometric masks and its masked error (no rendering)."""

import importlib.util
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
BENCH = ROOT / "scripts" / "bench"


def _load(name: str):
    sys.path.insert(0, str(BENCH))
    spec = importlib.util.spec_from_file_location(name, BENCH / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault(name, module)
    spec.loader.exec_module(module)
    return module


bench = _load("render_mcmc")


def _scene(path, res):
    return bench._at_resolution(bench.load_scene(ROOT / path), res)


def test_refraction_obeys_snell_and_reports_total_internal_reflection():
    d = torch.nn.functional.normalize(torch.tensor([[0.6, -0.8, 0.0], [0.95, -0.3122, 0.0]]), dim=-1)
    n = torch.tensor([[0.0, 1.0, 0.0]] * 2)
    wt, ok = bench._refract(d, n, 1 / 1.5)
    assert ok.all()
    sin_i, sin_t = d[:, 0], wt[:, 0]
    assert torch.allclose(sin_t, sin_i / 1.5, atol=1e-6) and (wt[:, 1] < 0).all()
    _, ok = bench._refract(d, n, 1.5)      # leaving glass: 0.6 * 1.5 < 1, 0.95 * 1.5 > 1 (TIR)
    assert ok[0] and not ok[1]


def test_caustic_mask_sees_the_floor_through_the_sphere():
    scene = _scene("configs/scenes/caustic_sphere.xml", 32)
    sds = bench.sds_mask(scene)
    direct = bench.direct_view_mask(scene)
    assert 5 < int(sds.sum()) < 0.2 * sds.numel()
    assert not (sds & direct).any()        # those pixels see the glass first
    # Every masked pixel's centre ray hits the sphere (centre (0, -0.5, 0), radius 0.5).
    cam = scene.camera
    rows, cols = sds.nonzero(as_tuple=True)
    film = torch.stack([(cols + 0.5) / cam.width, (rows + 0.5) / cam.height], -1)
    o, d = cam.generate_ray(film)
    t, prim = scene.geometry.intersect(o, d)
    p = o + t[:, None] * d
    assert (((p - torch.tensor([0.0, -0.5, 0.0])).norm(dim=-1) - 0.5).abs() < 1e-3).all()


def test_pool_floor_mask_is_under_the_water():
    scene = _scene("configs/scenes/pool.yaml", 32)
    mask = bench.pool_floor_mask(scene)
    assert 0.1 * mask.numel() < int(mask.sum()) < mask.numel()
    assert not (mask & bench.direct_view_mask(scene)).any()   # seen through the water only


def test_masked_rel_mse_is_the_relative_mse_of_the_masked_pixels():
    g = torch.Generator().manual_seed(3)
    img, ref = torch.rand(8, 8, 3, generator=g), torch.rand(8, 8, 3, generator=g)
    mask = torch.zeros(8, 8, dtype=torch.bool)
    mask[2:5, 1:7] = True
    want = bench.relative_mse(img[2:5, 1:7].contiguous(), ref[2:5, 1:7].contiguous())
    assert abs(bench.masked_rel_mse(img, ref, mask) - want) < 1e-6
    everything = torch.ones(8, 8, dtype=torch.bool)
    assert abs(bench.masked_rel_mse(img, ref, everything) - bench.relative_mse(img, ref)) < 1e-6
