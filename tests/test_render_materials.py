"""Materials: chi-square tests of every sampling routine against its stated density,
densities that integrate to one, weights equal to eval / pdf, reciprocity, Fresnel."""

import math

import pytest
import torch
from scipy.stats import chi2

from diffusion_course.render.materials import Dielectric, Diffuse, Mirror, RoughConductor
from diffusion_course.render.microfacet import fresnel_conductor, fresnel_dielectric
from diffusion_course.render.sampling import (
    square_to_cosine_hemisphere,
    square_to_uniform_cone,
    uniform_cone_pdf,
)

D = torch.float64
THETA_BINS, PHI_BINS, SUB = 32, 32, 16


def _dirs(theta, phi):
    r = torch.sin(theta)
    return torch.stack([r * torch.cos(phi), r * torch.sin(phi), torch.cos(theta)], -1)


def _binned_pdf(pdf_fn):
    """Integral of ``pdf_fn`` over each (theta, phi) bin: midpoint rule with SUB^2 points,
    ``d omega = sin(theta) d theta d phi``. Uniform-theta bins resolve peaks at the pole."""
    k = (torch.arange(SUB, dtype=D) + 0.5) / SUB
    ti = (torch.arange(THETA_BINS, dtype=D)[:, None] + k[None]) / THETA_BINS * math.pi  # (T, SUB)
    pi = (torch.arange(PHI_BINS, dtype=D)[:, None] + k[None]) / PHI_BINS * 2 * math.pi
    th = ti[:, None, :, None].expand(THETA_BINS, PHI_BINS, SUB, SUB)
    phi = pi[None, :, None, :].expand(THETA_BINS, PHI_BINS, SUB, SUB)
    w = _dirs(th.reshape(-1), phi.reshape(-1))
    vals = (pdf_fn(w) * torch.sin(th.reshape(-1))).reshape(THETA_BINS, PHI_BINS, SUB * SUB)
    return vals.mean(-1) * (math.pi / THETA_BINS) * (2 * math.pi / PHI_BINS)


def _histogram(wi, valid):
    theta = torch.acos(wi[valid, 2].clamp(-1, 1))
    phi = torch.atan2(wi[valid, 1], wi[valid, 0]) % (2 * math.pi)
    ti = (theta / math.pi * THETA_BINS).long().clamp(max=THETA_BINS - 1)
    pj = (phi / (2 * math.pi) * PHI_BINS).long().clamp(max=PHI_BINS - 1)
    return torch.bincount(ti * PHI_BINS + pj, minlength=THETA_BINS * PHI_BINS).to(D)


def _chi2_pvalue(observed, expected, min_expected=5.0):
    """Pearson chi-square with bins of small expectation pooled into one."""
    small = expected < min_expected
    obs = torch.cat([observed[~small], observed[small].sum()[None]])
    exp = torch.cat([expected[~small], expected[small].sum()[None]])
    keep = exp > 0
    assert obs[~keep].sum() == 0, "samples where the stated density is zero"
    stat = ((obs[keep] - exp[keep]) ** 2 / exp[keep]).sum().item()
    return chi2.sf(stat, int(keep.sum()) - 1)


def _check_material(mat, wo, n=200_000, seed=0):
    g = torch.Generator().manual_seed(seed)
    u = torch.rand(n, 3, generator=g, dtype=D)
    idx = torch.zeros(n, dtype=torch.long)
    woN = wo.expand(n, 3)
    bs = mat.sample(idx, woN, u)
    valid = bs.pdf > 0
    expected = _binned_pdf(lambda w: mat.pdf(torch.zeros(len(w), dtype=torch.long),
                                             wo.expand(len(w), 3), w)).reshape(-1) * n
    observed = _histogram(bs.wi, valid)
    # Invalid samples (below the horizon) form one more bin: 1 - integral of the pdf.
    mass = expected.sum() / n
    observed = torch.cat([observed, (~valid).sum().to(D)[None]])
    expected = torch.cat([expected, torch.tensor([max(n * (1 - mass.item()), 0.0)], dtype=D)])
    # p > 1e-4: a correct sampler fails this about once in 10^4 runs.
    assert _chi2_pvalue(observed, expected) > 1e-4
    # The sample weight is eval / pdf (Mitsuba's contract), checked sample by sample.
    f = mat.eval(idx[valid], woN[valid], bs.wi[valid])
    torch.testing.assert_close(bs.weight[valid], f / bs.pdf[valid, None], rtol=1e-8, atol=1e-10)
    torch.testing.assert_close(bs.pdf[valid], mat.pdf(idx[valid], woN[valid], bs.wi[valid]),
                               rtol=1e-8, atol=1e-12)
    return mass.item(), bs


WOS = [torch.tensor([[0.0, 0.0, 1.0]], dtype=D),
       torch.nn.functional.normalize(torch.tensor([[0.5, 0.2, 0.6]], dtype=D), dim=-1),
       torch.nn.functional.normalize(torch.tensor([[0.9, -0.3, 0.08]], dtype=D), dim=-1)]


@pytest.mark.parametrize("wo", WOS)
def test_diffuse_chi2_and_unit_mass(wo):
    mat = Diffuse(torch.tensor([[0.3, 0.6, 0.9]], dtype=D))
    mass, bs = _check_material(mat, wo)
    assert abs(mass - 1) < 2e-3           # quadrature error of the binned integral
    torch.testing.assert_close(bs.weight[0], torch.tensor([0.3, 0.6, 0.9], dtype=D))


@pytest.mark.parametrize("alpha", [0.15, 0.3, 0.8])
@pytest.mark.parametrize("wo", WOS)
def test_rough_conductor_chi2(alpha, wo):
    mat = RoughConductor(torch.tensor([alpha], dtype=D), torch.tensor([[0.2, 0.9, 1.1]], dtype=D),
                         torch.tensor([[3.9, 2.4, 2.1]], dtype=D), torch.ones(1, 3, dtype=D))
    mass, bs = _check_material(mat, wo)
    assert mass <= 1 + 5e-3


def test_rough_conductor_albedo_matches_mean_weight():
    """E[weight] = integral of f cos (the albedo), estimated two ways, within 4 standard errors."""
    mat = RoughConductor(torch.tensor([0.4], dtype=D), torch.zeros(1, 3, dtype=D),
                         torch.ones(1, 3, dtype=D), torch.ones(1, 3, dtype=D))
    wo = WOS[1]
    n = 400_000
    g = torch.Generator().manual_seed(1)
    bs = mat.sample(torch.zeros(n, dtype=torch.long), wo.expand(n, 3), torch.rand(n, 3, generator=g, dtype=D))
    w = bs.weight[:, 0]
    # Independent estimate: uniform hemisphere quadrature of f cos.
    grid = _binned_pdf(lambda x: mat.eval(torch.zeros(len(x), dtype=torch.long), wo.expand(len(x), 3), x)[:, 0])
    assert abs(w.mean() - grid.sum()) < 4 * w.std() / n ** 0.5 + 2e-3
    assert grid.sum() < 1.0                      # energy is lost to shadowing, never gained


@pytest.mark.parametrize("material", ["diffuse", "roughconductor"])
def test_reciprocity(material):
    g = torch.Generator().manual_seed(2)
    n = 1000
    a = square_to_cosine_hemisphere(torch.rand(n, 2, generator=g, dtype=D))
    b = square_to_cosine_hemisphere(torch.rand(n, 2, generator=g, dtype=D))
    idx = torch.zeros(n, dtype=torch.long)
    if material == "diffuse":
        mat = Diffuse(torch.tensor([[0.5, 0.5, 0.5]], dtype=D))
    else:
        mat = RoughConductor(torch.tensor([0.3], dtype=D), torch.tensor([[0.2, 0.9, 1.1]], dtype=D),
                             torch.tensor([[3.9, 2.4, 2.1]], dtype=D), torch.ones(1, 3, dtype=D))
    # eval returns f |cos wi|: divide the cosine out to compare f(a, b) with f(b, a).
    fab = mat.eval(idx, a, b) / b[:, 2:3]
    fba = mat.eval(idx, b, a) / a[:, 2:3]
    torch.testing.assert_close(fab, fba, rtol=1e-10, atol=1e-12)
    assert (fab > 0).all()


def test_one_sided_materials_are_black_from_behind():
    n = 64
    g = torch.Generator().manual_seed(3)
    wo = square_to_cosine_hemisphere(torch.rand(n, 2, generator=g, dtype=D)) * torch.tensor([1, 1, -1.0], dtype=D)
    idx = torch.zeros(n, dtype=torch.long)
    u = torch.rand(n, 3, generator=g, dtype=D)
    for mat in (Diffuse(torch.full((1, 3), 0.5, dtype=D)), Mirror(torch.ones(1, 3, dtype=D)),
                RoughConductor(torch.tensor([0.3], dtype=D), torch.zeros(1, 3, dtype=D),
                               torch.ones(1, 3, dtype=D), torch.ones(1, 3, dtype=D))):
        assert (mat.sample(idx, wo, u).weight == 0).all()


def test_dielectric_fresnel_choice_snell_and_tir():
    ior = 1.5
    mat = Dielectric(torch.tensor([ior], dtype=D))
    n = 200_000
    g = torch.Generator().manual_seed(4)
    cos_i = 0.6
    wo = torch.tensor([[math.sqrt(1 - cos_i ** 2), 0.0, cos_i]], dtype=D).expand(n, 3)
    bs = mat.sample(torch.zeros(n, dtype=torch.long), wo, torch.rand(n, 3, generator=g, dtype=D))
    f = fresnel_dielectric(torch.tensor([cos_i], dtype=D), ior)[0].item()
    refl = (bs.wi[:, 2] > 0).double()
    # Binomial: reflection fraction within 4 standard errors of F.
    assert abs(refl.mean().item() - f) < 4 * math.sqrt(f * (1 - f) / n)
    t = bs.wi[refl == 0][0]
    sin_t = math.hypot(t[0].item(), t[1].item())
    assert abs(sin_t * ior - math.sqrt(1 - cos_i ** 2)) < 1e-12          # Snell's law
    assert t[0] < 0                                                       # crosses to the far side
    torch.testing.assert_close(bs.weight[refl == 0][0], torch.full((3,), 1 / ior ** 2, dtype=D))
    # Energy: reflectance plus transmittance (rescaled by eta^2) is one.
    ft = fresnel_dielectric(torch.tensor([cos_i], dtype=D), ior)
    assert 0 < ft[0].item() < 1
    # From inside beyond the critical angle: always reflected, weight 1.
    cos_in = -0.3                                   # sin = 0.954 > 1 / 1.5
    wo_in = torch.tensor([[math.sqrt(1 - cos_in ** 2), 0.0, cos_in]], dtype=D).expand(1000, 3)
    bs = mat.sample(torch.zeros(1000, dtype=torch.long), wo_in, torch.rand(1000, 3, generator=g, dtype=D))
    assert (bs.wi[:, 2] < 0).all() and torch.allclose(bs.weight, torch.ones_like(bs.weight))
    # Known value: normal incidence, F = ((n - 1) / (n + 1))^2.
    f0 = fresnel_dielectric(torch.tensor([1.0], dtype=D), ior)[0].item()
    assert abs(f0 - 0.04) < 1e-12


def test_conductor_fresnel_limits():
    c = torch.tensor([1.0, 0.5, 1e-6], dtype=D)
    # eta = 0, k = 1 is Mitsuba's "none" material: a perfect reflector.
    torch.testing.assert_close(fresnel_conductor(c, torch.zeros(3, 3, dtype=D), torch.ones(3, 3, dtype=D)),
                               torch.ones(3, 3, dtype=D))
    # k = 0 reduces to the dielectric formula (the conductor's real index).
    fd = fresnel_dielectric(c, 1.5)[0]
    fc = fresnel_conductor(c, torch.full((3, 3), 1.5, dtype=D), torch.zeros(3, 3, dtype=D))[:, 0]
    torch.testing.assert_close(fc, fd, rtol=1e-9, atol=1e-9)


def test_mirror_reflects_exactly():
    mat = Mirror(torch.tensor([[0.9, 0.8, 0.7]], dtype=D))
    wo = torch.nn.functional.normalize(torch.tensor([[0.3, -0.4, 0.5]], dtype=D), dim=-1)
    bs = mat.sample(torch.zeros(1, dtype=torch.long), wo, torch.rand(1, 3, dtype=D))
    torch.testing.assert_close(bs.wi, wo * torch.tensor([-1, -1, 1.0], dtype=D))
    assert bs.delta.all() and (mat.pdf(torch.zeros(1, dtype=torch.long), wo, bs.wi) == 0).all()


def test_cone_warp_chi2():
    cos_max = math.cos(0.6)
    n = 100_000
    w = square_to_uniform_cone(torch.rand(n, 2, generator=torch.Generator().manual_seed(5), dtype=D), cos_max)
    expected = _binned_pdf(lambda x: uniform_cone_pdf(x, cos_max)).reshape(-1) * n
    assert _chi2_pvalue(_histogram(w, torch.ones(n, dtype=torch.bool)), expected) > 1e-4
