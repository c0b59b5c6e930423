"""Worked problem 2: Bayesian linear regression with a conjugate Gaussian prior.

    w ~ N(0, tau^-1 I),   y_i = x_i^T w + eps_i,   eps_i ~ N(0, sigma^2).

The posterior is Gaussian with precision ``A = tau I + X^T X / sigma^2`` and
mean ``A^-1 X^T y / sigma^2``: exact moments to measure SGLD against. Better
still, the constant-step SGLD chain is a linear recursion here, so its own
stationary covariance is known in closed form (``predicted_sgld_cov``): the
discretisation inflates it to ``A^-1 (I - eta A / 4)^-1`` and minibatch
gradient noise inflates it further. The worked problem shows both.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

from ..metrics import cov_error, error_curve, mean_error
from ..optim import SGLD, ConstantStep, PolynomialDecay, ScheduleLR, minibatch_loss
from .collect import collect
from .config import check_positive, check_positive_int
from .report import log_axes, plt, save_figure, write_json

# ---------------------------------------------------------------------------
# The model and its exact posterior


@dataclass(frozen=True)
class Regression:
    """Data and hyper-parameters: ``X (N, d)``, ``y (N,)``, noise ``sigma``, prior precision ``tau``."""

    X: torch.Tensor
    y: torch.Tensor
    sigma: float
    tau: float


def make_problem(num_data: int = 50, dim: int = 2, sigma: float = 1.0, tau: float = 1.0,
                 correlation: float = 0.6, seed: int = 0, dtype=torch.float64) -> Regression:
    """Correlated Gaussian features (so the posterior is correlated), weights from the prior."""
    g = torch.Generator().manual_seed(seed)
    mix = torch.full((dim, dim), correlation, dtype=dtype) + (1 - correlation) * torch.eye(dim, dtype=dtype)
    X = torch.randn(num_data, dim, generator=g, dtype=dtype) @ torch.linalg.cholesky(mix).T
    w = torch.randn(dim, generator=g, dtype=dtype) / math.sqrt(tau)
    y = X @ w + sigma * torch.randn(num_data, generator=g, dtype=dtype)
    return Regression(X, y, float(sigma), float(tau))


def log_likelihood(w: torch.Tensor, X: torch.Tensor, y: torch.Tensor, sigma: float) -> torch.Tensor:
    """``log N(y_i; x_i^T w, sigma^2)`` for ``w (chains, d)``, ``X (chains, n, d)``, ``y (chains, n)``
    -> ``(chains, n)``."""
    resid = y - (X @ w.unsqueeze(-1)).squeeze(-1)
    return -0.5 * resid * resid / sigma ** 2 - 0.5 * math.log(2 * math.pi * sigma ** 2)


def log_prior(w: torch.Tensor, tau: float) -> torch.Tensor:
    """``log N(w; 0, tau^-1 I)`` up to a constant, ``(chains, d)`` -> ``(chains,)``."""
    return -0.5 * tau * (w * w).sum(-1)


def exact_posterior(prob: Regression) -> tuple[torch.Tensor, torch.Tensor]:
    """``(mean (d,), cov (d, d))`` of the Gaussian posterior."""
    d = prob.X.shape[1]
    precision = prob.tau * torch.eye(d, dtype=prob.X.dtype) + prob.X.T @ prob.X / prob.sigma ** 2
    cov = torch.linalg.inv(precision)
    return cov @ prob.X.T @ prob.y / prob.sigma ** 2, 0.5 * (cov + cov.T)


def predicted_sgld_cov(prob: Regression, lr: float, batch_size: int | None) -> torch.Tensor:
    """Stationary covariance ``(d, d)`` of constant-step SGLD on this posterior.

    With ``B = I - (eta/2) A`` and minibatch gradient noise ``zeta`` (``batch_size``
    indices drawn with replacement; ``None`` means the full-batch gradient), the
    chain ``w' = w - (eta/2)(A w - c + zeta) + sqrt(eta) xi`` has mean ``A^-1 c``
    (exact) and covariance ``S`` solving

        S = B S B + eta I + (eta^2 / 4) E_S[Cov(zeta | w)],

    where ``Cov(zeta | w) = (N^2 / n) Cov_i[g_i(w)]``, ``g_i = x_i (x_i^T w - y_i) / sigma^2``,
    is quadratic in ``w``, so its expectation is linear in ``S``; the system is
    solved exactly as a ``d^2 x d^2`` linear system. Without minibatch noise it
    reduces to ``A^-1 (I - eta A / 4)^-1`` (ULA's ``1 / (1 - h/2)`` with ``h = eta/2``).
    """
    X, y, s2 = prob.X, prob.y, prob.sigma ** 2
    N, d = X.shape
    mean, post_cov = exact_posterior(prob)
    A = torch.linalg.inv(post_cov)
    B = torch.eye(d, dtype=X.dtype) - 0.5 * lr * A
    r_mean = X @ mean - y                                                    # (N,)
    H = X.T @ X

    def noise_cov(S: torch.Tensor, with_mean: bool) -> torch.Tensor:
        # E[Cov(zeta)] = (N/n) sum_i x_i x_i^T E[r_i^2] / s2^2 - (1/n) E[(Hw - b)(Hw - b)^T] / s2^2
        q = (X @ S * X).sum(-1) + (r_mean ** 2 if with_mean else 0.0)
        first = (X.T * q) @ X * (N / batch_size)
        hm = H @ mean - X.T @ y
        second = H @ S @ H + (torch.outer(hm, hm) if with_mean else 0.0)
        return (first - second / batch_size) / s2 ** 2

    def affine(S: torch.Tensor, with_mean: bool) -> torch.Tensor:
        out = B @ S @ B
        if batch_size is not None:
            out = out + 0.25 * lr * lr * noise_cov(S, with_mean)
        return out

    basis = torch.eye(d * d, dtype=X.dtype).reshape(d * d, d, d)
    linear = torch.stack([affine(E, False).reshape(-1) for E in basis], 1)   # (d^2, d^2)
    const = lr * torch.eye(d, dtype=X.dtype)
    if batch_size is not None:
        const = const + 0.25 * lr * lr * noise_cov(torch.zeros(d, d, dtype=X.dtype), True)
    S = torch.linalg.solve(torch.eye(d * d, dtype=X.dtype) - linear, const.reshape(-1))
    S = S.reshape(d, d)
    return 0.5 * (S + S.T)


# ---------------------------------------------------------------------------
# Sampling


def sgld_loss_fn(w: torch.Tensor, prob: Regression, batch_size: int | None, generator):
    """``() -> sum over chains of L~``; every chain draws its own batch, with replacement.

    ``batch_size=None`` uses the full data set (the exact gradient).
    """
    N = prob.X.shape[0]
    X, y = prob.X.to(w.device), prob.y.to(w.device)

    def loss():
        if batch_size is None:
            ll = log_likelihood(w, X.expand(w.shape[0], -1, -1), y.expand(w.shape[0], -1),
                                prob.sigma)
            return minibatch_loss(ll, log_prior(w, prob.tau), N).sum()
        idx = torch.randint(0, N, (w.shape[0], batch_size), generator=generator).to(w.device)
        ll = log_likelihood(w, X[idx], y[idx], prob.sigma)
        return minibatch_loss(ll, log_prior(w, prob.tau), N).sum()

    return loss


def run_chains(prob: Regression, chains: int, lr: float, num_steps: int, batch_size: int | None,
               seed: int = 0, burn_in: int = 0, thin: int = 1, lr_end: float | None = None,
               init: torch.Tensor | None = None, device: str = "cpu", progress: bool = False):
    """SGLD chains ``(chains, d)`` from the prior (or ``init``); returns ``(trace, final w)``.

    Constant ``lr`` unless ``lr_end`` is given (then the paper's polynomial decay).
    """
    g = torch.Generator().manual_seed(seed)
    d = prob.X.shape[1]
    if init is None:
        init = torch.randn(chains, d, generator=g, dtype=prob.X.dtype) / math.sqrt(prob.tau)
    w = torch.nn.Parameter(init.clone().to(device))
    opt = SGLD([w], lr=lr, generator=g)
    schedule = ConstantStep(lr) if lr_end is None else PolynomialDecay.from_range(lr, lr_end,
                                                                                 num_steps)
    trace = collect(opt, sgld_loss_fn(w, prob, batch_size, g), num_steps, burn_in=burn_in,
                    thin=thin, scheduler=ScheduleLR(opt, schedule), progress=progress,
                    desc=f"SGLD regression lr={lr:g}")
    return trace, w.detach()


@dataclass
class LinRegConfig:
    """Problem 2's settings: one run per constant step size, and one decaying run."""

    problem: str = "linreg"
    num_data: int = 50
    dim: int = 2
    sigma: float = 1.0
    tau: float = 1.0
    data_seed: int = 0
    seed: int = 0
    chains: int = 2000
    batch_size: int = 10
    num_steps: int = 2000
    burn_in: int = 200
    lrs: tuple[float, ...] = (0.001, 0.01, 0.03)
    decay_end: float = 0.0005
    device: str = "cpu"

    def __post_init__(self):
        if self.problem != "linreg":
            raise ValueError(f"problem must be 'linreg', got {self.problem!r}")
        for name in ("num_data", "dim", "chains", "batch_size", "num_steps"):
            check_positive_int(name, getattr(self, name))
        check_positive_int("burn_in", self.burn_in, minimum=0)
        for name in ("sigma", "tau", "decay_end"):
            check_positive(name, getattr(self, name))
        if not self.lrs:
            raise ValueError("lrs must list at least one step size")
        for lr in self.lrs:
            check_positive("lrs", lr)


def run(cfg: LinRegConfig, out_dir: str | Path | None = None, progress: bool = False,
        prefix: str = "") -> dict:
    """Mean and covariance error against steps and time; measured vs predicted inflation.

    Writes ``linreg.json`` and ``linreg_cov_error.png`` into ``out_dir`` when given.
    ``prefix`` is prepended to every file name.
    """
    prob = make_problem(cfg.num_data, cfg.dim, cfg.sigma, cfg.tau, seed=cfg.data_seed)
    mean, cov = exact_posterior(prob)
    runs = {}
    settings = [(lr, None) for lr in cfg.lrs] + [(max(cfg.lrs), cfg.decay_end)]
    for lr, lr_end in settings:
        label = f"constant lr={lr:g}" if lr_end is None else f"decay {lr:g} -> {lr_end:g}"
        trace, w = run_chains(prob, cfg.chains, lr, cfg.num_steps, cfg.batch_size, cfg.seed,
                              burn_in=cfg.burn_in, lr_end=lr_end, device=cfg.device,
                              progress=progress)
        draws = trace.samples[0].cpu()
        cov_curve = error_curve(draws, trace.times, lambda dr: cov_error(dr, cov),
                                num_points=15, min_samples=2)
        mean_curve = error_curve(draws, trace.times, lambda dr: mean_error(dr, mean, cov),
                                 num_points=15, min_samples=2)
        final = torch.cov(w.cpu().T)
        entry = {
            "steps": (cfg.burn_in + cov_curve.num_samples).tolist(),
            "time": cov_curve.time.tolist(),
            "cov_error": cov_curve.error.tolist(),
            "mean_error": mean_curve.error.tolist(),
            "final_cov": final.tolist(),
            "final_variance_ratio": (final.diagonal() / cov.diagonal()).tolist(),
        }
        if lr_end is None:
            for key, b in (("predicted_ratio_discretisation", None),
                           ("predicted_ratio_with_minibatch", cfg.batch_size)):
                entry[key] = (predicted_sgld_cov(prob, lr, b).diagonal() / cov.diagonal()).tolist()
        runs[label] = entry
    result = {"config": asdict(cfg), "exact_mean": mean.tolist(), "exact_cov": cov.tolist(),
              "runs": runs}
    if out_dir is not None:
        out = Path(out_dir)
        write_json(out / f"{prefix}linreg.json", result)
        _plot(runs, out / f"{prefix}linreg_cov_error.png")
    return result


def _plot(runs: dict, path):
    """Covariance error against steps and against time, mean error against time (log-log)."""
    fig, axes = plt.subplots(1, 3, figsize=(14, 3.8), gridspec_kw={"wspace": 0.3})
    panels = (("steps", "cov_error", "step", "relative covariance error"),
              ("time", "cov_error", "wall-clock time (s)", "relative covariance error"),
              ("time", "mean_error", "wall-clock time (s)", "mean error (posterior sds)"))
    for ax, (xkey, ykey, xlabel, ylabel) in zip(axes, panels):
        for label, r in runs.items():
            ax.plot(r[xkey], r[ykey], marker=".", label=label)
        log_axes(ax)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3, which="both")
    axes[0].legend(fontsize=7)
    fig.suptitle("Bayesian linear regression: SGLD draws (pooled after burn-in) vs the exact "
                 "posterior")
    return save_figure(fig, path)


__all__ = ["Regression", "make_problem", "log_likelihood", "log_prior", "exact_posterior",
           "predicted_sgld_cov", "sgld_loss_fn", "run_chains", "LinRegConfig", "run"]
