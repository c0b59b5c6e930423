"""Small trained models shipped with the package, so a reader sees trained models in seconds.

Each model ``NAME`` is two files beside this one: ``NAME.pt``, a slim checkpoint
(resolved config, data shape, weights; the format ``train.sample.load_trained``
reads) and ``NAME.json``, how it was made (config, seed, steps, training seconds,
the machine's load) with its recorded held-out metric and the training log.
``scripts/pretrain.py`` makes them again. ``metric(name, model)`` recomputes the
recorded metric the same way (same data, same seed), so a test can check that a
loaded model is the one that was recorded.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

__all__ = ["PRETRAINED", "names", "resolve", "path", "load", "info", "metric", "metric_se"]

HERE = Path(__file__).resolve().parent

# name -> (held-out metric key, how it is computed)
PRETRAINED: dict[str, tuple[str, str]] = {
    "vae_digits": ("elbo", "test ELBO (nats per image), binarized digits test set, seed 0"),
    "hvae_digits": ("elbo", "test ELBO (nats per image), binarized digits test set, seed 0"),
    "ddpm_digits": ("bpd", "test bits per dimension (ELBO, 17 levels), digits test set, seed 0"),
    "vdm_digits": ("bpd", "test bits per dimension (continuous-time ELBO, 17 levels), digits "
                   "test set, seed 0"),
    "ebm_toy2d": ("grid_kl", "KL(true || model) on a 100x100 grid over [-4, 4]^2"),
    "score_toy2d": ("dsm", "held-out denoising score-matching loss (weighting sigma^2) per "
                    "example, eight-Gaussians test set, seed 0"),
}


def names() -> list[str]:
    """Names of the models shipped in this build (those whose files are present)."""
    return [n for n in PRETRAINED if (HERE / f"{n}.pt").exists()]


def resolve(name: str) -> str:
    """The shipped model's full name: ``name`` itself, or the one shipped model whose name
    starts with ``name + "_"`` (``"vdm"`` -> ``"vdm_digits"``); ``ValueError`` naming the
    choices otherwise."""
    shipped = names()
    if name in shipped:
        return name
    short = [n for n in shipped if n.startswith(f"{name}_")]
    if len(short) == 1:
        return short[0]
    raise ValueError(f"pretrained: expected one of {shipped} (or a unique prefix before '_', "
                     f"such as {shipped[0].split('_')[0]!r}), got {name!r}" if shipped else
                     f"pretrained: no model is shipped in this build, got {name!r}")


def path(name: str) -> Path:
    """The checkpoint file of ``name`` (full or short, see ``resolve``)."""
    return HERE / f"{resolve(name)}.pt"


def info(name: str) -> dict:
    """How ``name`` was made and what it measured (its JSON file)."""
    return json.loads((HERE / f"{resolve(name)}.json").read_text())


def load(name: str, device: str = "cpu"):
    """``(model, resolved config dict)`` of the shipped model ``name``, in eval mode."""
    from ..train.sample import load_trained

    return load_trained(path(name), device)


def _held_out(cfg: dict) -> torch.Tensor:
    from ..data import DataConfig, load_dataset

    data = {k: v for k, v in cfg["data"].items()}
    _, test = load_dataset(DataConfig(**data))
    return test


@torch.no_grad()
def metric(name: str, model, cfg: dict, seed: int = 0) -> float:
    """Recompute ``name``'s recorded held-out metric for ``model``.

    Seeded (``evaluate_model``'s ``seed``), so the same weights give the same number; other
    seeds show the estimator's own spread (``info(name)["seed_spread"]``: the diffusion
    ELBO draws one time step per image, so its bits/dim move by tenths between seeds).
    """
    from ..train.loop import evaluate_model

    key = PRETRAINED[resolve(name)][0]
    return float(evaluate_model(model, _held_out(cfg), seed=seed)[key])


@torch.no_grad()
def metric_se(name: str, model, cfg: dict, seed: int = 0) -> float | None:
    """The standard error of ``metric(name, ...)`` over the held-out examples, where the
    model reports one (``evaluate`` giving the metric's mean square, as the diffusion
    models do for their one-sample ELBO); ``None`` otherwise."""
    from ..train.loop import evaluate_model

    key = PRETRAINED[resolve(name)][0]
    se = evaluate_model(model, _held_out(cfg), seed=seed).get(f"{key}_se")
    return None if se is None else float(se)
