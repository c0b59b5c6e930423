"""Posterior-predictive averaging and the calibration metrics of a classifier.

The Bayesian prediction averages the *probabilities* of the posterior
samples, ``p(y | x, D) ~ (1/S) sum_s p(y | x, theta_s)``, never their logits
or their parameters. ``ensemble_log_probs`` evaluates a network at every kept
sample at once with ``torch.func`` (no Python loop over samples).
"""

from __future__ import annotations

import math

import torch
from torch.func import functional_call, vmap


def predictive_log_probs(log_probs: torch.Tensor) -> torch.Tensor:
    """``log (1/S) sum_s p_s``: ``(S, ..., K)`` per-sample log-probabilities -> ``(..., K)``.

    Computed as a logsumexp, so confident samples do not underflow.
    """
    if log_probs.dim() < 2:
        raise ValueError(f"log_probs must have shape (S, ..., K), got {tuple(log_probs.shape)}")
    return torch.logsumexp(log_probs, 0) - math.log(log_probs.shape[0])


def ensemble_log_probs(model: torch.nn.Module, stacked: dict, x: torch.Tensor) -> torch.Tensor:
    """``log_softmax(model(x; theta_s))`` for every sample: ``(S, batch, K)``.

    Args:
        model: the network (its own parameters are not used).
        stacked: ``{name: (S, *shape)}`` for every parameter, e.g.
            ``trace.stacked([n for n, _ in model.named_parameters()])``.
        x: ``(batch, ...)`` inputs.
    """
    with torch.no_grad():
        return vmap(lambda p: torch.log_softmax(functional_call(model, p, (x,)), -1))(stacked)


def _check(probs: torch.Tensor, labels: torch.Tensor):
    if probs.dim() != 2 or labels.shape != probs.shape[:1]:
        raise ValueError(f"probs must be (n, K) and labels (n,), got {tuple(probs.shape)} and "
                         f"{tuple(labels.shape)}")


def reliability(probs: torch.Tensor, labels: torch.Tensor, num_bins: int = 15):
    """Confidence histogram: ``(confidence (B,), accuracy (B,), count (B,))`` per bin.

    Bins split ``[0, 1]`` into ``num_bins`` equal intervals ``(lo, hi]`` of the top
    probability; empty bins have confidence and accuracy 0.
    """
    _check(probs, labels)
    if num_bins < 1:
        raise ValueError(f"num_bins must be >= 1, got {num_bins}")
    conf, pred = probs.max(-1)
    correct = (pred == labels).to(probs.dtype)
    bins = (torch.ceil(conf * num_bins).long() - 1).clamp(0, num_bins - 1)
    count = torch.bincount(bins, minlength=num_bins).to(probs.dtype)
    safe = count.clamp_min(1)
    conf_sum = torch.bincount(bins, weights=conf, minlength=num_bins)
    acc_sum = torch.bincount(bins, weights=correct, minlength=num_bins)
    return conf_sum / safe, acc_sum / safe, count


def expected_calibration_error(probs: torch.Tensor, labels: torch.Tensor,
                               num_bins: int = 15) -> float:
    """ECE ``= sum_b (n_b / n) |acc_b - conf_b|`` (Guo et al. 2017), equal-width bins.

    Args:
        probs: ``(n, K)`` predictive probabilities; labels: ``(n,)``.
    """
    conf, acc, count = reliability(probs, labels, num_bins)
    return float((count / count.sum() * (acc - conf).abs()).sum())


def classification_metrics(log_probs: torch.Tensor, labels: torch.Tensor,
                           num_bins: int = 15) -> dict:
    """Accuracy, mean negative log-likelihood and ECE of predictive log-probs ``(n, K)``."""
    _check(log_probs, labels)
    probs = log_probs.exp()
    return {
        "accuracy": float((log_probs.argmax(-1) == labels).double().mean()),
        "nll": float(-log_probs.gather(1, labels[:, None]).mean()),
        "ece": expected_calibration_error(probs, labels, num_bins),
    }


__all__ = ["predictive_log_probs", "ensemble_log_probs", "reliability",
           "expected_calibration_error", "classification_metrics"]
