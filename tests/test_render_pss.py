"""Primary-sample-space MCMC rendering: the target, Kelemen's mutation, PSSMLT, MALA/HMC in PSS.

Statistical tolerances are k standard errors of the run (k = 4 unless said),
from b's error (the spread of the bootstrap's stratified passes) and the spread
of the chains' means; the committed reference (16.8M path_mis paths, 1024
stratified passes) has an image-mean error near 0.05 %, small beside them.
``DC_SEED_OFFSET`` shifts every seed here.
"""

import copy
import math

import pytest
import torch
import yaml
from conftest import SEED_OFFSET
from test_render_helpers import dark_scene

from diffusion_course.render import render
from diffusion_course.render.film import Integrator, get_integrator
from diffusion_course.render.imageio import read_pfm
from diffusion_course.render.loader import scene_from_dict
from diffusion_course.render.options import resolve_options
from diffusion_course.render.pathtracer import path_dimension
from diffusion_course.render.pss import KelemenMutation, PSSTarget, luminance, wrap_unit
from diffusion_course.render.pss_kernels import MCMCOptions, Schedule
from diffusion_course.render.pssmlt import (bootstrap, expected_value_weights, large_step_mis_weights,
                                            run_chains)
from diffusion_course.samplers import MetropolisHastings

CORNELL = yaml.safe_load(open("configs/scenes/cornell_box.yaml"))
REF = read_pfm("benchmarks/render_ref_cornell_box.pfm").double()
REF_MEAN = REF.mean((0, 1))
REF_CELLS = REF.reshape(4, 32, 4, 32, 3).mean((1, 3)).reshape(16, 3)   # the 4 x 4 film cells


def cornell(res=16, max_depth=8, radiance_scale=1.0, dtype=torch.float32, mcmc=None):
    d = copy.deepcopy(CORNELL)
    d["camera"]["resolution"] = [res, res]
    d["render"]["max_depth"] = max_depth
    for shape in d["shapes"]:
        if "emission" in shape:
            shape["emission"] = [e * radiance_scale for e in shape["emission"]]
    if mcmc is not None:
        d["render"]["options"] = {"pssmlt": mcmc}
    return scene_from_dict(d, dtype=dtype, name="cornell_box")


def seed(k):
    return k + SEED_OFFSET


# -- the target and the mutation ------------------------------------------------------

def test_wrap_unit_stays_in_the_unit_interval_with_gradient_one():
    u = torch.tensor([-1e-9, -0.25, 0.0, 0.999999, 1.0, 3.5], requires_grad=True)
    w = wrap_unit(u)
    assert ((w >= 0) & (w < 1)).all()
    assert torch.allclose(w[1:], torch.tensor([0.75, 0.0, 0.999999, 0.0, 0.5]))
    (g,) = torch.autograd.grad(w.sum(), u)
    assert torch.equal(g, torch.ones_like(u))


def test_kelemen_small_step_offsets_have_the_exponential_law():
    """log |offset| is uniform on [log s1, log s2] and the sign is fair (Kelemen's Eq. 11)."""
    m = KelemenMutation(p_large=0.0)
    x = torch.full((4000, 8), 0.5, dtype=torch.float64)
    y = m.sample(x, torch.Generator().manual_seed(seed(1)))
    off = y - x
    t = ((off.abs().log() - math.log(m.s1)) / math.log(m.s2 / m.s1)).flatten().sort().values
    n = t.numel()
    ks = (t - torch.arange(1, n + 1, dtype=t.dtype) / n).abs().max()
    assert ks < 1.63 / math.sqrt(n)  # Kolmogorov-Smirnov at the 1 % level
    frac = (off > 0).double().mean()
    assert abs(frac - 0.5) < 4 * 0.5 / math.sqrt(n)


def test_kelemen_large_steps_and_wrapping():
    m = KelemenMutation(p_large=0.25)
    x = torch.tensor([[0.0, 1.0 - 1e-7]]).repeat(20000, 1)
    y = m.sample(x, torch.Generator().manual_seed(seed(2)))
    assert ((y >= 0) & (y < 1)).all()
    large = ((y - x).abs() > m.s2 + 1e-6) & ((y - x).abs() < 1 - m.s2 - 1e-6)
    frac = large[:, 0].double().mean()  # a large step lands beyond the small-step range w.p. 1 - 2 s2
    p = 0.25 * (1 - 2 * m.s2)
    assert abs(frac - p) < 4 * math.sqrt(p * (1 - p) / len(y))
    g = KelemenMutation(p_large=0.0, kind="gaussian", sigma=0.02)
    yg = g.sample(torch.full((20000, 1), 0.5), torch.Generator().manual_seed(seed(3)))
    assert abs(float((yg - 0.5).std()) - 0.02) < 4 * 0.02 / math.sqrt(2 * 20000)


def test_settings_are_validated_with_named_errors():
    for kwargs, name in ((dict(p_large=1.5), "p_large"), (dict(kind="uniform"), "mutation"),
                         (dict(s1=0.1, s2=0.01), "s1"), (dict(sigma=0.0), "sigma")):
        with pytest.raises(ValueError, match=name):
            KelemenMutation(**kwargs)
    w = r"render\.options\.pssmlt\."
    for d, name in (({"p_large": -0.1}, w + "p_large"), ({"chains": 0}, w + "chains"),
                    ({"chain": 8}, w + r"chain: unknown setting \(did you mean 'chains'\?\)"),
                    ({"mutation": "x"}, w + "mutation"), ({"bootstrap": 1.5}, "bootstrap"),
                    ({"step_size": 0.1}, w + "step_size: a setting of mala_pss and hmc_pss, not of pssmlt")):
        with pytest.raises(ValueError, match=name):
            cornell(8, mcmc=d)
    scene = cornell(8, mcmc={"p_large": 0.5})
    assert resolve_options(get_integrator("pssmlt"), None, scene).p_large == 0.5
    assert resolve_options(get_integrator("pssmlt"), {"chains": 8}, scene) == MCMCOptions(p_large=0.5, chains=8)
    assert resolve_options(get_integrator("mala_pss"), None, scene) == MCMCOptions()   # its own entry
    with pytest.raises(ValueError, match="step_size"):
        resolve_options(get_integrator("mala_pss"), {"step_size": 2.0}, scene)
    with pytest.raises(ValueError, match="integrator"):
        get_integrator("pss")


def test_log_prob_is_log_luminance_and_minus_inf_without_light():
    scene = cornell(8)
    target = PSSTarget(scene)
    u = torch.rand(512, target.dim, generator=torch.Generator().manual_seed(seed(4)))
    lp = target.log_prob(u)
    c = luminance(target.last_value)
    assert torch.equal(lp == -math.inf, c == 0) and (c == 0).any() and (c > 0).any()
    assert torch.allclose(lp[c > 0], c[c > 0].log())
    ur = u.clone().requires_grad_(True)
    (g,) = torch.autograd.grad(target.log_prob(ur)[c > 0].sum(), ur)  # zero-c rows masked out
    assert torch.isfinite(g).all()


def test_score_matches_finite_differences():
    """Autograd through path_trace against central differences (float64, h = 1e-6).

    A difference that straddles a discontinuity (an edge, a roulette or lobe
    choice) is wrong by construction; with h = 1e-6 that is rare, so at least
    97 % of the (path, coordinate) pairs must agree to 1e-4 relative.
    """
    scene = cornell(8, max_depth=4, dtype=torch.float64)
    target = PSSTarget(scene)
    g = torch.Generator().manual_seed(seed(5))
    u = torch.rand(256, target.dim, generator=g, dtype=torch.float64) * 0.98 + 0.01
    lp = target.log_prob(u)
    u = u[torch.isfinite(lp)][:64]
    ur = u.clone().requires_grad_(True)
    (score,) = torch.autograd.grad(target.log_prob(ur).sum(), ur)
    h = 1e-6
    eye = torch.eye(target.dim, dtype=torch.float64)
    up = (u[:, None, :] + h * eye).reshape(-1, target.dim)
    dn = (u[:, None, :] - h * eye).reshape(-1, target.dim)
    fd = ((target.log_prob(up) - target.log_prob(dn)) / (2 * h)).reshape(u.shape)
    ok = (fd - score).abs() <= 1e-4 * (score.abs() + 1.0)
    assert ok.double().mean() > 0.97
    assert (score != 0).double().mean() > 0.3  # the gradient is informative, not all zero


# -- PSSMLT -----------------------------------------------------------------------------

def _check_mean(res, k=4.0, max_rel_se=None, k_cells=4.5):
    m, se = res.image_mean()
    assert torch.isfinite(res.image).all()
    if max_rel_se is not None:
        assert (se / m).max() < max_rel_se  # the run resolves what it claims to
    assert ((m - REF_MEAN).abs() < k * se).all(), (m, REF_MEAN, se)
    # Where on the film the light goes: each of the 4 x 4 cells' means (48 comparisons,
    # so 4.5 se: a false alarm below 1 in 2000 runs when the errors are right).
    mc, sec = res.image_mean(cells=True)
    z = (mc - REF_CELLS) / sec
    assert z.abs().max() < k_cells, z


def test_b_against_the_long_reference():
    """b is the mean luminance of a path value: the reference image's mean luminance."""
    target = PSSTarget(cornell(16))
    boot = bootstrap(target, 1 << 17, 64, torch.Generator().manual_seed(seed(6)))
    ref_b = float(luminance(REF_MEAN[None])[0])
    assert boot.b_se / boot.b < 0.02
    assert abs(boot.b - ref_b) < 4 * boot.b_se
    c = target.trace(boot.u)[3]
    assert (c > 0).all()  # chains never start on a zero-contribution path


def test_pssmlt_image_mean_matches_path_tracing_fast():
    opts = MCMCOptions(chains=2048, bootstrap=1 << 17, film_balance=False)
    res = render(cornell(16), "pssmlt", spp=256, seed=seed(7), options=opts)
    # Cells at 6 se: in 32 iterations chains on the light (c ~ 100 b) rarely leave it, so the
    # cells' errors still carry the bootstrap's, shared with b (seen: max |z| up to 4.6).
    _check_mean(res, max_rel_se=0.02, k_cells=6.0)
    assert 0.2 < float(res.stats.acceptance.mean()) < 0.95
    assert res.stats.stuck_fraction < 0.05
    assert abs(res.stats.startup_z) < 5  # bootstrap starts: no visible start-up drift


def test_large_step_mis_weights_partition_unity_on_fixed_numbers():
    """At any u the chain's splat weight times its visit density b * c / b, plus the large
    step's times its density b * p_large * 1, is 1 (balance heuristic): exact numbers."""
    a = torch.tensor([0.0, 0.25, 1.0, 0.5], dtype=torch.float64)
    c_x = torch.tensor([1.0, 2.0, 0.5, 8.0])
    c_y = torch.tensor([3.0, 0.0, 0.5, 2.0])
    large = torch.tensor([True, True, False, False])
    b, p = 2.0, 0.25                                    # p b = 0.5
    w_x, w_y = large_step_mis_weights(a, c_x, c_y, large, b, p)
    assert torch.equal(w_x, torch.tensor([1 / 1.5, 0.75 / 2.5, 0.0, 0.5 / 8.5], dtype=torch.float64))
    assert torch.equal(w_y, torch.tensor([1 / 3.5, 1.25 / 0.5, 1.0, 0.5 / 2.5], dtype=torch.float64))
    # Per unit of acceptance: chain weight 1 / (c + p b) at density c, large 1 / (c + p b) at p b.
    c = torch.tensor([0.0, 1e-3, 0.5, 3.0, 1e3], dtype=torch.float64)
    one = torch.ones_like(c)
    s_chain = large_step_mis_weights(one, c, c, torch.zeros_like(c, dtype=torch.bool), b, p)[1]
    s_large = large_step_mis_weights(0 * one, c, c, torch.ones_like(c, dtype=torch.bool), b, p)[1]
    assert torch.allclose(c * s_chain + p * b * s_large, one, rtol=1e-15, atol=0)
    # p_large = 0: plain expected values.
    ev = expected_value_weights(a, c_x, c_y)
    mis = large_step_mis_weights(a, c_x, c_y, large, b, 0.0)
    assert all(torch.equal(e, m) for e, m in zip(ev, mis))


@pytest.mark.parametrize("name,p_large", [("pssmlt", 0.5), ("mala_pss", 0.3)])
def test_large_step_mis_image_mean_matches_the_reference(name, p_large):
    """The MIS-combined image is unbiased: its mean and its 4 x 4 cells against the reference
    (4 se overall, 6 se on the cells as in the test above); with gradient steps in the cycle
    the large steps' share is p_large / (gradient_steps + 1)."""
    opts = MCMCOptions(chains=2048, bootstrap=1 << 17, p_large=p_large, large_step_mis=True,
                       gradient_steps=2, film_balance=False)
    res = render(cornell(16), name, spp=256 if name == "pssmlt" else 48, seed=seed(18), options=opts)
    m, _ = res.image_mean()
    # The per-chain sums behind image_mean are the splats of the image itself.
    assert torch.allclose(res.image.double().mean((0, 1)), m, rtol=1e-5)
    if name != "pssmlt":
        assert res.stats.iterations % 3 == 0    # whole cycles: the large steps' share is exact
    _check_mean(res, max_rel_se=0.03, k_cells=6.0)


def test_film_balance_keeps_b_and_the_image_unbiased():
    """The film-balanced target (the default): b is the mean of c = lum * weight over the
    bootstrap's second half, against a fresh estimate with the same weight; the image mean and
    its 4 x 4 cells against the reference. The image mean's error is larger than with the
    luminance target (the chains spend little time on the light, 54 % of the image's
    luminance), hence more iterations than the luminance tests above."""
    target = PSSTarget(cornell(16))
    g = torch.Generator().manual_seed(seed(30))
    boot = bootstrap(target, 1 << 17, 64, g, balance=True)
    w = target.film_weight
    assert w is not None and w.shape == (256,) and bool((w > 0).all() and torch.isfinite(w).all())
    assert boot.paths == (1 << 17) // 2                 # b from the half that did not set w
    u = torch.rand(1 << 17, target.dim, generator=g)
    c = target.evaluate(u)[3].double()
    fresh, fresh_se = float(c.mean()), float(c.std() / math.sqrt(c.numel()))
    assert abs(boot.b - fresh) < 4 * math.hypot(boot.b_se, fresh_se), (boot.b, fresh)
    # The light's pixels (luminance ~ 90 b) weigh least, dark ones at most 2.
    assert float(w.max()) <= 2.0 + 1e-6 and float(w.min()) < 0.1
    opts = MCMCOptions(chains=2048, bootstrap=1 << 17)
    res = render(cornell(16), "pssmlt", spp=1024, seed=seed(31), options=opts)
    _check_mean(res, max_rel_se=0.05, k_cells=6.0)
    assert res.stats.stuck_fraction < 0.05


@pytest.mark.parametrize("name", ["mala_pss", "hmc_pss"])
def test_gradient_pss_image_mean_and_chains_on_the_torus(name):
    opts = MCMCOptions(chains=1024, bootstrap=1 << 15, gradient_steps=2, film_balance=False)
    res = render(cornell(16, max_depth=4), name, spp=64, seed=seed(8), options=opts)
    m, se = res.image_mean()
    ref = render(cornell(16, max_depth=4), "path_mis", spp=512, seed=seed(9)).image.double().mean((0, 1))
    # The path-traced mean's own error (512 stratified passes) is a fraction of se; 5 se.
    assert (se / m).max() < 0.04 and ((m - ref).abs() < 5 * se).all(), (m, ref, se)
    assert float(res.stats.acceptance.mean()) > 0.2
    # Steps far too large still keep every chain inside [0, 1)^D (wrapped).
    target = PSSTarget(cornell(8, max_depth=3))
    seen = []
    boot = bootstrap(target, 2048, 64, torch.Generator().manual_seed(seed(10)))
    big = MCMCOptions(step_size=0.05, gradient_steps=3)
    sched = get_integrator(name).markov(big)
    run_chains(target, sched, boot.u, torch.Generator().manual_seed(seed(11)), iterations=8,
               callback=lambda a, it, u: seen.append(bool(((u >= 0) & (u < 1)).all())))
    assert all(seen) and len(seen) == 8


def test_only_gradient_integrators_pay_for_autograd():
    assert not get_integrator("pssmlt").markov(MCMCOptions()).gradient
    assert get_integrator("mala_pss").markov(MCMCOptions()).gradient
    assert get_integrator("hmc_pss").markov(MCMCOptions()).gradient


# -- stiff and extreme ---------------------------------------------------------------------

def test_no_light_path_gives_a_black_image_and_a_message():
    for name in ("pssmlt", "mala_pss"):
        with pytest.warns(UserWarning, match="b = 0"):
            res = render(dark_scene(), name, spp=4, options=MCMCOptions(chains=16, bootstrap=4096))
        assert res.bootstrap.b == 0 and "b = 0" in res.message
        assert torch.equal(res.image, torch.zeros_like(res.image))


def test_a_chain_on_a_zero_contribution_path_is_refused_by_name():
    target = PSSTarget(cornell(8))
    u = torch.rand(256, target.dim, generator=torch.Generator().manual_seed(seed(12)))
    zero = u[target.log_prob(u) == -math.inf][:3]
    with pytest.raises(ValueError, match="not finite for chains"):
        MetropolisHastings(KelemenMutation()).init(zero, target)


def test_all_chains_stuck_is_reported_and_the_image_stays_finite():
    class Nowhere:               # every proposal is NaN: rejected, counted, never taken
        def sample(self, x, generator):
            return torch.full_like(x, math.nan)

    stuck = Integrator("stuck", None, None, True,
                       lambda opts: Schedule(((MetropolisHastings(Nowhere()), 1),), gradient=False))
    from diffusion_course.render.pssmlt import render_markov
    opts = MCMCOptions(chains=64, bootstrap=2048, stuck_iterations=8)
    with pytest.warns(UserWarning, match="stayed put"):
        res = render_markov(cornell(8), stuck, spp=16, options=opts)
    assert res.stats.stuck_fraction == 1.0 and res.stats.stuck_at_end == 1.0
    assert float(res.stats.acceptance.max()) == 0.0
    assert torch.isfinite(res.image).all() and res.image.sum() > 0


@pytest.mark.parametrize("depth", [1, 16])
def test_depth_one_and_sixteen(depth):
    scene = cornell(8, max_depth=depth)
    assert PSSTarget(scene).dim == path_dimension(depth, True)
    opts = MCMCOptions(chains=1024, bootstrap=1 << 14)
    res = render(scene, "pssmlt", spp=128, seed=seed(13), options=opts)
    ref = render(cornell(8, max_depth=depth), "path_mis", spp=1024, seed=seed(14)).image.double().mean((0, 1))
    m, se = res.image_mean()
    assert torch.isfinite(res.image).all() and ((m - ref).abs() < 5 * se + 1e-9).all(), (m, ref, se)


@pytest.mark.parametrize("scale", [1e-6, 1e6])
def test_extreme_radiance_scales_the_image_and_nothing_else(scale):
    """c -> s c leaves every Metropolis ratio unchanged: the same chains, the image times s."""
    opts = MCMCOptions(chains=256, bootstrap=4096)
    base = render(cornell(8), "pssmlt", spp=16, seed=seed(15), options=opts)
    res = render(cornell(8, radiance_scale=scale), "pssmlt", spp=16, seed=seed(15), options=opts)
    assert torch.isfinite(res.image).all()
    assert abs(res.bootstrap.b / (scale * base.bootstrap.b) - 1) < 1e-4
    rel = (res.image.double().mean() / (scale * base.image.double().mean()) - 1).abs()
    assert rel < 1e-3
    assert res.stats.acceptance.mean() == pytest.approx(float(base.stats.acceptance.mean()), abs=0.02)


def test_cli_renders_pssmlt_with_settings(tmp_path):
    from diffusion_course.render.cli import main
    scene = "configs/scenes/cornell_box.yaml"
    assert main(["--scene", scene, "--integrator", "pssmlt", "--spp", "1", "--resolution", "8", "8",
                 "--mcmc", "chains=64", "--mcmc", "bootstrap=512", "--mcmc", "s1=1e-3",
                 "--out", str(tmp_path)]) == 0
    img = read_pfm(tmp_path / "cornell_box_pssmlt.pfm")
    assert img.shape == (8, 8, 3) and torch.isfinite(img).all()
    with pytest.raises(SystemExit):
        main(["--scene", scene, "--integrator", "pssmlt", "--spp", "1", "--mcmc", "p_large=2"])
    with pytest.raises(SystemExit):
        main(["--scene", scene, "--integrator", "pssmlt", "--spp", "1", "--mcmc", "p_larg=0.2"])


# -- slow: the 0.5 % claim ---------------------------------------------------------------------

@pytest.mark.slow
def test_pssmlt_image_mean_within_half_a_percent():
    """128 x 128, b from 400 stratified passes (6.6M paths), 32768 chains x 64 iterations.

    Measured: the image mean's relative error is about 0.15 % (red; b 0.08 %, the chains
    0.13 %), so 3 se (one false alarm in ~120 runs over three channels) is under 0.5 %.
    About 3 minutes on one core. Expected values alone: their luminance sums to b exactly, so
    the image mean carries b's error and the chains' colour split only; the large-step MIS
    splats add the large steps' own path-tracing spread to the mean (measured 0.20 %), while
    lowering the per-pixel error (benchmarks/render_mcmc.md).
    """
    opts = MCMCOptions(chains=32768, bootstrap=400 * 128 * 128, large_step_mis=False,
                       film_balance=False)
    res = render(cornell(128), "pssmlt", spp=128, seed=seed(16), options=opts)
    _check_mean(res, k=3.0, max_rel_se=0.005 / 3)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["mala_pss", "hmc_pss"])
def test_gradient_pss_image_mean_within_one_percent(name):
    """MALA / HMC in PSS: 16384 chains x 32 iterations, 3 se under 1 % (measured with 8192
    chains x 48: 0.4 %; the chains' part falls with their number). 1.5-3 minutes each."""
    opts = MCMCOptions(chains=16384, bootstrap=64 * 128 * 128, gradient_steps=2,
                       large_step_mis=False, film_balance=False)   # the expected values' error alone
    res = render(cornell(128), name, spp=32, seed=seed(17), options=opts)
    _check_mean(res, k=3.0, max_rel_se=0.01 / 3)
