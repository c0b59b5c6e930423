"""Path-space MLT: transition densities consistent with the sampling, the kernel leaves the
target invariant, b and the image against independent estimates, bad input and b = 0."""

import math
import os

import pytest
import torch
from test_render_bdpt import _luminance, _scene
from test_render_helpers import bdpt_block_shares, form_factor_scene, mlt_block_shares, path_totals

from diffusion_course.render import render
from diffusion_course.render.mlt import MLTOptions, _contribution, mlt_bootstrap, mlt_step
from diffusion_course.render.mlt_mutations import (
    bidirectional_log_t,
    bidirectional_mutation,
    lens_perturbation,
    path_pdfs,
)
from diffusion_course.render.pathtracer import path_dimension, path_trace

SEED_OFFSET = int(os.environ.get("DC_SEED_OFFSET", "0"))


def _gen(seed):
    return torch.Generator().manual_seed(seed + SEED_OFFSET)


def _states(scene, chains, seed, bootstrap=4096):
    return mlt_bootstrap(scene, MLTOptions(chains=chains, bootstrap=bootstrap), _gen(seed))


def test_bidirectional_density_contains_the_sampled_split():
    """T(x -> y) two ways: the densities the mutation multiplies while it traces (ray hits,
    sampled pdfs) equal path_space's vertex densities of y for the split it took, and that
    term is one of those bidirectional_log_t sums (so T >= it)."""
    scene = _scene("cornell_box", rr_depth=100)
    state, _, _ = _states(scene, 2000, 1)
    yp, yq, yk, ok, (l, d, n, tc), log_gen = bidirectional_mutation(
        scene, state.points, state.prims, state.length, _gen(2), 2, scene.max_depth)
    f = _contribution(scene, yp, yq, yk)
    use = ok & (_luminance(f.double()) > 0)
    assert use.float().mean() > 0.05
    pc, pl = path_pdfs(scene, yp, yq, yk)
    rows = use.nonzero().squeeze(1)
    term = torch.zeros(len(rows), dtype=torch.float64)
    for i, r in enumerate(rows.tolist()):           # the split t', written out per path
        li, ni, ti = int(l[r]), int(n[r]), int(tc[r])
        cam = [pc[r, li + j] for j in range(1, ti + 1)]
        lig = [pl[r, li + j] for j in range(ti + 1, ni + 1)]
        term[i] = sum(torch.log(x) for x in cam + lig) if cam + lig else 0.0
    # Rays leave from points offset off their surfaces (geometry.offset_origin), so the
    # sampled density and the one evaluated at the vertices differ by about 1e-3 relative,
    # more for vertices a few offsets apart (in corners).
    err = (term - log_gen[rows]).abs()
    assert err.median() < 2e-3 and (err < 0.05).float().mean() > 0.99
    log_t = bidirectional_log_t(pc, pl, state.length, l, d, n, 2, scene.max_depth)[rows]
    k = state.length[rows].double()
    dmax = torch.clamp(k - l[rows], max=2).double()
    log_choice = -torch.log(k + 1) - torch.log(dmax + 1) - torch.log(n[rows].double() + 1)
    # T = P_d P_n sum_t' P(t') p_t'(y): at least the sampled term (P_n <= 1).
    assert (log_t >= log_choice + term - math.log(3) - 1e-6).all()


@pytest.fixture(scope="module")
def start():
    """4000 chains resampled from 2^16 BDPT paths of the 8 x 8 Cornell box (close to pi)."""
    scene = _scene("cornell_box", res=8)
    cfg = MLTOptions(chains=4000, bootstrap=1 << 16)
    return scene, mlt_bootstrap(scene, cfg, _gen(5))[0]


def _stationarity(scene, state, kind_probs, steps, seed):
    """Change of the chains' means of a few statistics over ``steps`` steps from ``state``
    and its standard error (paired differences over independent chains): an invariant
    kernel keeps them."""
    cfg = MLTOptions(chains=state.length.shape[0], **kind_probs)
    g = _gen(seed)

    def stat(s):       # x_1, the length, and log p(x_1), which the lens perturbation's T holds
        return torch.cat([s.points[:, 0].double(), s.length[:, None].double(),
                          torch.log(s.pc[:, 1:2])], 1)
    before = stat(state)
    for _ in range(steps):
        state, _, _ = mlt_step(scene, state, cfg, g)
    after = stat(state)
    se = (after - before).std(0) / math.sqrt(len(before))
    return (after.mean(0) - before.mean(0)), se


@pytest.mark.parametrize("kinds", [{"p_bidirectional": 1.0, "p_lens": 0.0},
                                   {"p_bidirectional": 0.0, "p_lens": 1.0}])
def test_each_mutation_leaves_the_target_invariant(kinds, start):
    """Detailed balance, checked through its consequence: started (approximately) at pi, a
    few steps of one mutation keep the mean of x_1 and of the path length, within 4
    standard errors of the paired change; a wrong T (a missing 1 / (n + 1), a dropped
    Jacobian) moves them (see test_a_wrong_transition_density_is_detected)."""
    scene, state = start
    shift, se = _stationarity(scene, state, kinds, 4, seed=6)
    # (The lens perturbation keeps the length: a zero change with a zero error.)
    assert ((shift.abs() < 4 * se) | (se == 0)).all(), (shift, se)


@pytest.mark.slow
def test_a_wrong_transition_density_is_detected(monkeypatch, start):
    """The invariance test can fail. Lens: steps centred half a pixel off the current film
    point (the T ratio still assumes a symmetric step) drift x_1. Bidirectional: a T
    without the 1 / (n + 1) of the split choice biases the path length."""
    import diffusion_course.render.mlt as mlt
    scene, state = start
    lens = mlt.lens_perturbation

    def drifting(scene, points, prims, length, gen, sigma):
        project = scene.camera.project

        def shifted(p):
            film, *rest = project(p)
            return (film + torch.tensor([0.06, 0.0]), *rest)
        monkeypatch.setattr(scene.camera, "project", shifted)
        try:
            return lens(scene, points, prims, length, gen, sigma)
        finally:
            monkeypatch.setattr(scene.camera, "project", project)
    monkeypatch.setattr(mlt, "lens_perturbation", drifting)
    shift, se = _stationarity(scene, state, {"p_bidirectional": 0.0, "p_lens": 1.0}, 4, seed=6)
    assert (shift.abs() > 4 * se).any()
    monkeypatch.setattr(mlt, "lens_perturbation", lens)
    log_t = mlt.bidirectional_log_t
    monkeypatch.setattr(mlt, "bidirectional_log_t",
                        lambda pc, pl, k, l, d, n, *a: log_t(pc, pl, k, l, d, n, *a) + torch.log(n + 1.0))
    shift, se = _stationarity(scene, state, {"p_bidirectional": 1.0, "p_lens": 0.0}, 4, seed=6)
    assert (shift.abs() > 4 * se).any()


def test_normalization_b_against_path_tracing():
    """b = int lum(f) from the BDPT bootstrap, against path_mis's image luminance (3 SE)."""
    scene = _scene("cornell_box", res=8)
    _, b, b_se = _states(scene, 16, 7, bootstrap=1 << 14)
    u = torch.rand(100_000, path_dimension(scene.max_depth, True), generator=_gen(8))
    lum = _luminance(path_trace(scene, u)[1].double())
    se = math.sqrt(b_se ** 2 + (lum.std().item() / math.sqrt(len(lum))) ** 2)
    assert abs(b - lum.mean().item()) < 3 * se


def test_lens_perturbation_keeps_the_rest_of_the_path():
    scene = _scene("cornell_box", res=8)
    state, _, _ = _states(scene, 500, 9)
    yp, yq, ok = lens_perturbation(scene, state.points, state.prims, state.length, _gen(10), 1.0)
    assert ok.float().mean() > 0.5
    assert torch.equal(yp[:, 1:], state.points[:, 1:]) and torch.equal(yq[:, 1:], state.prims[:, 1:])


def test_config_is_validated():
    with pytest.raises(ValueError, match="chains"):
        MLTOptions(chains=0)
    with pytest.raises(ValueError, match="p_lens"):
        MLTOptions(p_lens=-1.0)
    with pytest.raises(ValueError, match="p_bidirectional, p_lens"):
        MLTOptions(p_bidirectional=0.0, p_lens=0.0, p_caustic=0.0, p_multichain=0.0)
    with pytest.raises(ValueError, match="theta_min"):
        MLTOptions(theta_min=0.2, theta_max=0.1)
    with pytest.raises(ValueError, match="no mutation"):        # only chain moves, no chains
        MLTOptions(p_bidirectional=0.0, p_lens=0.0).mutations(specular=False)
    with pytest.raises(ValueError, match="lens_sigmaa"):
        MLTOptions.from_dict({"lens_sigmaa": 1.0})
    assert [k for k, _ in MLTOptions(p_lens=0.0).mutations()] == ["bidirectional"]


def test_no_light_path_gives_a_black_image_and_a_message():
    """b = 0: the light faces away from everything (its back faces the floor)."""
    scene = form_factor_scene(res=4)
    scene.lights.prim_radiance.zero_()
    scene.lights.area_radiance.zero_()
    res = render(scene, "mlt", spp=1, options={"chains": 8, "bootstrap": 256})
    assert res.stats["b"] == 0 and "b = 0" in res.stats["message"]
    assert torch.equal(res.image, torch.zeros_like(res.image))


def test_render_mlt_reports_its_statistics():
    scene = _scene("cornell_box", res=8)
    res = render(scene, "mlt", spp=4, options={"chains": 64, "bootstrap": 1024})
    assert torch.isfinite(res.image).all() and res.image.mean() > 0
    assert set(res.stats["acceptance"]) == {"bidirectional", "lens"}
    assert 0 <= res.stats["never_moved"] <= 1 and res.stats["b_se"] > 0


@pytest.mark.slow
def test_image_matches_path_tracing_within_half_a_percent():
    """Cornell box: b (MLT's image mean) within 0.5 % of light tracing's (an independent
    estimator, 0.1 % standard error here; path_mis's is 2 % at this resolution, where the
    light is seen directly), and the share of the image's luminance in each 2 x 2 block of
    the film against BDPT's, within 3 joint standard errors (MLT's from the spread over
    its independent chains)."""
    scene = _scene("cornell_box", res=8)
    cfg = MLTOptions(chains=4096, bootstrap=1 << 17)
    state, b, b_se = mlt_bootstrap(scene, cfg, _gen(13))
    lum = _luminance(path_totals(scene, "light", 400_000, seed=14 + SEED_OFFSET)[0])
    se = math.sqrt(b_se ** 2 + lum.var().item() / len(lum))
    assert se < 0.002 * b and abs(b / lum.mean().item() - 1) < 0.005
    share, _ = mlt_block_shares(scene, state, cfg, _gen(15))
    mean, se = share.mean(0), share.std(0) / math.sqrt(cfg.chains)
    ref = bdpt_block_shares(scene, 3000, 16 + SEED_OFFSET)
    assert ((mean - ref).abs() < 3 * se + 0.003).all(), (mean, ref, se)


def test_cli_runs_mlt_with_settings(tmp_path, capsys):
    from diffusion_course.render.cli import main
    assert main(["--scene", "configs/scenes/cornell_box.yaml", "--integrator", "mlt", "--spp", "1",
                 "--resolution", "8", "8", "--out", str(tmp_path),
                 "--mlt", "chains=32", "bootstrap=512", "p_lens=0.25"]) == 0
    assert (tmp_path / "cornell_box_mlt.pfm").exists() and '"b":' in capsys.readouterr().out
    capsys.readouterr()
    with pytest.raises(SystemExit):
        main(["--scene", "configs/scenes/cornell_box.yaml", "--integrator", "mlt", "--spp", "1",
              "--out", str(tmp_path), "--option", "chainz=3"])
    assert "--option: options.chainz: unknown setting (did you mean 'chains'?)" in capsys.readouterr().err
    with pytest.raises(SystemExit):     # path_mis takes no settings
        main(["--scene", "configs/scenes/cornell_box.yaml", "--spp", "1", "--mlt", "chains=3"])
    assert "path_mis takes no settings" in capsys.readouterr().err
