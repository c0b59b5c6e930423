"""Multiplexed MLT: the per-technique target, b, the image mean, the torus, the dark scene.

Statistical tolerances are k standard errors of the run (k = 4 unless said),
from b's error (the spread of the bootstrap's stratified passes) and the spread
of the chains' means; the committed path_mis references (16.8M paths) have an
image-mean error near 0.05 %, small beside them. ``DC_SEED_OFFSET`` shifts
every seed here.
"""

import copy

import pytest
import torch
import yaml
from conftest import SEED_OFFSET
from test_render_helpers import dark_scene

from diffusion_course.render import render
from diffusion_course.render.bdpt import bdpt_dimension, bdpt_trace
from diffusion_course.render.film import get_integrator, splat
from diffusion_course.render.imageio import read_pfm
from diffusion_course.render.loader import scene_from_dict
from diffusion_course.render.mmlt import MMLTTarget, mmlt_dimension, techniques
from diffusion_course.render.pss import luminance
from diffusion_course.render.pss_kernels import MCMCOptions, pssmlt_schedule
from diffusion_course.render.pssmlt import bootstrap, run_chains

SCENES = {name: yaml.safe_load(open(f"configs/scenes/{name}.yaml"))
          for name in ("cornell_box", "cornell_spheres")}
REF = {name: read_pfm(f"benchmarks/render_ref_{name}.pfm").double() for name in SCENES}


def scene_of(name, res=16, max_depth=8, dtype=torch.float32):
    d = copy.deepcopy(SCENES[name])
    d["camera"]["resolution"] = [res, res]
    d["render"]["max_depth"] = max_depth
    return scene_from_dict(d, dtype=dtype, name=name)


def seed(k):
    return k + SEED_OFFSET


# -- the target -----------------------------------------------------------------------------

def test_technique_table_and_dimension():
    st = techniques(3)
    assert st.tolist() == [[0, 2], [1, 1], [0, 3], [1, 2], [2, 1], [0, 4], [1, 3], [2, 2], [3, 1]]
    assert techniques(8).shape == (8 * 11 // 2, 2)
    assert mmlt_dimension(5) == bdpt_dimension(5) + 1
    with pytest.raises(ValueError, match="max_depth"):
        techniques(0)


@pytest.mark.parametrize("name", ["cornell_box", "cornell_spheres"])
def test_target_is_bdpts_weighted_technique_exactly(name):
    """On fixed u, the target with technique j is T times BDPT's MIS-weighted contribution of j
    (from bdpt_trace's record), and the T techniques' splats add up to BDPT's image."""
    scene = scene_of(name, res=8, max_depth=4, dtype=torch.float64)
    target = MMLTTarget(scene)
    T, n = target.count, 2048
    u = torch.rand(n, target.dim, generator=torch.Generator().manual_seed(seed(1)), dtype=torch.float64)
    record = []
    film_b, value_b, _ = bdpt_trace(scene, u[:, :-1], record=record)
    expected = {(r["s"], r["t"]): r for r in record}
    img = torch.zeros(scene.camera.num_pixels, 3, dtype=torch.float64)
    seen = 0
    for j, (s, t) in enumerate(techniques(4).tolist()):
        uj = u.clone()
        uj[:, -1] = (j + 0.5) / T
        assert (target.technique(uj) == torch.tensor([s, t])).all()
        _, film, value, c = target.trace(uj)
        want = torch.zeros(n, 3, dtype=torch.float64)
        if (s, t) in expected:
            r = expected[(s, t)]
            want[r["rows"]] = T * r["weight"][:, None] * r["value"]
        torch.testing.assert_close(value, want, rtol=1e-9, atol=1e-12)
        torch.testing.assert_close(c, luminance(want), rtol=1e-9, atol=1e-12)
        seen += int((c > 0).sum())
        splat(img, scene.camera, film, value / T)
    assert seen > 0.2 * n                       # the check covered real contributions
    ref = splat(torch.zeros_like(img), scene.camera, film_b, value_b)
    torch.testing.assert_close(img, ref, rtol=1e-9, atol=1e-12)


def test_inputs_are_validated_by_name():
    scene = scene_of("cornell_box", res=8, max_depth=3)
    with pytest.raises(ValueError, match="heuristic"):
        MMLTTarget(scene, heuristic="maximum")
    target = MMLTTarget(scene)
    with pytest.raises(ValueError, match="u: expected shape"):
        target.trace(torch.rand(4, target.dim - 1))
    with pytest.raises(ValueError, match="technique"):
        bdpt_trace(scene, torch.rand(4, bdpt_dimension(3)), technique=torch.zeros(4, 3, dtype=torch.long))
    with pytest.raises(ValueError, match="p_large"):
        render(scene, "mmlt", spp=1, options=MCMCOptions(p_large=1.5))
    integ = get_integrator("mmlt")
    assert integ.markov is not None and integ.dimension(scene) == target.dim
    # a NaN proposal carries nothing (the chain refuses it), never a NaN splat
    _, _, value, c = target.trace(torch.full((2, target.dim), float("nan")))
    assert (value == 0).all() and (c == 0).all()


# -- b and the chains -----------------------------------------------------------------------

def test_b_against_the_long_reference():
    """b = the mean luminance of all BDPT splats of a path: the path_mis reference's mean
    luminance (an estimate independent of BDPT), within 4 se of b (the reference's ~0.05 %
    error is small beside b's)."""
    target = MMLTTarget(scene_of("cornell_box"))
    boot = bootstrap(target, 1 << 16, 64, torch.Generator().manual_seed(seed(2)))
    ref_b = float(luminance(REF["cornell_box"].mean((0, 1))[None])[0])
    assert boot.b_se / boot.b < 0.03
    assert abs(boot.b - ref_b) < 4 * boot.b_se, (boot.b, ref_b, boot.b_se)
    assert (target.trace(boot.u)[3] > 0).all()  # chains start on paths that carry light


def test_chains_stay_on_the_torus_and_pick_every_length():
    scene = scene_of("cornell_spheres", res=8, max_depth=4)
    target = MMLTTarget(scene)
    gen = torch.Generator().manual_seed(seed(3))
    boot = bootstrap(target, 1 << 12, 256, gen)
    seen = {"lo": 1.0, "hi": 0.0, "k": set()}

    def check(accum, it, u):
        seen["lo"], seen["hi"] = min(seen["lo"], float(u.min())), max(seen["hi"], float(u.max()))
        seen["k"] |= set(target.technique(u).sum(1).sub(1).tolist())
        assert torch.isfinite(accum).all()

    _, stats = run_chains(target, pssmlt_schedule(MCMCOptions()), boot.u, gen, iterations=16,
                          callback=check)
    assert 0.0 <= seen["lo"] and seen["hi"] < 1.0
    assert seen["k"] == {1, 2, 3, 4}                # the chains move between path lengths
    assert 0.1 < float(stats.acceptance.mean()) < 0.95


# -- the image ------------------------------------------------------------------------------

def _check_mean(res, ref, k=4.0, k_cells=4.5, max_rel_se=None):
    m, se = res.image_mean()
    assert torch.isfinite(res.image).all()
    if max_rel_se is not None:
        assert (se / m).max() < max_rel_se     # the run resolves what it claims to
    ref_mean = ref.mean((0, 1))
    assert ((m - ref_mean).abs() < k * se).all(), (m, ref_mean, se)
    if k_cells is None:
        return
    # The 4 x 4 film cells (48 comparisons: 4.5 se, a false alarm below 1 in 2000 runs).
    mc, sec = res.image_mean(cells=True)
    cells = ref.reshape(4, ref.shape[0] // 4, 4, ref.shape[1] // 4, 3).mean((1, 3)).reshape(16, 3)
    z = (mc - cells) / sec
    assert z.abs().max() < k_cells, z


def test_image_mean_matches_path_tracing_fast():
    """The image's error is mostly b's: one technique times T is a heavier-tailed estimator
    than BDPT's sum (seen: b's error 1.4 % at 65k paths, the chains' own 1 %). Cells at 6 se,
    as for pssmlt: in 8 iterations the cells' errors still carry the bootstrap's, shared
    with b. The spheres scene is in the slow tier (its b needs ~1M paths, below)."""
    opts = MCMCOptions(chains=2048, bootstrap=1 << 16, film_balance=False)
    res = render(scene_of("cornell_box"), "mmlt", spp=64, seed=seed(4), options=opts)
    _check_mean(res, REF["cornell_box"], k_cells=6.0, max_rel_se=0.03)
    assert res.stats.stuck_fraction < 0.05


def test_no_light_path_gives_a_black_image_and_a_message():
    with pytest.warns(UserWarning, match="b = 0"):
        res = render(dark_scene(), "mmlt", spp=4, options=MCMCOptions(chains=16, bootstrap=4096))
    assert res.bootstrap.b == 0 and "b = 0" in res.message
    assert torch.equal(res.image, torch.zeros_like(res.image))


def test_cli_renders_mmlt(tmp_path):
    from diffusion_course.render.cli import main
    scene = "configs/scenes/cornell_box.yaml"
    assert main(["--scene", scene, "--integrator", "mmlt", "--spp", "1", "--resolution", "8", "8",
                 "--max-depth", "3", "--mcmc", "chains=64", "--mcmc", "bootstrap=512",
                 "--out", str(tmp_path)]) == 0
    img = read_pfm(tmp_path / "cornell_box_mmlt.pfm")
    assert img.shape == (8, 8, 3) and torch.isfinite(img).all() and img.sum() > 0
    with pytest.raises(SystemExit):
        main(["--scene", scene, "--integrator", "mmlt", "--spp", "1", "--mcmc", "chains=0"])


# -- slow: the 0.5 % claim ------------------------------------------------------------------

@pytest.mark.slow
@pytest.mark.parametrize("name,max_rel_se,k_cells", [("cornell_box", 0.01, 4.5),
                                                     ("cornell_spheres", 0.02, None)])
def test_image_mean_long_run(name, max_rel_se, k_cells):
    """1M bootstrap paths and ~1M chain steps at 64x64: the image mean within 4 se of the
    reference, se below 1 % on the box (seen: 0.5 %), 2 % on the spheres (seen: 1.3 %).

    The spheres' b is heavy-tailed: the light seen in the mirror sphere is one technique of
    one length (a bin of width 1 / T of u_T) with c ~ 3400 b, about 1 path in 90 000 (seen:
    6 in 524 288). A bootstrap of 65k paths misses it half the time, and then b is ~5 % low
    with an error that does not show it; 1M paths see ~12. For the same reason the cells
    are not checked there: the chains the bootstrap starts on the mirror's light stay for
    the whole run, so that cell's mean is the bootstrap's estimate of it, whose error the
    chains' spread does not see (seen: z = -8.5 in one cell at 65k paths, the same at 8x
    the iterations, while BDPT's own cells agree with the reference)."""
    opts = MCMCOptions(chains=8192, bootstrap=1 << 20, film_balance=False)
    res = render(scene_of(name, res=64), "mmlt", spp=256, seed=seed(5), options=opts)
    _check_mean(res, REF[name], k_cells=k_cells, max_rel_se=max_rel_se)
