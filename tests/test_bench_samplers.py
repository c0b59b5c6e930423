"""The samplers benchmark's helpers (fast) and a smoke run of the section and the demo (slow).

The helpers are checked against exact answers: the trajectory rule against its
formula, the whitened scale on draws built to have an exact covariance, the
paired overhead timer on a target whose cost is a known sleep.
"""

import importlib.util
import json
import math
import sys
import time
from pathlib import Path

import pytest
import torch

from diffusion_course.samplers.base import Info, State

BENCH = Path(__file__).resolve().parent.parent / "scripts" / "bench"


def _load(name: str):
    sys.path.insert(0, str(BENCH))
    spec = importlib.util.spec_from_file_location(name, BENCH / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault(name, module)  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


lib = _load("_samplers_lib")


# ---------------------------------------------------------------------------
# HMC trajectory rule


def test_choose_num_leapfrog_is_a_quarter_period_in_steps():
    # T = (pi/2) sqrt(scale); steps = ceil(T / h), clipped to [1, max_steps].
    assert lib.choose_num_leapfrog(0.1, 1.0) == math.ceil(5 * math.pi)  # 15.7 -> 16
    assert lib.choose_num_leapfrog(0.1, 4.0) == math.ceil(10 * math.pi)  # 31.4 -> 32
    assert lib.choose_num_leapfrog(10.0, 1.0) == 1
    assert lib.choose_num_leapfrog(1e-4, 1.0, max_steps=100) == 100
    for bad in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(ValueError, match="step_size"):
            lib.choose_num_leapfrog(bad, 1.0)
    with pytest.raises(ValueError, match="scale"):
        lib.choose_num_leapfrog(0.1, 0.0)


def _exact_cov_draws(cov: torch.Tensor, n: int = 500) -> torch.Tensor:
    """Draws whose sample covariance is exactly ``cov`` (whitened, then coloured)."""
    z = torch.randn(n, cov.shape[0], generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    z = z - z.mean(0)
    z = z @ torch.linalg.inv(torch.linalg.cholesky(torch.cov(z.T))).T
    return z @ torch.linalg.cholesky(cov).T + 3.0  # a shift must not matter


def test_metric_scale_is_the_largest_whitened_variance():
    a = torch.randn(4, 4, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    cov = a @ a.T + 0.5 * torch.eye(4, dtype=torch.float64)
    x = _exact_cov_draws(cov)
    # A metric equal to the covariance whitens it exactly: largest variance 1.
    assert lib.metric_scale(x, cov) == pytest.approx(1.0, rel=1e-9)
    # No metric: the covariance's own largest eigenvalue.
    assert lib.metric_scale(x, None) == pytest.approx(torch.linalg.eigvalsh(cov).max().item(), rel=1e-9)
    # Half the covariance as inverse mass: every whitened variance doubles.
    assert lib.metric_scale(x, 0.5 * cov) == pytest.approx(2.0, rel=1e-9)
    diag = torch.tensor([4.0, 1.0, 0.25], dtype=torch.float64)
    xd = _exact_cov_draws(torch.diag(diag))
    assert lib.metric_scale(xd, diag) == pytest.approx(1.0, rel=1e-9)
    assert lib.metric_scale(xd, torch.ones(3, dtype=torch.float64)) == pytest.approx(4.0, rel=1e-9)
    with pytest.raises(ValueError, match="draws"):
        lib.metric_scale(x[:1], cov)


def test_scalar_step_takes_the_median():
    assert lib.scalar_step(0.25) == 0.25
    assert lib.scalar_step(torch.tensor([0.1, 0.2, 10.0])) == pytest.approx(0.2)


# ---------------------------------------------------------------------------
# Timers


class _Clock:
    """A fake clock that only moves when the fake target spends its known cost."""

    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


class _CostlyTarget:
    """Each batched evaluation advances ``clock`` by exactly ``cost`` seconds."""

    cost = 0.004

    def __init__(self, clock):
        self.clock = clock

    def log_prob_and_grad(self, x):
        self.clock.now += self.cost
        return x.sum(-1), torch.ones_like(x)

    def log_prob(self, x):
        self.clock.now += self.cost
        return x.sum(-1)


class _TwiceKernel:
    """Calls the target twice per step, plus ``extra`` seconds of its own; reports ``evals`` grads."""

    def __init__(self, evals: int, clock, extra: float = 0.0):
        self.evals, self.clock, self.extra = evals, clock, extra

    def step(self, state, target, generator=None):
        for _ in range(2):
            lp, s = target.log_prob_and_grad(state.x)
        self.clock.now += self.extra
        z = torch.zeros(state.x.shape[0])
        return State(x=state.x, log_prob=lp, score=s), Info(z, z > 0, z > 0, z, self.evals)


def test_time_per_call_measures_a_known_cost():
    clock = _Clock()
    target = _CostlyTarget(clock)
    x = torch.zeros(3, 2)
    assert lib.time_per_call(lambda: target.log_prob(x), repeats=7, blocks=3, clock=clock) == \
        pytest.approx(target.cost, rel=1e-12)
    # On the real clock a sleep never returns early.
    assert lib.time_per_call(lambda: time.sleep(0.002), repeats=3, blocks=3, warmup=0) >= 0.002
    with pytest.raises(ValueError, match="repeats"):
        lib.time_per_call(lambda: None, repeats=0)


class _CheapScoreTarget(_CostlyTarget):
    """Its score alone costs half of log p + score."""

    def grad_log_prob(self, x):
        self.clock.now += 0.5 * self.cost
        return torch.ones_like(x)


def test_paired_overhead_counts_evaluations():
    clock = _Clock()
    target = _CostlyTarget(clock)
    x = torch.zeros(8, 2)
    state = State(x=x, log_prob=x.sum(-1), score=torch.ones_like(x))
    # Two target calls per step reported as two evaluations: no overhead.
    honest = lib.paired_overhead(_TwiceKernel(2, clock), state, target, min_seconds=0.02, clock=clock)
    assert honest["ratio"] == pytest.approx(1.0, rel=1e-9)
    assert honest["bare_time_s"] == pytest.approx(target.cost, rel=1e-9)
    # Reported as one evaluation: each costs twice the bare call.
    double = lib.paired_overhead(_TwiceKernel(1, clock), state, target, min_seconds=0.02, clock=clock)
    assert double["ratio"] == pytest.approx(2.0, rel=1e-9)
    # Bookkeeping of half a call per step, over two evaluations: 1.25.
    extra = lib.paired_overhead(_TwiceKernel(2, clock, extra=0.5 * target.cost), state, target,
                                min_seconds=0.02, clock=clock)
    assert extra["ratio"] == pytest.approx(1.25, rel=1e-9)
    assert extra["ratio_score"] == pytest.approx(1.25, rel=1e-9)  # no cheaper score: the same
    # A target whose score alone costs half: no overhead against log p + score, 2x against the score.
    cheap = lib.paired_overhead(_TwiceKernel(2, clock), state, _CheapScoreTarget(clock),
                                min_seconds=0.02, clock=clock)
    assert cheap["ratio"] == pytest.approx(1.0, rel=1e-9)
    assert cheap["ratio_score"] == pytest.approx(2.0, rel=1e-9)
    assert cheap["score_time_s"] == pytest.approx(0.5 * target.cost, rel=1e-9)


def test_overhead_ratio_arithmetic():
    assert lib.overhead_ratio(2.0, 100, 0.01) == pytest.approx(2.0)
    assert math.isnan(lib.overhead_ratio(1.0, 0, 0.01))


# ---------------------------------------------------------------------------
# Errors and output


def test_moment_errors_vanish_on_exact_moments_and_flag_non_finite():
    cov = torch.tensor([[2.0, 0.3], [0.3, 0.5]], dtype=torch.float64)
    x = _exact_cov_draws(cov)
    mean_err, cov_err = lib.moment_errors(x, torch.full((2,), 3.0, dtype=torch.float64), cov)
    assert mean_err < 1e-12 and cov_err < 1e-12
    # A mean off by half a standard deviation in one coordinate: max-reduction reads 0.5.
    shifted = torch.tensor([3.0 + 0.5 * math.sqrt(2.0), 3.0], dtype=torch.float64)
    assert lib.moment_errors(x, shifted, cov)[0] == pytest.approx(0.5, rel=1e-9)
    x[3, 1] = math.nan
    assert lib.moment_errors(x, shifted, cov) == (math.inf, math.inf)


def test_write_json_is_atomic_and_json_safe(tmp_path):
    path = tmp_path / "out.json"
    lib.write_json(path, {"a": torch.tensor([1.0, 2.0]), "b": math.inf, "c": [math.nan]})
    assert json.loads(path.read_text()) == {"a": [1.0, 2.0], "b": "inf", "c": ["nan"]}
    assert not (tmp_path / "out.json.tmp").exists()


# ---------------------------------------------------------------------------
# Smoke runs (slow)


@pytest.mark.slow
def test_samplers_section_quick_run(tmp_path):
    section = _load("samplers")
    text = section.run(tmp_path, quick=True)
    payload = json.loads((tmp_path / "samplers.json").read_text())
    assert set(payload["targets"]) == set(section.build_targets(tmp_path, section.QUICK, True))
    n = section.QUICK["samples"] * section.QUICK["chains"]
    for name, row in payload["targets"].items():
        kernels = row["kernels"]
        assert list(kernels) == section.KERNELS
        # MH never takes a gradient; ULA and MALA take exactly one per chain and step.
        assert kernels["RandomWalkMH"]["grad_evals"] == 0
        assert kernels["MALA"]["grad_evals"] == n and kernels["ULA"]["grad_evals"] == n
        # HMC's sampling phase costs its chosen number of leapfrog steps per draw.
        for k in ("HMC diag", "HMC dense"):
            assert kernels[k]["grad_evals"] == n * kernels[k]["num_leapfrog"]
        assert name in text
    for figure in ("samplers_mean_error_vs_time.png", "samplers_cov_error_vs_time.png"):
        assert (tmp_path / figure).stat().st_size > 0 and figure in text


def test_goals_read_the_right_numbers():
    report = _load("_samplers_report")

    def kernel(overhead, ess_per_1000=100.0, correct=True, rhat=1.005, ess_per_s=10.0):
        return {"overhead": overhead, "ess_per_1000_grads": ess_per_1000, "moments_correct": correct,
                "rhat_max": rhat, "mean_error": 0.01, "mean_error_tolerance": 0.05,
                "ess_per_s": ess_per_s}

    nuts = dict(kernel(1.0, ess_per_1000=40.0, ess_per_s=60.0), ess_per_1000_own_grads=80.0,
                ess_per_1000_grads_whole=10.0, ess_per_1000_own_grads_whole=20.0, ess_per_s_whole=30.0)
    # NumPyro: 1000 ESS from 20,000 own / 50,000 batched steps sampling (50 / 20 per 1000),
    # 40,000 / 100,000 whole run (25 / 10 per 1000); 10 ESS/s sampling, 5 whole run.
    numpyro = {"mass": "diag", "sampling": {"ess_bulk_min": 1000.0, "grad_evals": 20000, "ess_per_s": 10.0},
               "whole": {"ess_bulk_min": 1000.0, "grad_evals": 40000, "ess_per_s": 5.0},
               "sampling_batched_grads": 50000, "whole_batched_grads": 100000}
    tuned = {"diag": {"best": {"num_leapfrog": 7, "ess_per_1000_grads": 100.0, "ess_per_s": 100.0}}}
    payload = {"targets": {
        report.LOGREG: {"kernels": {"HMC diag": kernel(1.2), "HMC dense": kernel(1.4, 79.0),
                                    "NUTS diag": nuts}, "hand_tuned_hmc": tuned},
        report.STIFF: {"kernels": {"HMC diag": kernel(1.0), "HMC dense": kernel(1.0, 60.0, rhat=1.02)}}},
        "compare": {"runs": {report.LOGREG: {"numpyro NUTS diag": numpyro}}}}
    goals = {g["goal"]: g for g in report.goals(payload)}
    assert goals[f"HMC overhead <= 1.3x bare gradient: {report.LOGREG}"]["met"] == "diag yes / dense no"
    # 79 < 80 on the logistic regression; R-hat 1.02 fails the stiff Gaussian despite 60 > 50.
    ess_goals = [g for name, g in goals.items() if "min-ESS/1000" in name]
    assert [g["met"] for g in ess_goals] == [False, False]
    per_grad = next(g for name, g in goals.items() if "per 1000 gradients: " in name and "NumPyro" in name)
    # own 80 / 50 = 1.6, batched 40 / 20 = 2.0; whole own 20 / 25 = 0.8, batched 10 / 10 = 1.0
    assert "own 1.60, batched 2.00" in per_grad["measured"] and "own 0.80, batched 1.00" in per_grad["measured"]
    assert per_grad["met"] == "sampling own yes / sampling batched yes / whole own no / whole batched yes"
    per_s = next(g for name, g in goals.items() if "incl. warm-up" in name)
    assert "whole run 6.0x (sampling phase 6.0x)" == per_s["measured"] and per_s["met"]  # 30/5, 60/10
    hand = next(g for name, g in goals.items() if "hand-tuned" in name)
    assert "0.40 per gradient" in hand["measured"] and not hand["met"]  # 40 / 100 < 0.5
