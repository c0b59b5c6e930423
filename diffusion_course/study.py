"""Sampler studies: kernels, a target and a budget from YAML, error against time as a figure.

    dcourse sample-target --config configs/study_langevin_gaussian.yaml [--set KEY=VALUE ...]

A study config names one target with exact ground truth (``samplers.targets``),
one or more kernels and the budget every kernel gets::

    target:  {name: ill_conditioned_gaussian, dim: 10, condition_number: 100}
    kernels:
      - {name: ula, step_size: 0.005}
      - {name: mala, step_size: 0.01}
    chains: 32          # chains run side by side: a tensor dimension
    warmup: 500         # adaptive iterations (discarded)
    num_samples: 2000   # kept draws per chain
    adapt: auto         # step-size adaptation during warm-up: auto or none
    metric: mean_error  # mean_error (standardized, max over dims) or cov_error
    seed: 0
    out_dir: runs/study_langevin_gaussian

It writes ``<out_dir>/error_vs_time.png`` (log-log: the metric of growing
prefixes of the draws against the wall time at which they existed,
``metrics.error_curve``) and ``study.json`` (curves, acceptance, divergences,
gradient counts). Every name is validated with the key it came from.
"""

from __future__ import annotations

import dataclasses
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from diffusion_course.errors import did_you_mean, read_yaml, unknown_key

__all__ = ["StudyConfig", "KERNELS", "TARGETS", "METRICS", "build_study", "run_study", "main"]

# Names map to constructors only here, at the entry point.
KERNELS = {"mh": "RandomWalkMH", "ula": "ULA", "mala": "MALA", "hmc": "HMC"}
TARGETS = {"gaussian": "standard", "ill_conditioned_gaussian": "IllConditionedGaussian",
           "funnel": "NealsFunnel", "rosenbrock": "Rosenbrock"}
METRICS = ("mean_error", "cov_error")


@dataclass
class StudyConfig:
    """A sampler study (see the module docstring for each key)."""

    target: dict = field(default_factory=lambda: {"name": "gaussian", "dim": 2})
    kernels: list = field(default_factory=lambda: [{"name": "mala", "step_size": 0.5}])
    chains: int = 32
    warmup: int = 500
    num_samples: int = 2000
    adapt: str = "auto"
    metric: str = "mean_error"
    seed: int = 0
    out_dir: str = "runs/study"

    def __post_init__(self) -> None:
        for name in ("chains", "num_samples"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        if isinstance(self.warmup, bool) or not isinstance(self.warmup, int) or self.warmup < 0:
            raise ValueError(f"warmup must be an integer >= 0, got {self.warmup!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise ValueError(f"seed must be an integer, got {self.seed!r}")
        if self.adapt not in ("auto", "none"):
            raise ValueError(f"adapt must be auto or none, got {self.adapt!r}")
        if self.metric not in METRICS:
            raise ValueError(f"metric must be one of {', '.join(METRICS)}, got {self.metric!r}"
                             + did_you_mean(str(self.metric), METRICS))
        if not isinstance(self.target, dict) or "name" not in self.target:
            raise ValueError("target must be a mapping with a name, e.g. {name: funnel, dim: 10}")
        if not isinstance(self.kernels, list) or not self.kernels or not all(
                isinstance(k, dict) and "name" in k for k in self.kernels):
            raise ValueError("kernels must be a non-empty list of mappings with a name, "
                             "e.g. [{name: mala, step_size: 0.1}]")
        if not isinstance(self.out_dir, str):
            raise ValueError(f"out_dir must be a string, got {self.out_dir!r}")


def _named(where: str, spec: dict, table: dict, what: str) -> tuple[str, dict]:
    spec = dict(spec)
    name = spec.pop("name")
    if name not in table:
        raise ValueError(f"{where}.name: unknown {what} {name!r}{did_you_mean(str(name), table)} "
                         f"(known: {', '.join(table)})")
    return name, spec


def _construct(where: str, cls, params: dict):
    import inspect

    known = [p for p in inspect.signature(cls).parameters if p not in ("self",)]
    for key in params:
        if key not in known:
            raise unknown_key(where, key, known)
    try:
        return cls(**params)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{where}: {err}") from None


def build_study(cfg: StudyConfig):
    """``(target, [(label, kernel)], error_fn)`` for a validated config."""
    import torch

    from diffusion_course import metrics, samplers
    from diffusion_course.samplers import targets

    tname, tparams = _named("target", cfg.target, TARGETS, "target")
    if tname == "gaussian":
        dim = tparams.pop("dim", 2)
        if tparams:
            raise unknown_key("target", next(iter(tparams)), ["dim"])
        if isinstance(dim, bool) or not isinstance(dim, int) or dim < 1:
            raise ValueError(f"target.dim must be an integer >= 1, got {dim!r}")
        target = targets.Gaussian(torch.zeros(dim, dtype=torch.float64),
                                  torch.eye(dim, dtype=torch.float64))
    else:
        target = _construct("target", getattr(targets, TARGETS[tname]), tparams)
    kernels = []
    for i, spec in enumerate(cfg.kernels):
        kname, kparams = _named(f"kernels[{i}]", spec, KERNELS, "kernel")
        kernel = _construct(f"kernels[{i}]", getattr(samplers, KERNELS[kname]), kparams)
        label = kname + "".join(f" {k}={v}" for k, v in kparams.items())
        kernels.append((label, kernel))
    if cfg.metric == "mean_error":
        def error_fn(d):
            return metrics.mean_error(d, target.mean, target.cov)
    else:
        def error_fn(d):
            return metrics.cov_error(d, target.cov)
    return target, kernels, error_fn


def _scalar(value) -> float | None:
    try:
        return float(value)
    except (TypeError, ValueError, RuntimeError):  # a per-dimension tensor, or none
        return None


def run_study(cfg: StudyConfig, progress: bool = False) -> dict:
    """Run every kernel on the target with the same budget; write the figure and JSON."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import torch

    from diffusion_course.atomic import atomic_save_figure, atomic_write_json
    from diffusion_course.metrics import error_curve
    from diffusion_course.samplers import sample

    target, kernels, error_fn = build_study(cfg)
    dim = target.mean.numel()
    x0 = torch.randn(cfg.chains, dim, dtype=torch.float64,
                     generator=torch.Generator().manual_seed(cfg.seed))
    out = Path(cfg.out_dir)
    fig, ax = plt.subplots(figsize=(5.5, 4))
    report: dict[str, Any] = {"config": dataclasses.asdict(cfg), "runs": {}}
    for label, kernel in kernels:
        res = sample(kernel, target, x0, cfg.num_samples, warmup=cfg.warmup,
                     adapt="auto" if cfg.adapt == "auto" else None, seed=cfg.seed,
                     progress=progress)
        curve = error_curve(res.samples, res.timestamps, error_fn)
        ax.loglog(curve.time, curve.error, "o-", ms=3, label=label)
        report["runs"][label] = {
            "seconds": curve.time.tolist(), "num_samples": curve.num_samples.tolist(),
            cfg.metric: curve.error.tolist(), "final_error": float(curve.error[-1]),
            "accept_rate": float(res.accept_rate), "divergences": int(res.divergences),
            "grad_evals": int(res.grad_evals), "warmup_time": float(res.warmup_time),
            "step_size_after_warmup": _scalar(getattr(res.kernel, "step_size", None))}
        print(f"{label}: {cfg.metric} {curve.error[-1]:.3g} after {curve.time[-1]:.2f} s "
              f"(accept {float(res.accept_rate):.2f}, {int(res.divergences)} divergences)")
    ax.set_xlabel("wall-clock time after warm-up (s)")
    ax.set_ylabel(cfg.metric.replace("_", " "))
    ax.set_title(f"{cfg.target['name']}: {cfg.chains} chains")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    atomic_save_figure(fig, out / "error_vs_time.png", dpi=110)
    atomic_write_json(out / "study.json", report)
    return report


def _study(argv: list[str]) -> int:
    from diffusion_course.bayes.config import parse_overrides
    from diffusion_course.cli import command_parser

    parser = command_parser("dcourse sample-target", __doc__)
    parser.add_argument("--config", required=True, help="configs/study_*.yaml")
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                        help="override top-level keys, e.g. --set num_samples=500 chains=8")
    parser.add_argument("--progress", action="store_true", help="show a progress bar")
    args = parser.parse_args(argv)
    values = read_yaml(args.config, "config file")
    values.update(parse_overrides(args.set))
    known = [f.name for f in dataclasses.fields(StudyConfig)]
    for key in values:
        if key not in known:
            raise unknown_key("", key, known)
    cfg = StudyConfig(**values)
    run_study(cfg, progress=args.progress)
    print(f"wrote {Path(cfg.out_dir) / 'error_vs_time.png'} and study.json")
    return 0


def main(argv: list[str] | None = None) -> int:
    """``dcourse sample-target``: the exit code."""
    from diffusion_course.cli import run_command

    return run_command("dcourse sample-target", _study, sys.argv[1:] if argv is None else argv)
