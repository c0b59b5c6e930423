"""The Fréchet digits distance: the formula against closed forms, the committed classifier."""

import math

import pytest
import torch

from diffusion_course.data import load_digits_split
from diffusion_course.fid import (
    digits_features,
    frechet_digits_distance,
    frechet_distance,
    load_classifier,
)


def gaussian_sample(n, mean, cov_root, gen):
    z = torch.randn(n, len(mean), generator=gen, dtype=torch.float64)
    return mean + z @ cov_root.T


def test_zero_for_identical_sets_and_symmetric():
    gen = torch.Generator().manual_seed(0)
    a = torch.randn(300, 6, generator=gen, dtype=torch.float64)
    b = torch.randn(200, 6, generator=gen, dtype=torch.float64) * 2 + 1
    assert frechet_distance(a, a) < 1e-9
    assert math.isclose(frechet_distance(a, b), frechet_distance(b, a), rel_tol=1e-9)
    # a shift c of one set adds exactly |c|^2 (same covariance)
    c = torch.tensor([1.0, -2.0, 0.5, 0.0, 0.0, 3.0], dtype=torch.float64)
    assert math.isclose(frechet_distance(a, a + c), float((c**2).sum()), rel_tol=1e-9)


def test_matches_closed_form_for_commuting_covariances():
    # Sample moments are exact inputs to the formula: build sets whose sample mean
    # and covariance are known exactly (whitened noise, then scaled).
    gen = torch.Generator().manual_seed(1)
    d, n = 5, 400
    z = torch.randn(n, d, generator=gen, dtype=torch.float64)
    z = z - z.mean(0)
    z = z @ torch.linalg.inv(torch.linalg.cholesky(torch.cov(z.T))).T  # sample cov = I
    va = torch.tensor([1.0, 2.0, 0.5, 4.0, 0.1], dtype=torch.float64)
    vb = torch.tensor([3.0, 1.0, 0.5, 0.2, 0.1], dtype=torch.float64)
    ma, mb = torch.arange(d, dtype=torch.float64), torch.ones(d, dtype=torch.float64)
    a, b = ma + z * va.sqrt(), mb + z.flip(0) * vb.sqrt()
    # W2^2 between N(ma, diag va) and N(mb, diag vb)
    expected = float(((ma - mb) ** 2).sum() + ((va.sqrt() - vb.sqrt()) ** 2).sum())
    assert math.isclose(frechet_distance(a, b), expected, rel_tol=1e-9)


def test_matches_scipy_sqrtm_for_full_covariances():
    scipy_linalg = pytest.importorskip("scipy.linalg")
    gen = torch.Generator().manual_seed(2)
    a = gaussian_sample(500, torch.zeros(8, dtype=torch.float64),
                        torch.randn(8, 8, generator=gen, dtype=torch.float64), gen)
    b = gaussian_sample(400, torch.ones(8, dtype=torch.float64),
                        torch.randn(8, 8, generator=gen, dtype=torch.float64), gen)
    sa, sb = torch.cov(a.T).numpy(), torch.cov(b.T).numpy()
    cross = scipy_linalg.sqrtm(sa @ sb).real
    expected = float(((a.mean(0) - b.mean(0)) ** 2).sum()) + float(
        (sa + sb - 2 * cross).trace())
    assert math.isclose(frechet_distance(a, b), expected, rel_tol=1e-7)


def test_bad_shapes_name_the_input():
    with pytest.raises(ValueError, match="feat_a and feat_b"):
        frechet_distance(torch.zeros(5, 3), torch.zeros(5, 4))
    with pytest.raises(ValueError, match="images must have shape"):
        digits_features(torch.zeros(5, 1, 28, 28))


def test_committed_classifier_accuracy_and_floor():
    model, meta = load_classifier()
    x_tr, _, x_te, y_te = load_digits_split(0, 0.2)
    with torch.no_grad():
        acc = (model(x_te.reshape(-1, 64)).argmax(1) == y_te).float().mean().item()
    assert acc == pytest.approx(meta["test_accuracy"], abs=1e-6)  # the documented number
    assert acc > 0.95
    feats = digits_features(x_te)
    assert feats.shape == (len(x_te), 32)
    floor = frechet_digits_distance(x_tr, x_te)
    # Far from the floor: pixel-shuffled digits (same pixel histogram, no shapes),
    # and digits of one class only (right shapes, no diversity).
    gen = torch.Generator().manual_seed(0)
    shuffled = x_te.reshape(-1, 64)[:, torch.randperm(64, generator=gen)]
    assert frechet_digits_distance(shuffled, x_te) > 5 * floor
    assert frechet_digits_distance(x_te[y_te == 3], x_te) > 3 * floor
