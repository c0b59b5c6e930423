"""ESS, R-hat and MCSE: agreement with ArviZ and known answers on AR(1) chains."""

import math

import numpy as np
import pytest
import torch

from diffusion_course.samplers import diagnostics as D


def ar1(num_samples, chains, dim, rho, seed):
    """Stationary Gaussian AR(1) chains x_t = rho x_{t-1} + e_t, shape (n, chains, dim).

    Var x = 1 / (1 - rho^2); the integrated autocorrelation time of the mean is
    (1 + rho) / (1 - rho), so ESS = N (1 - rho) / (1 + rho).
    """
    g = torch.Generator().manual_seed(seed)
    e = torch.randn(num_samples, chains, dim, generator=g, dtype=torch.float64)
    x = torch.empty_like(e)
    x[0] = e[0] / math.sqrt(1.0 - rho**2)
    for t in range(1, num_samples):  # a loop over time only; chains and dims are batched
        x[t] = rho * x[t - 1] + e[t]
    return x


def _cases():
    rng = np.random.default_rng(7)
    return {
        "ar1_4chains": ar1(1000, 4, 3, 0.9, seed=1).numpy(),
        "ar1_antithetic": ar1(300, 4, 2, -0.7, seed=2).numpy(),
        "iid_odd_length": rng.standard_normal((101, 3, 5)),
        "one_chain": ar1(500, 1, 2, 0.5, seed=3).numpy(),
        "cauchy_heavy_tails": rng.standard_cauchy((400, 4, 3)),
        "minimum_length": rng.standard_normal((4, 2, 3)),
        "ties": rng.integers(0, 3, (200, 4, 2)).astype(float),
        "stuck_chains": np.concatenate([np.zeros((50, 2, 1)), rng.standard_normal((50, 2, 1))], 1),
    }


CASES = _cases()


@pytest.mark.parametrize("name", sorted(CASES))
def test_matches_arviz(name):
    az = pytest.importorskip("arviz")
    x = CASES[name]
    # arviz wants (chain, draw, *shape); ours is (draw, chain, dim).
    ds = az.convert_to_dataset(np.ascontiguousarray(np.transpose(x, (1, 0, 2))))
    for kind in ("bulk", "tail", "mean"):
        ref = az.ess(ds, method=kind)["x"].values
        np.testing.assert_allclose(D.ess(x, kind), ref, rtol=1e-6, err_msg=kind)
    np.testing.assert_allclose(D.mcse_mean(x), az.mcse(ds, method="mean")["x"].values, rtol=1e-6)
    if x.shape[1] >= 2:  # arviz returns NaN for one chain (tested separately below)
        np.testing.assert_allclose(D.rhat(x), az.rhat(ds, method="rank")["x"].values, rtol=1e-6)


def test_torch_input_matches_numpy_and_keeps_kind():
    x = CASES["ar1_4chains"]
    t = torch.as_tensor(x, dtype=torch.float32)
    for fn in (D.ess, D.rhat, D.mcse_mean):
        out = fn(t)
        assert isinstance(out, torch.Tensor) and out.shape == (3,) and out.dtype == torch.float64
        # Same float32 values through either path: identical up to summation order.
        np.testing.assert_allclose(out.numpy(), fn(x.astype(np.float32)), rtol=1e-12)
    assert isinstance(D.ess(x), np.ndarray)


def _reference_split_rhat(x):
    """Independent, loop-by-dim rank-normalized split R-hat (scipy ranks, Eqs. 4 and 14)."""
    from scipy import stats

    out = []
    for d in range(x.shape[2]):
        half = x.shape[0] // 2
        split = np.concatenate([x[:half, :, d], x[x.shape[0] - half:, :, d]], axis=1)
        values = []
        for arr in (split, np.abs(split - np.median(split))):
            r = stats.rankdata(arr, method="average").reshape(arr.shape)
            z = stats.norm.ppf((r - 0.375) / (arr.size + 0.25))
            n = z.shape[0]
            b = n * z.mean(0).var(ddof=1)
            w = z.var(0, ddof=1).mean()
            values.append(np.sqrt((b / w + n - 1) / n))
        out.append(max(values))
    return np.array(out)


def test_one_chain_rhat_compares_its_halves():
    pytest.importorskip("scipy")
    x = CASES["one_chain"]
    np.testing.assert_allclose(D.rhat(x), _reference_split_rhat(x), rtol=1e-10)
    # A single chain whose second half sits elsewhere is caught by the split.
    drift = x + np.concatenate([np.zeros((250, 1, 2)), 3.0 * np.ones((250, 1, 2))])
    assert (D.rhat(drift) > 1.1).all()


@pytest.mark.parametrize("rho", [0.0, 0.5, 0.9])
def test_ess_of_ar1_matches_theory(rho):
    # 200 independent dims are 200 replicates of the estimator; their spread
    # gives the standard error of the mean ESS ratio. Allowance: 4 standard
    # errors plus 3% for the estimator's own finite-sample bias (Geyer's
    # truncation at the first negative pair sum; measured at -1.2% to -1.9%
    # for iid draws with N = 4000 over 5 seeds, within +-2% for rho = 0.5, 0.9).
    n, chains, dim = 1000, 4, 200
    x = ar1(n, chains, dim, rho, seed=11)
    expected = n * chains * (1.0 - rho) / (1.0 + rho)
    for kind in ("bulk", "mean"):
        ratio = D.ess(x, kind) / expected
        se = ratio.std() / math.sqrt(dim)
        assert abs(ratio.mean() - 1.0) < 4.0 * se + 0.03, (kind, ratio.mean(), se)


def test_ess_sees_antithetic_chains_as_superefficient():
    # rho = -0.5: ESS = 3N. Same allowance as above, with the measured bias of
    # +5% to +6% for anticorrelated chains at this length taken as the allowance.
    x = ar1(1000, 4, 200, -0.5, seed=12)
    ratio = D.ess(x) / (3 * 4000)
    assert abs(ratio.mean() - 1.0) < 4.0 * ratio.std() / math.sqrt(200) + 0.07
    assert (D.ess(x) > 4000).double().mean() > 0.95


def test_rhat_detects_location_and_scale_disagreement():
    rng = np.random.default_rng(3)
    good = rng.standard_normal((2000, 4, 2))
    assert (D.rhat(good) < 1.01).all()
    shifted = good + np.array([0.0, 0.0, 0.0, 1.0])[None, :, None]
    assert (D.rhat(shifted) > 1.05).all()
    # Same means, one chain four times wider: only the folded (tail) R-hat sees it.
    wide = good * np.array([1.0, 1.0, 1.0, 4.0])[None, :, None]
    assert (D.rhat(wide) > 1.05).all()


def test_heavy_tails_are_handled_by_ranks():
    # Cauchy draws have no variance: rank-normalized bulk ESS of iid draws
    # stays near N (same 4 SE + 3% allowance as the AR(1) test).
    rng = np.random.default_rng(5)
    x = rng.standard_cauchy((1000, 4, 200))
    ratio = D.ess(x) / 4000
    assert abs(ratio.mean() - 1.0) < 4.0 * ratio.std() / math.sqrt(200) + 0.03
    assert (D.rhat(x) < 1.02).mean() > 0.95


def test_mcse_of_iid_mean_is_sd_over_sqrt_n():
    rng = np.random.default_rng(9)
    x = 2.0 * rng.standard_normal((500, 4, 300))
    # MCSE estimates sd/sqrt(N) = 2/sqrt(2000); averaged over 300 replicates.
    ratio = D.mcse_mean(x) / (2.0 / math.sqrt(2000))
    assert abs(ratio.mean() - 1.0) < 4.0 * ratio.std() / math.sqrt(300) + 0.02


def test_non_finite_dims_give_nan_only_there():
    x = CASES["ar1_4chains"].copy()
    x[10, 2, 1] = np.nan
    for fn in (D.ess, D.rhat, D.mcse_mean):
        out = fn(x)
        assert np.isnan(out[1]) and np.isfinite(out[[0, 2]]).all()


def test_bad_shapes_raise_naming_draws():
    with pytest.raises(ValueError, match="draws"):
        D.ess(np.zeros((100, 4)))
    with pytest.raises(ValueError, match="draws"):
        D.rhat(np.zeros((3, 4, 2)))
    with pytest.raises(ValueError, match="kind"):
        D.ess(np.zeros((10, 2, 1)), kind="median")


def test_acceptance_and_divergence_helpers():
    accept = torch.tensor([[1.0, 0.0], [0.5, 0.0], [0.0, 1.0], [0.5, 1.0]])
    assert D.acceptance_rate(accept) == pytest.approx(0.5)
    np.testing.assert_allclose(D.acceptance_rate(accept.numpy(), per_chain=True), [0.5, 0.5])
    divergent = np.array([[True, False], [True, False], [False, False]])
    assert D.divergence_count(divergent) == 2
    np.testing.assert_array_equal(D.divergence_count(divergent, per_chain=True), [2, 0])
    with pytest.raises(ValueError, match="accept_prob"):
        D.acceptance_rate(torch.zeros(2, 3, 4))


def test_summary_collects_the_diagnostics():
    x = CASES["ar1_4chains"]
    s = D.summary(x)
    np.testing.assert_allclose(s["mean"], x.reshape(-1, 3).mean(0))
    np.testing.assert_allclose(s["ess_tail"], D.ess(x, "tail"))
    assert set(s) == {"mean", "sd", "mcse_mean", "ess_bulk", "ess_tail", "rhat"}
