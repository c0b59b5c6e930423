"""Worked problem 3: a Bayesian neural network on scikit-learn's digits.

A one-hidden-layer MLP (64 -> hidden -> 10) with an isotropic Gaussian prior
on every weight. Three runs on the same loss ``L~`` (minibatch estimate of the
full-data negative log posterior):

* SGD to the MAP estimate — one network (the prior acts as weight decay);
* SGLD and SGHMC — posterior samples kept after burn-in, every ``thin``
  steps, averaged in *probability* space (``predictive.py``).

They are compared on held-out accuracy, negative log-likelihood and expected
calibration error, with a reliability diagram, and test NLL against wall
time. The digits ship with scikit-learn: nothing is downloaded.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

from ..metrics import error_curve
from ..optim import SGHMC, SGLD, minibatch_loss
from .collect import collect
from .config import check_positive, check_positive_int
from .predictive import (
    classification_metrics,
    ensemble_log_probs,
    predictive_log_probs,
    reliability,
)
from .report import log_axes, plt, save_figure, write_json


@dataclass
class BNNConfig:
    """Problem 3's settings; learning rates are for the sum-scale loss ``L~``."""

    problem: str = "bnn"
    hidden: int = 50
    prior_std: float = 1.0
    batch_size: int = 64
    num_steps: int = 4000
    burn_in: int = 1000
    thin: int = 30
    sgd_lr: float = 5e-5
    sgld_lr: float = 1e-4
    sghmc_lr: float = 5e-6
    sghmc_friction: float = 0.1
    test_fraction: float = 0.2
    num_bins: int = 15
    seed: int = 0
    device: str = "cpu"

    def __post_init__(self):
        if self.problem != "bnn":
            raise ValueError(f"problem must be 'bnn', got {self.problem!r}")
        for name in ("hidden", "batch_size", "num_steps", "thin", "num_bins"):
            check_positive_int(name, getattr(self, name))
        check_positive_int("burn_in", self.burn_in, minimum=0)
        if self.burn_in + self.thin > self.num_steps:
            raise ValueError(f"burn_in + thin ({self.burn_in + self.thin}) must be <= num_steps "
                             f"({self.num_steps})")
        for name in ("prior_std", "sgd_lr", "sgld_lr", "sghmc_lr", "sghmc_friction"):
            check_positive(name, getattr(self, name))
        if not 0.0 < self.test_fraction < 1.0:
            raise ValueError(f"test_fraction must be in (0, 1), got {self.test_fraction}")


# ---------------------------------------------------------------------------
# Data, model, loss


def load_data(test_fraction: float = 0.2, seed: int = 0, device="cpu"):
    """Digits (8x8, 1797 images) scaled to [0, 1]; a stratified split.

    Returns ``(x_train (N, 64), y_train (N,), x_test, y_test)``, float32 / int64.
    """
    from sklearn.datasets import load_digits
    from sklearn.model_selection import train_test_split

    digits = load_digits()
    x_tr, x_te, y_tr, y_te = train_test_split(digits.data / 16.0, digits.target,
                                              test_size=test_fraction, random_state=seed,
                                              stratify=digits.target)
    f = lambda a: torch.as_tensor(a, dtype=torch.float32, device=device)
    g = lambda a: torch.as_tensor(a, dtype=torch.int64, device=device)
    return f(x_tr), g(y_tr), f(x_te), g(y_te)


def make_model(hidden: int, seed: int) -> torch.nn.Module:
    """``64 -> hidden -> 10`` MLP with ReLU, torch's default initialisation from ``seed``."""
    torch.manual_seed(seed)  # construction only: module init has no generator argument
    return torch.nn.Sequential(torch.nn.Linear(64, hidden), torch.nn.ReLU(),
                               torch.nn.Linear(hidden, 10))


def log_prior(model: torch.nn.Module, prior_std: float) -> torch.Tensor:
    """``sum_w log N(w; 0, prior_std^2)`` up to a constant."""
    return -sum((p * p).sum() for p in model.parameters()) / (2 * prior_std ** 2)


def loss_fn(model, x, y, batch_size: int, prior_std: float, generator):
    """``() -> L~`` on a fresh minibatch (drawn without replacement within a step)."""
    N = x.shape[0]

    def loss():
        idx = torch.randperm(N, generator=generator)[:batch_size].to(x.device)
        log_lik = -torch.nn.functional.cross_entropy(model(x[idx]), y[idx], reduction="none")
        return minibatch_loss(log_lik, log_prior(model, prior_std), N)

    return loss


# ---------------------------------------------------------------------------
# Runs


def _run(cfg, optimizer_cls, kwargs, data, time_budget_s=None, keep_all=False, progress=False):
    x_tr, y_tr, x_te, y_te = data
    model = make_model(cfg.hidden, cfg.seed).to(x_tr.device)
    g = torch.Generator().manual_seed(cfg.seed + 1)
    opt = optimizer_cls(model.parameters(), **kwargs)
    burn_in = 0 if keep_all else cfg.burn_in
    trace = collect(opt, loss_fn(model, x_tr, y_tr, cfg.batch_size, cfg.prior_std, g),
                    cfg.num_steps if time_budget_s is None else 10 ** 9, burn_in=burn_in,
                    thin=cfg.thin, time_budget_s=time_budget_s, progress=progress,
                    desc=optimizer_cls.__name__)
    names = [n for n, _ in model.named_parameters()]
    per_sample = ensemble_log_probs(model, trace.stacked(names), x_te)       # (S, n_test, 10)
    return trace, per_sample


def run(cfg: BNNConfig, out_dir: str | Path | None = None, progress: bool = False,
        prefix: str = "") -> dict:
    """SGD/MAP vs SGLD and SGHMC ensembles; SGD gets the samplers' wall time.

    Writes ``bnn.json``, ``bnn_reliability.png`` and ``bnn_nll_time.png``.
    ``prefix`` is prepended to every file name.
    """
    device = torch.device(cfg.device)
    data = load_data(cfg.test_fraction, cfg.seed, device)
    y_te = data[3]
    results, curves, final_log_probs = {}, {}, {}
    budget = None
    for label, cls, kwargs in (
            ("SGLD", SGLD, dict(lr=cfg.sgld_lr)),
            ("SGHMC", SGHMC, dict(lr=cfg.sghmc_lr, friction=cfg.sghmc_friction))):
        kwargs["generator"] = torch.Generator().manual_seed(cfg.seed + 2)
        start = time.perf_counter()
        trace, per_sample = _run(cfg, cls, kwargs, data, progress=progress)
        wall = time.perf_counter() - start
        budget = wall if budget is None else max(budget, wall)
        log_probs = predictive_log_probs(per_sample)
        final_log_probs[label] = log_probs
        results[label] = dict(classification_metrics(log_probs, y_te, cfg.num_bins),
                              num_samples=len(trace), steps=int(trace.steps[-1]),
                              wall_time_s=wall)
        ens = per_sample.unsqueeze(1)                                        # (S, 1, n, 10)
        curve = error_curve(ens.reshape(len(trace), 1, -1), trace.times, lambda d: _nll(
            d.reshape(d.shape[0], -1, 10), y_te), num_points=12, min_samples=1)
        curves[label + " ensemble"] = {"time": curve.time.tolist(), "error": curve.error.tolist()}
    # SGD to the MAP estimate, trained for the samplers' wall time (keeps every thin-th iterate).
    sgd_cfg = dict(lr=cfg.sgd_lr)
    start = time.perf_counter()
    trace, per_sample = _run(cfg, torch.optim.SGD, sgd_cfg, data, time_budget_s=budget,
                             keep_all=True, progress=progress)
    wall = time.perf_counter() - start
    final_log_probs["SGD (MAP)"] = per_sample[-1]
    results["SGD (MAP)"] = dict(classification_metrics(per_sample[-1], y_te, cfg.num_bins),
                                num_samples=1, steps=int(trace.steps[-1]), wall_time_s=wall)
    nll_iter = (-per_sample.gather(2, y_te[None, :, None].expand(len(trace), -1, 1))).mean((1, 2))
    curves["SGD iterate"] = {"time": trace.times.tolist(), "error": nll_iter.tolist()}
    result = {"config": asdict(cfg), "methods": results, "test_nll_curves": curves}
    if out_dir is not None:
        out = Path(out_dir)
        write_json(out / f"{prefix}bnn.json", result)
        _plot_reliability(final_log_probs, y_te, cfg.num_bins, out / f"{prefix}bnn_reliability.png")
        _plot_curves(curves, out / f"{prefix}bnn_nll_time.png")
    return result


def _nll(per_sample: torch.Tensor, labels: torch.Tensor) -> float:
    """Test NLL of the probability average of ``per_sample (S, n, K)`` log-probs."""
    log_probs = predictive_log_probs(per_sample)
    return float(-log_probs.gather(1, labels[:, None]).mean())


def _plot_reliability(log_probs: dict, labels, num_bins, path):
    fig, axes = plt.subplots(1, len(log_probs), figsize=(3.3 * len(log_probs), 3.3), sharey=True)
    edges = torch.linspace(0, 1, num_bins + 1)
    for ax, (label, lp) in zip(axes, log_probs.items()):
        conf, acc, count = reliability(lp.exp().cpu(), labels.cpu(), num_bins)
        keep = count > 0
        ax.bar(edges[:-1][keep], acc[keep], width=1 / num_bins, align="edge", alpha=0.7,
               edgecolor="k", label="accuracy")
        ax.plot([0, 1], [0, 1], "r--", lw=1, label="perfect calibration")
        m = classification_metrics(lp.cpu(), labels.cpu(), num_bins)
        ax.set_title(f"{label}\nacc {m['accuracy']:.3f}  NLL {m['nll']:.3f}  ECE {m['ece']:.3f}",
                     fontsize=8)
        ax.set_xlabel("confidence")
    axes[0].set_ylabel("accuracy in bin")
    axes[0].legend(fontsize=7, loc="upper left")
    return save_figure(fig, path)


def _plot_curves(curves, path):
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    for label, c in curves.items():
        ax.plot(c["time"], c["error"], marker=".", label=label)
    log_axes(ax)
    ax.set_xlabel("wall-clock time (s)")
    ax.set_ylabel("test negative log-likelihood")
    ax.set_title("Digits BNN: test NLL against time")
    ax.legend()
    ax.grid(alpha=0.3, which="both")
    return save_figure(fig, path)


__all__ = ["BNNConfig", "load_data", "make_model", "log_prior", "loss_fn", "run"]
