"""The progressive render loop: waves on worker threads give the same image for any thread
count, a time budget keeps a prefix of the waves, the furnace's exact radiance, bad input."""

import os

import pytest
import torch
from test_render_helpers import form_factor_scene, furnace_scene

from diffusion_course.render import film
from diffusion_course.render.film import Integrator, get_integrator
from diffusion_course.render.render import render
from diffusion_course.render.waves import render_wave, wave_seed, waves_in_order

SEED = 3 + int(os.environ.get("DC_SEED_OFFSET", "0"))


@pytest.mark.parametrize("name", ["path", "path_mis", "light"])
@pytest.mark.parametrize("passes", [1, 5])
def test_image_does_not_depend_on_the_number_of_workers(name, passes):
    """Per-wave seeds, per-wave films and a sum in wave order: bitwise-equal images.
    ``passes`` passes per wave (batch_paths = passes * 64 pixels); 12 spp = 12 waves of
    one pass, or waves of 5, 5 and 2 passes (the last one partial)."""
    scene = form_factor_scene(res=8) if name != "path" else furnace_scene(res=8)
    images = [render(scene, name, spp=12, seed=1, batch_paths=64 * passes, workers=w).image
              for w in (1, 2, 3)]
    assert torch.isfinite(images[0]).all() and images[0].amax() > 0
    assert torch.equal(images[0], images[1]) and torch.equal(images[0], images[2])


@pytest.mark.parametrize("processes", [True, False])
def test_forked_and_threaded_workers_yield_the_waves_in_order(processes):
    """The two worker kinds (forked processes, the threads fallback) against waves rendered
    one by one: the same films, in wave order, ending where ``passes`` says."""
    scene, integ = form_factor_scene(res=8), get_integrator("path_mis")

    def job(wave, k):
        return render_wave(scene, integ, wave, k, 5, 64)
    def passes(wave):
        return (1, 2, 1, 3, 1)[wave] if wave < 5 else 0
    torch.set_num_threads(1)                   # (the conftest's setting, made explicit)
    got = list(waves_in_order(job, passes, 3, 64, processes=processes))
    assert [k for k, _ in got] == [1, 2, 1, 3, 1]
    for wave, (k, f) in enumerate(got):
        assert f.dtype == torch.float64 and torch.equal(f, job(wave, k))


def test_time_budget_is_kept_and_renders_a_prefix_of_the_waves():
    """Under a time budget, waves not started are cancelled newest first: the image is
    exactly the ``spp = m`` render (waves 0 .. m-1), finished within about one wave."""
    scene = furnace_scene(res=8)
    ref = torch.full((8, 8, 3), 2.0)
    res = render(scene, "path", seconds=0.3, seed=2, batch_paths=64, workers=2,
                 reference=ref, interval=0.05)
    # One wave is 64 paths (a few ms); 0.25 s of slack for a machine shared with others.
    assert 0.3 <= res.seconds < 0.55 and res.spp >= 2 and res.workers == 2
    assert len(res.curve) >= 2 and res.curve[-1]["spp"] == res.spp
    assert all(c["seconds"] <= res.seconds for c in res.curve)
    same = render(scene, "path", spp=res.spp, seed=2, batch_paths=64, workers=1)
    assert torch.equal(res.image, same.image)


def test_furnace_radiance_and_independent_waves():
    """Inside the furnace (albedo 0.5, L = 1) every pixel's expectation is
    (1 - 0.5^40) / (1 - 0.5): the 2-worker image's pixel mean is within 4 standard errors
    of it. Waves must be independent: 16 one-pass waves cut the spread between pixels
    16-fold against one pass. The ratio of the two pixel variances is 1/16 up to heavy-tailed
    sampling error (16x the ratio ranged 0.56 .. 2.3 over 40 seeds), so < 1/4 keeps a 1.7x
    margin above that and still separates it from 1, what waves sharing one seed give."""
    scene = furnace_scene(albedo=0.5, res=16)
    exact = (1 - 0.5 ** scene.max_depth) / (1 - 0.5)
    one = render(scene, "path", spp=1, seed=SEED, batch_paths=256, workers=2).image[..., 0]
    many = render(scene, "path", spp=16, seed=SEED, batch_paths=256, workers=2).image[..., 0]
    se = many.std() / many.numel() ** 0.5
    assert abs(many.mean() - exact) < 4 * se
    assert many.var() / one.var() < 1 / 4


def test_wave_seeds_are_distinct_32_bit_streams():
    """torch's CPU generator reads 32 bits of a seed: a render's wave seeds must differ there."""
    seeds = [wave_seed(7, w) for w in range(20_000)]
    assert len(set(seeds)) == len(seeds) and all(0 <= s < 2 ** 32 for s in seeds)
    assert wave_seed(7, 0) != wave_seed(8, 0) != wave_seed(7 + 2 ** 32, 0)


def test_torch_threads_are_restored_even_when_a_wave_fails(monkeypatch):
    scene = furnace_scene(res=4)
    before = torch.get_num_threads()

    def boom(scene, u, features=None):
        raise RuntimeError("boom")
    monkeypatch.setitem(film.INTEGRATORS, "boom",
                        Integrator("boom", boom, lambda s: 2 + 4 * 39, True))
    try:
        torch.set_num_threads(2)
        render(scene, "path", spp=2, workers=2)
        assert torch.get_num_threads() == 2
        with pytest.raises(RuntimeError, match="boom"):
            render(scene, "boom", spp=8, batch_paths=16, workers=2)
        # A wave failing in a forked worker (wave 1, not the caller's wave 0) is raised too.
        def boom_later(scene, u, features=None):
            if os.getpid() != parent:
                raise RuntimeError("boom in a worker")
            return film.INTEGRATORS["path"].trace(scene, u, features)
        parent = os.getpid()
        monkeypatch.setitem(film.INTEGRATORS, "boom",
                            Integrator("boom", boom_later, lambda s: 2 + 4 * 39, True))
        with pytest.raises(RuntimeError, match="boom in a worker"):
            render(scene, "boom", spp=8, batch_paths=16, workers=2)
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def test_invalid_workers_and_batch_paths():
    scene = furnace_scene(res=4)
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="workers"):
            render(scene, "path", spp=1, workers=bad)
    with pytest.raises(ValueError, match="batch_paths"):
        render(scene, "path", spp=1, batch_paths=0)


def test_streamed_samples_estimate_the_image_of_up_front_samples():
    """``path_mis`` reads its samples from a ``SampleStream`` (each vertex's block drawn for
    the paths still alive); the same integrator fed the whole ``u`` up front must estimate
    the same image. Glass, a mirror, Russian roulette (cornell_spheres, 12 x 12): per channel
    the image means differ by less than 4 standard errors (from 8 seeds of each), and the
    per-pixel z^2 averages 1 within 4 of its standard errors (sqrt(2 / 432)) plus 0.15 for
    the heavy tails of the caustics. A stream giving every column of a block the same number
    fails."""
    import yaml

    from diffusion_course.render.loader import scene_from_dict
    with open("configs/scenes/cornell_spheres.yaml") as f:
        spec = yaml.safe_load(f)
    spec["camera"]["resolution"] = [12, 12]
    scene = scene_from_dict(spec)
    streamed = get_integrator("path_mis")
    assert streamed.streams
    up_front = Integrator("path_mis", streamed.trace, streamed.dimension, True)

    def images(integ):
        return torch.stack([render(scene, integ, spp=128, seed=SEED + 100 * s, workers=1).image.double()
                            for s in range(8)]).reshape(8, -1, 3)
    a, b = images(streamed), images(up_front)
    diff = a.mean(0) - b.mean(0)
    var = (a.var(0) + b.var(0)) / 8
    total = diff.sum(0).abs() / var.sum(0).sqrt()
    z2 = (diff ** 2 / var.clamp_min(1e-20)).mean()
    assert (total < 4).all(), total
    assert abs(z2 - 1) < 4 * (2 / diff.numel()) ** 0.5 + 0.15, z2


def test_sample_stream_blocks_are_fixed_numbers():
    """A block of a ``SampleStream`` depends on (seed, start) only: read in any order, for
    any rows, row i is the same number (common random numbers across scenes); other
    starts and seeds give other numbers; a film point array of the wrong shape is refused."""
    from diffusion_course.render.samples import SampleStream, sample_block
    film = torch.rand(100, 2)
    a, b = SampleStream(film, 23, 7), SampleStream(film, 23, 7)
    x = a.block(9, 7).clone()
    rows = torch.tensor([3, 50, 99])
    b.block(2, 7)                                   # another block read first
    assert torch.equal(sample_block(b, 9, 7, rows), x[rows])
    assert x.shape == (100, 7) and not torch.equal(x, a.block(2, 7))
    assert not torch.equal(x, SampleStream(film, 23, 8).block(9, 7))
    assert 0 <= float(x.min()) and float(x.max()) < 1
    with pytest.raises(ValueError, match="film"):
        SampleStream(torch.rand(10, 3), 23, 1)
