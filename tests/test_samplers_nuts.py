"""NUTS: its tree against an independent recursive implementation, its draws
against exact moments and posteriordb references, and its bookkeeping.

The reference below is a small, slow, recursive NUTS written from the papers
(Hoffman & Gelman 2014, Alg. 3, with Betancourt 2017's multinomial sampling
and generalised U-turn criterion) in plain Python floats. Given the same
momentum and the same directions it must build the same tree (same depth,
same number of leapfrog steps, same end points) — and the batched kernel's
selected point must follow the reference's exact selection probabilities.
"""

import math

import numpy as np
import pytest
import torch
from mcse import z_scores
from sampler_runs import start_points

from diffusion_course.samplers import sample
from diffusion_course.samplers.hmc import Metric
from diffusion_course.samplers.chees import ChEESHMC
from diffusion_course.samplers.nuts import NUTS, nuts_trajectory
from diffusion_course.samplers.targets import Gaussian, GaussianMixture, log_prob_and_score

Z = 4.5  # as in test_samplers_kernels.py: |z| < 4.5 per statistic


# ---------------------------------------------------------------------------
# The independent reference (1-d, unit metric)


def reference_nuts(x0, p0, h, directions, log_p, grad, max_depth, threshold=1000.0):
    """Recursive NUTS on floats. Returns the tree and the exact law of the selected leaf."""
    def leap(x, p, eps):
        p = p + 0.5 * eps * grad(x)
        x = x + eps * p
        return x, p + 0.5 * eps * grad(x)

    def energy(x, p):
        lp = log_p(x)
        return math.inf if math.isnan(lp) else 0.5 * p * p - lp

    h0 = energy(x0, p0)

    def build(x, p, v, j):
        """Leaves in build order, whether the subtree is valid, whether it diverged."""
        if j == 0:
            x1, p1 = leap(x, p, v * h)
            e = energy(x1, p1)
            e = math.inf if math.isnan(e) else e
            div = not (e - h0 <= threshold)
            return [(x1, p1, e)], not div, div
        first, ok, div = build(x, p, v, j - 1)
        if not ok:
            return first, False, div
        second, ok, div = build(first[-1][0], first[-1][1], v, j - 1)
        leaves = first + second
        if not ok:
            return leaves, False, div
        rho = sum(leaf[1] for leaf in leaves)
        return leaves, rho * leaves[0][1] > 0 and rho * leaves[-1][1] > 0, False

    tree = [(x0, p0, h0)]  # in time order
    law = {0: 1.0}  # leaf id -> probability of being selected
    ids = [0]
    weight = 1.0  # sum of exp(H0 - H) over the tree
    depth, steps, divergent, next_id = 0, 0, False, 1
    for j in range(max_depth):
        v = directions[j]
        edge = tree[-1] if v > 0 else tree[0]
        leaves, ok, div = build(edge[0], edge[1], v, j)
        steps += len(leaves)
        divergent |= div
        if not ok:
            break
        w = [math.exp(h0 - e) for _, _, e in leaves]
        w_sub = sum(w)
        a = min(1.0, w_sub / weight)  # biased progressive sampling
        law = {k: (1 - a) * q for k, q in law.items()}
        new_ids = list(range(next_id, next_id + len(leaves)))
        next_id += len(leaves)
        law.update({k: a * wi / w_sub for k, wi in zip(new_ids, w)})
        weight += w_sub
        if v > 0:
            tree, ids = tree + leaves, ids + new_ids
        else:
            tree, ids = leaves[::-1] + tree, new_ids[::-1] + ids
        depth += 1
        rho = sum(leaf[1] for leaf in tree)
        if not (rho * tree[0][1] > 0 and rho * tree[-1][1] > 0):
            break
    positions = {k: leaf[0] for k, leaf in zip(ids, tree)}
    return dict(depth=depth, steps=steps, divergent=divergent, left=tree[0][0], right=tree[-1][0],
                law=law, positions=positions)


STD_NORMAL = Gaussian([0.0], [[1.0]])


def _gauss_log_p(x):
    return -0.5 * x * x - 0.5 * math.log(2 * math.pi)


def _gauss_grad(x):
    return -x


# (x0, p0, step, seed of the directions, max depth): ordinary steps, a long tree
# that saturates, and a step beyond the stability limit 2 that diverges.
TREE_CASES = [(0.3, 1.2, 0.2, 0, 10), (-1.5, 0.4, 0.5, 1, 10), (2.0, -2.0, 0.05, 2, 6),
              (0.1, 0.9, 1.3, 3, 10), (1.0, 1.0, 2.6, 4, 10)]


def _batched_tree(x0, p0, h, dirs, chains, max_depth, seed=0):
    x = torch.full((chains, 1), x0, dtype=torch.float64)
    p = torch.full((chains, 1), p0, dtype=torch.float64)
    lp, s = log_prob_and_score(STD_NORMAL, x)
    d = torch.tensor(dirs, dtype=torch.float64)[:, None].expand(max_depth, chains)
    return nuts_trajectory(x, lp, s, p, h, Metric(None), lambda z: log_prob_and_score(STD_NORMAL, z),
                           d, torch.Generator().manual_seed(seed), max_depth)


@pytest.mark.parametrize("x0,p0,h,seed,max_depth", TREE_CASES)
def test_tree_matches_the_recursive_reference(x0, p0, h, seed, max_depth):
    rng = np.random.default_rng(seed)
    dirs = [float(d) for d in rng.choice([-1.0, 1.0], size=max_depth)]
    ref = reference_nuts(x0, p0, h, dirs, _gauss_log_p, _gauss_grad, max_depth)
    tree = _batched_tree(x0, p0, h, dirs, 1, max_depth)
    assert int(tree.depth) == ref["depth"]
    assert int(tree.num_steps) == ref["steps"]
    assert bool(tree.divergent) == ref["divergent"]
    assert tree.left.item() == pytest.approx(ref["left"], abs=1e-10)
    assert tree.right.item() == pytest.approx(ref["right"], abs=1e-10)


@pytest.mark.parametrize("x0,p0,h,seed,max_depth", TREE_CASES[:4])
def test_selected_point_follows_the_exact_selection_law(x0, p0, h, seed, max_depth):
    """20,000 copies of one chain build the same tree; the count of each leaf
    selected is Binomial(N, q) with q the reference's exact probability:
    |count - N q| < 4.5 sd per leaf (a few dozen leaves)."""
    rng = np.random.default_rng(seed)
    dirs = [float(d) for d in rng.choice([-1.0, 1.0], size=max_depth)]
    ref = reference_nuts(x0, p0, h, dirs, _gauss_log_p, _gauss_grad, max_depth)
    n = 20_000
    tree = _batched_tree(x0, p0, h, dirs, n, max_depth, seed=10 + seed)
    chosen = tree.x[:, 0].numpy()
    for k, q in ref["law"].items():
        count = np.sum(np.abs(chosen - ref["positions"][k]) < 1e-9)
        sd = math.sqrt(n * q * (1 - q)) + 1e-12
        assert abs(count - n * q) < Z * sd + 0.5, (k, count, n * q)


# ---------------------------------------------------------------------------
# Draws against exact answers


CORR = Gaussian([1.0, -2.0], [[2.0, 0.9], [0.9, 1.0]])
MIX = GaussianMixture([[-1.0, 0.0], [1.0, 0.5]], [torch.eye(2) * 0.6, torch.eye(2) * 0.8], [0.3, 0.7])


@pytest.mark.parametrize("target", [CORR, MIX], ids=["gaussian", "mixture"])
def test_nuts_reproduces_known_moments(target):
    res = sample(NUTS(), target, start_points(16, 2, seed=1) + target.mean, 250, warmup=150, seed=2)
    zm, zv = z_scores(res.samples, target.mean, target.cov.diagonal())
    assert zm.abs().max() < Z and zv.abs().max() < Z, (zm, zv)
    assert res.divergences == 0 and torch.isfinite(res.samples).all()


@pytest.mark.slow
def test_nuts_on_a_stiff_gaussian_with_a_dense_metric():
    """Condition number 1e4 in 10-d, rotated: the dense metric whitens it and NUTS
    gets every eigen-direction's mean and variance (20 statistics, 5 s.e.)."""
    from diffusion_course.samplers.targets import IllConditionedGaussian
    target = IllConditionedGaussian(10, 1e4, seed=3)
    res = sample(NUTS(), target, start_points(16, 10, seed=4, scale=0.1), 200, warmup=300,
                 adapt={"mass": "dense"}, seed=5)
    z = (res.samples @ target.rotation) / target.variances.sqrt()
    zm, zv = z_scores(z, torch.zeros(10), torch.ones(10))
    assert zm.abs().max() < 5.0 and zv.abs().max() < 5.0, (zm, zv)


@pytest.mark.slow
def test_nuts_reproduces_eight_schools_reference():
    from test_posteriordb import check_against_reference, unconstrained_reference

    from diffusion_course.samplers.posteriordb import load_posterior
    p = load_posterior("eight_schools_noncentered")
    x0 = unconstrained_reference(p, np.arange(8) * (10_000 // 8) + 17)
    res = sample(NUTS(), p, x0, 400, warmup=200, seed=6)
    check_against_reference(p, p.constrain(res.samples).numpy())


# ---------------------------------------------------------------------------
# Bookkeeping


def test_tree_depth_steps_and_gradient_counts_are_recorded():
    res = sample(NUTS(max_tree_depth=6), CORR, start_points(16, 2, seed=7) + CORR.mean, 50, warmup=50,
                 seed=8)
    depth, steps = res.extra["tree_depth"], res.extra["num_steps"]
    assert depth.shape == steps.shape == (50, 16)
    assert (depth <= 6).all() and (steps >= 1).all() and (steps <= 2 ** 6 - 1).all()
    # A chain's own steps are at least 2^depth - 1 (its complete subtrees) and below 2^(depth+1).
    assert ((steps >= 2 ** depth - 1) & (steps < 2 ** (depth + 1))).all()
    # Batched: every chain is evaluated at every batched step, masked ones included,
    # so the count per chain per iteration is the most steps any chain took.
    per_iter = torch.tensor(res.grad_evals_at, dtype=torch.float64).diff() / 16
    assert (per_iter >= steps[1:].max(1).values).all()
    assert res.grad_evals >= steps.sum()


def test_saturated_trees_are_reported():
    """A far too small step (adaptation off) runs every tree to the maximum depth."""
    with pytest.warns(UserWarning, match="maximum tree depth"):
        res = sample(NUTS(step_size=1e-3, max_tree_depth=4), CORR, start_points(8, 2, seed=9), 20,
                     adapt=None, seed=10)
    assert (res.extra["tree_depth"] == 4).all()
    assert "160 at max tree depth" in res.summary_line


@pytest.mark.parametrize("kernel", [NUTS(divergence_threshold=7.5),
                                    ChEESHMC(divergence_threshold=7.5)])
def test_step_size_search_trial_keeps_the_divergence_threshold(kernel):
    """The warm-up's one-leapfrog trial counts divergences as the kernel itself does."""
    trial = kernel.trial_kernel()
    assert trial.divergence_threshold == 7.5
    assert trial.metric is kernel.metric  # shared, not factorized again


# ---------------------------------------------------------------------------
# Warm-up from far-off starts


class _NormalMeanAndLogScale:
    """The posterior of (mu, s = log sigma) for 20 unit-variance draws with mean 0, flat priors.

    Exact: mu ~ Student-type with Var(mu) = S / (n (n - 3)), and sigma^2 ~
    Inv-Gamma((n - 1) / 2, S / 2), so E[s] = (log(S / 2) - digamma(a)) / 2 and
    Var(s) = trigamma(a) / 4. Far from the bulk in mu the curvature in s grows
    as mu^2 / sigma^2: a chain there needs a step ~100x below the bulk's.
    """

    dim, n, ss = 2, 20, 20.0

    def log_prob(self, x):
        mu, s = x[..., 0], x[..., 1]
        return -self.n * s - (self.ss + self.n * mu ** 2) * torch.exp(-2 * s) / 2

    def moments(self):
        a = torch.tensor((self.n - 1) / 2, dtype=torch.float64)
        mean = torch.stack([torch.zeros((), dtype=torch.float64),
                            0.5 * (math.log(self.ss / 2) - torch.special.digamma(a))])
        var = torch.stack([torch.tensor(self.ss / (self.n * (self.n - 3)), dtype=torch.float64),
                           0.25 * torch.special.polygamma(1, a)])
        return mean, var


def test_nuts_warmup_brings_far_off_chains_in():
    """Three of 16 chains start 100 posterior scales off in mu. At one warm-up step for all
    chains from the start (the bulk's) they diverged on every iteration and never arrived
    (100 divergences in the draws here); with each chain's own step through the initial fast
    interval they walk in, and the draws match the exact moments."""
    target = _NormalMeanAndLogScale()
    x0 = start_points(16, 2, seed=20)
    x0[:3, 0] = 100.0 * torch.tensor([1.0, -0.7, 0.4], dtype=x0.dtype)
    res = sample(NUTS(), target, x0, 100, warmup=100, seed=30)
    assert res.divergences == 0
    mean, var = target.moments()
    zm, zv = z_scores(res.samples, mean, var)
    assert zm.abs().max() < Z and zv.abs().max() < Z, (zm, zv)
