"""Path-space MLT with point lights, the sun, two-sided lights and perturbed shading normals.

The transition density of the bidirectional mutation two ways (the densities it multiplies
while it traces, against path_space's vertex densities of the path it made), including the
moves that regenerate a point light or the sun; the mutations' invariance of the target
(started at pi, paired changes of the chains' statistics); no perturbation moves a point
light; b and the image against path tracing; the pool (sun, rippled water) renders.
"""

import math
import os

import pytest
import torch
from test_render_bdpt import _luminance, _scene
from test_render_helpers import bdpt_block_shares, light_variant_scene, mlt_block_shares, path_totals

from diffusion_course.render import render
from diffusion_course.render.mlt import MLTOptions, _contribution, mlt_bootstrap, mlt_step
from diffusion_course.render.mlt_mutations import bidirectional_log_t, bidirectional_mutation, path_pdfs
from diffusion_course.render.path_space import light_ends

SEED_OFFSET = int(os.environ.get("DC_SEED_OFFSET", "0"))
LIGHTS = ["point", "sun", "two_sided"]


def _gen(seed):
    return torch.Generator().manual_seed(seed + SEED_OFFSET)


def _variant(kind, res=8):
    scene = light_variant_scene(kind, res=res, max_depth=5)
    scene.rr_depth = 100
    return scene


@pytest.fixture(scope="module")
def starts():
    """Chains resampled from 2^15 BDPT paths of each variant (close to pi)."""
    out = {}
    for kind in LIGHTS:
        scene = _variant(kind)
        out[kind] = (scene, mlt_bootstrap(scene, MLTOptions(chains=3000, bootstrap=1 << 15), _gen(5)))
    return out


@pytest.mark.parametrize("kind", LIGHTS)
def test_bidirectional_density_two_ways(kind, starts):
    """For every proposal that carries light: the log density of the vertices the mutation
    generated, as it multiplied it while tracing (light vertex by its selection probability,
    the sun's direction in its cone, the vertex after a light by emission -- half the cosine
    on each face of a two-sided light), equals path_space's vertex densities of the new path
    for the split it took; that term is one of those bidirectional_log_t sums; and moves that
    regenerate the light end are among them."""
    scene, (state, _, _) = starts[kind]
    yp, yq, yk, ok, (l, d, n, tc), log_gen = bidirectional_mutation(
        scene, state.points, state.prims, state.length, _gen(2), 2, scene.max_depth)
    f = _contribution(scene, yp, yq, yk)
    use = ok & (_luminance(f.double()) > 0)
    pc, pl = path_pdfs(scene, yp, yq, yk)
    rows = use.nonzero().squeeze(1)
    term = torch.zeros(len(rows), dtype=torch.float64)
    for i, r in enumerate(rows.tolist()):
        li, ni, ti = int(l[r]), int(n[r]), int(tc[r])
        parts = [pc[r, li + j] for j in range(1, ti + 1)] + [pl[r, li + j] for j in range(ti + 1, ni + 1)]
        term[i] = sum(torch.log(x) for x in parts) if parts else 0.0
    # Offset ray origins: about 1e-3 relative between the sampled and the evaluated density.
    err = (term - log_gen[rows]).abs()
    assert err.median() < 2e-3 and (err < 0.05).float().mean() > 0.99, err.max()
    new_light = (l + d == state.length) & (n > tc)       # the light end deleted, drawn anew
    assert int(new_light[rows].sum()) >= 50
    if kind != "two_sided":
        assert bool((yq[rows, yk[rows] - 1] < 0).all())     # every such path ends on the delta light
    log_t = bidirectional_log_t(pc, pl, state.length, l, d, n, 2, scene.max_depth)[rows]
    k = state.length[rows].double()
    dmax = torch.clamp(k - l[rows], max=2).double()
    log_choice = -torch.log(k + 1) - torch.log(dmax + 1) - torch.log(n[rows].double() + 1)
    assert (log_t >= log_choice + term - math.log(3) - 1e-6).all()


@pytest.mark.parametrize("kind", LIGHTS)
def test_emission_from_a_light_vertex_has_its_density(kind):
    """The vertex after a light vertex, as the bidirectional mutation draws it, against the
    density its T uses (path_space.emission_pdf): with only the floor (area 4) in the scene,
    E[1(q on the floor) / p(q)] = 4, within 4 standard errors, for a point light, the sun
    (parallel rays through the scene's bounding disk) and a two-sided light (either face)."""
    from diffusion_course.render.mlt_mutations import _emit_from
    scene = light_variant_scene(kind, bare=True)
    n = 200_000
    lights = scene.lights
    if kind == "point":
        y, prim = lights.point_position[0].expand(n, 3), torch.full((n,), -1 - lights.n_area)
    elif kind == "sun":
        y, prim = (-lights.sun_direction[0]).expand(n, 3), torch.full((n,), -1 - lights.n_area - lights.n_point)
    else:
        p0 = int(lights.area_prims[0])
        pts, _ = scene.geometry.sample_point(torch.full((1,), p0), torch.full((1, 2), 0.37))
        y, prim = pts.expand(n, 3), torch.full((n,), p0)
    u = torch.rand(n, 5, generator=_gen(31))
    q, qprim, ok, pa = _emit_from(scene, y, prim, u)
    floor = ok & (scene.prim_material[qprim] >= 0) & (q[:, 1] < -0.99)
    x = torch.where(floor, 1.0 / pa.clamp_min(1e-300), 0.0)
    assert abs(x.mean().item() - 4.0) < 4 * x.std().item() / math.sqrt(n), x.mean()


def _stat(s):
    """x_1, the length, log p(x_1) and the vertex next to the light end (where the light's
    emission puts it) per chain."""
    near = s.points.gather(1, (s.length - 2).clamp(min=0)[:, None, None].expand(-1, 1, 3)).squeeze(1)
    return torch.cat([s.points[:, 0].double(), s.length[:, None].double(), torch.log(s.pc[:, 1:2]),
                      near.double()], 1)


@pytest.mark.parametrize("kind", LIGHTS)
@pytest.mark.parametrize("mutation", ["p_bidirectional", "p_lens"])
def test_each_mutation_leaves_the_target_invariant(kind, mutation, starts):
    """Started (approximately) at pi, 4 steps of one mutation keep the means of x_1, the path
    length and log p(x_1) within 4 standard errors of the paired change (a wrong T moves them:
    tests/test_render_mlt.py::test_a_wrong_transition_density_is_detected), and move chains.
    The lens perturbation keeps every later vertex, a point light's position included."""
    scene, (state, _, _) = starts[kind]
    cfg = MLTOptions(chains=state.length.shape[0], p_bidirectional=float(mutation == "p_bidirectional"),
                     p_lens=float(mutation == "p_lens"))
    g = _gen(6)
    s, moved = state, torch.zeros(state.length.shape[0], dtype=torch.bool)
    for _ in range(4):
        prev = s
        s, prop, info = mlt_step(scene, s, cfg, g)
        moved |= info["accepted"]
        if mutation == "p_lens":
            assert torch.equal(prop.points[:, 1:], prev.points[:, 1:])
    shift = _stat(s).mean(0) - _stat(state).mean(0)
    se = (_stat(s) - _stat(state)).std(0) / math.sqrt(state.length.shape[0])
    assert ((shift.abs() < 4 * se) | (se == 0)).all(), (shift, se)
    assert moved.float().mean() > 0.1


@pytest.mark.parametrize("kind", LIGHTS)
def test_normalization_b_against_path_tracing(kind, starts):
    """b (MLT's image mean) from the bootstrap against path_mis's image luminance, 3 joint SE."""
    scene, (_, b, b_se) = starts[kind]
    lum = _luminance(path_totals(scene, "path_mis", 60_000, seed=8 + SEED_OFFSET)[0])
    se = math.sqrt(b_se ** 2 + lum.var().item() / len(lum))
    assert se < 0.02 * b and abs(b - lum.mean().item()) < 3 * se, (b, lum.mean().item(), se)


def test_point_light_after_a_specular_vertex_is_outside_the_chains_space():
    """With a glass box under the point light, no chain holds a path whose point light follows
    a specular vertex (f~ is zero there, and b leaves those paths out: light tracing alone
    renders them); the others still agree with path tracing, which misses them too."""
    scene = light_variant_scene("point", res=8, max_depth=4, glass=True)
    state, b, b_se = mlt_bootstrap(scene, MLTOptions(chains=2000, bootstrap=1 << 14), _gen(11))
    g = _gen(12)
    for _ in range(3):
        state, _, _ = mlt_step(scene, state, MLTOptions(chains=2000), g)
    k = state.length
    before = state.prims.gather(1, (k - 2).clamp(min=0)[:, None]).squeeze(1)
    spec = scene.materials.delta[scene.prim_material[before.clamp(min=0)]] & (k >= 2)
    assert not bool(spec.any())
    lum = _luminance(path_totals(scene, "path_mis", 60_000, seed=13 + SEED_OFFSET)[0])
    se = math.sqrt(b_se ** 2 + lum.var().item() / len(lum))
    assert abs(b - lum.mean().item()) < 3 * se, (b, lum.mean().item(), se)


@pytest.mark.slow
@pytest.mark.parametrize("kind", LIGHTS)
def test_image_matches_path_tracing(kind):
    """The image's luminance: its mean b within 1 % of path_mis's (3 joint SE, < 0.6 %), and the
    share in each 2 x 2 block of the film against BDPT's within 3 joint standard errors (MLT's
    from the spread over its independent chains) plus 0.003."""
    scene = _variant(kind)
    cfg = MLTOptions(chains=4096, bootstrap=1 << 17)
    state, b, b_se = mlt_bootstrap(scene, cfg, _gen(13))
    lum = _luminance(path_totals(scene, "path_mis", 400_000, seed=14 + SEED_OFFSET)[0])
    se = math.sqrt(b_se ** 2 + lum.var().item() / len(lum))
    assert se < 0.006 * b and abs(b / lum.mean().item() - 1) < max(0.01, 3 * se / b)
    share, _ = mlt_block_shares(scene, state, cfg, _gen(15))
    mean, se = share.mean(0), share.std(0) / math.sqrt(cfg.chains)
    ref = bdpt_block_shares(scene, 3000, 16 + SEED_OFFSET)
    assert ((mean - ref).abs() < 3 * se + 0.003).all(), (mean, ref, se)


@pytest.fixture(scope="module")
def pool_start():
    """The pool at 8 x 8 under a sun of 5 degrees (its 0.53 degrees leave the multi-chain
    perturbation, which re-traces the exit through the ripples, almost no accepted move)."""
    import yaml

    from diffusion_course.render.loader import scene_from_dict
    with open("configs/scenes/pool.yaml") as fh:
        d = yaml.safe_load(fh)
    d["camera"]["resolution"] = [8, 8]
    d["render"]["max_depth"] = 5
    d["lights"][0]["angular_diameter"] = 5.0
    scene = scene_from_dict(d, name="pool", base_dir="configs/scenes")
    return scene, mlt_bootstrap(scene, MLTOptions(chains=3000, bootstrap=1 << 14), _gen(21))[0]


def _pool_invariance(scene, state, mutation, seed, burn_in=0):
    """Paired change of the statistics over 4 steps of one mutation, its SE, and the chains moved."""
    kinds = dict(p_bidirectional=0.0, p_lens=0.0, p_caustic=0.0, p_multichain=0.0)
    kinds[mutation] = 1.0
    common = dict(chains=state.length.shape[0], lens_sigma=0.05, theta_min=1e-4, theta_max=0.02)
    g = _gen(seed)
    mix = MLTOptions(**common, **{**kinds, "p_bidirectional": 0.5, mutation: 0.5})
    for _ in range(burn_in):
        state, _, _ = mlt_step(scene, state, mix, g)
    cfg = MLTOptions(**common, **kinds)
    s, moved = state, torch.zeros(state.length.shape[0], dtype=torch.bool)
    for _ in range(4):
        s, _, info = mlt_step(scene, s, cfg, g)
        moved |= info["accepted"]
    shift = _stat(s).mean(0) - _stat(state).mean(0)
    se = (_stat(s) - _stat(state)).std(0) / math.sqrt(state.length.shape[0])
    return shift, se, int(moved.sum())


def test_pool_bidirectional_mutation_leaves_the_target_invariant(pool_start):
    """The pool (a wider sun): the sun as the light end and the rippled water's shading normals
    (BSDFs about them, as the path tracer). Started at pi, 4 bidirectional steps keep the
    chains' statistics within 4 standard errors and move chains."""
    scene, state = pool_start
    assert bool((light_ends(scene, state.prims.gather(1, (state.length - 1)[:, None]).squeeze(1))[1]).all())
    shift, se, moved = _pool_invariance(scene, state, "p_bidirectional", 22)
    assert ((shift.abs() < 4 * se) | (se == 0)).all(), (shift, se)
    assert moved >= 100


@pytest.mark.slow
def test_pool_multichain_perturbation_leaves_the_target_invariant(pool_start):
    """The multi-chain perturbation re-traces the floor's paths through the rippled water to the
    sun. The bootstrap's resampled start is not yet at pi for these caustic paths (few BDPT
    candidates carry them: 4 steps from it drift x_1 by up to 6 standard errors, measured), so
    150 steps of the bidirectional and multi-chain mutations come first (after them the drift
    is within 2 standard errors); then 4 steps of the multi-chain perturbation alone keep the
    statistics within 4 standard errors and move chains."""
    scene, state = pool_start
    shift, se, moved = _pool_invariance(scene, state, "p_multichain", 23, burn_in=150)
    assert ((shift.abs() < 4 * se) | (se == 0)).all(), (shift, se)
    assert moved >= 100


def test_mlt_renders_the_pool():
    """No refusal: the pool (sun, rippled water) renders with mlt, b > 0, a finite image."""
    scene = _scene("pool", res=8)
    res = render(scene, "mlt", spp=2, options={"chains": 64, "bootstrap": 2048})
    assert res.stats["b"] > 0 and torch.isfinite(res.image).all() and float(res.image.sum()) > 0
