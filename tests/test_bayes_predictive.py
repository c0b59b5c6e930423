"""Posterior collection, predictive averaging and calibration metrics, against hand computations."""

import math

import pytest
import torch
from torch.func import functional_call

from diffusion_course.bayes import (
    classification_metrics,
    collect,
    ensemble_log_probs,
    expected_calibration_error,
    predictive_log_probs,
    reliability,
)
from diffusion_course.optim import SGLD


def test_collect_keeps_burn_in_and_thinning_and_copies():
    p = torch.nn.Parameter(torch.zeros(3, 2))
    opt = torch.optim.SGD([p], lr=1.0)
    trace = collect(opt, lambda: -p.sum(), num_steps=10, burn_in=4, thin=3)  # p += 1 per step
    assert trace.steps.tolist() == [7, 10]
    assert trace.samples[0].shape == (2, 3, 2)
    torch.testing.assert_close(trace.samples[0][:, 0, 0], torch.tensor([7.0, 10.0]))
    assert (trace.times[1:] >= trace.times[:-1]).all() and trace.losses.shape == (2,)
    for bad in (dict(num_steps=0), dict(num_steps=5, burn_in=5), dict(num_steps=5, thin=0)):
        with pytest.raises(ValueError):
            collect(opt, lambda: -p.sum(), **bad)


def test_collect_stops_at_the_time_budget():
    p = torch.nn.Parameter(torch.zeros(1))
    trace = collect(SGLD([p], lr=0.1), lambda: (p * p).sum(), num_steps=10 ** 7,
                    time_budget_s=0.2)
    assert 1 <= len(trace) < 10 ** 7 and float(trace.times[-1]) >= 0.2


def test_predictive_averages_probabilities_not_logits():
    log_probs = torch.log(torch.tensor([[[0.9, 0.1]], [[0.5, 0.5]], [[0.1, 0.9]]],
                                       dtype=torch.float64))
    torch.testing.assert_close(predictive_log_probs(log_probs).exp(),
                               torch.tensor([[0.5, 0.5]], dtype=torch.float64))
    # Jensen: the ensemble's NLL is at most the members' mean NLL, strictly here.
    labels = torch.tensor([0])
    member = -log_probs[:, 0, 0].mean()
    assert classification_metrics(predictive_log_probs(log_probs), labels)["nll"] < member


def test_ensemble_log_probs_matches_one_call_per_sample():
    torch.manual_seed(0)
    model = torch.nn.Sequential(torch.nn.Linear(4, 3), torch.nn.Tanh(), torch.nn.Linear(3, 5))
    names = [n for n, _ in model.named_parameters()]
    stacked = {n: torch.randn(6, *p.shape) for n, p in model.named_parameters()}
    x = torch.randn(7, 4)
    out = ensemble_log_probs(model, stacked, x)
    assert out.shape == (6, 7, 5)
    for s in range(6):
        ref = torch.log_softmax(functional_call(model, {n: stacked[n][s] for n in names}, (x,)), -1)
        torch.testing.assert_close(out[s], ref)


def test_ece_and_reliability_by_hand():
    # Two bins of width 0.5: top probabilities 0.6, 0.7, 0.9 fall in the upper bin (two of
    # them right), 0.4 in the lower one (right).
    probs = torch.tensor([[0.6, 0.3, 0.1], [0.7, 0.2, 0.1], [0.4, 0.35, 0.25], [0.9, 0.05, 0.05]],
                         dtype=torch.float64)
    labels = torch.tensor([0, 1, 0, 0])
    conf, acc, count = reliability(probs, labels, num_bins=2)
    torch.testing.assert_close(count, torch.tensor([1.0, 3.0], dtype=torch.float64))
    torch.testing.assert_close(conf, torch.tensor([0.4, (0.6 + 0.7 + 0.9) / 3], dtype=torch.float64))
    torch.testing.assert_close(acc, torch.tensor([1.0, 2 / 3], dtype=torch.float64))
    expected = 0.25 * abs(1.0 - 0.4) + 0.75 * abs(2 / 3 - 2.2 / 3)
    assert expected_calibration_error(probs, labels, num_bins=2) == pytest.approx(expected)
    m = classification_metrics(probs.log(), labels, num_bins=2)
    assert m["accuracy"] == 0.75
    assert m["nll"] == pytest.approx(-(math.log(0.6) + math.log(0.2) + math.log(0.4)
                                       + math.log(0.9)) / 4)
    with pytest.raises(ValueError, match="probs"):
        reliability(probs, labels[:3])


def test_a_calibrated_predictor_has_ece_near_zero_and_an_overconfident_one_does_not():
    """Labels drawn from the predicted probabilities are calibrated by construction:
    with 20000 points and 10 bins the ECE is ~ sum_b sqrt(acc (1 - acc) n_b) / n ~ 0.005."""
    g = torch.Generator().manual_seed(0)
    n, K = 20000, 4
    probs = torch.softmax(2.0 * torch.randn(n, K, generator=g, dtype=torch.float64), -1)
    labels = torch.multinomial(probs, 1, generator=g)[:, 0]
    assert expected_calibration_error(probs, labels, 10) < 0.02
    sharpened = torch.softmax(4.0 * probs.log(), -1)  # same argmax, overconfident
    assert expected_calibration_error(sharpened, labels, 10) > 0.1
