"""The one training loop, its configs, checkpoints and command-line entry points.

    from diffusion_course.train import load_config, train
    result = train(load_config("configs/vae_digits.yaml", ["train.steps=100"]))

A model plugs in by offering ``Class.Config``, ``Class.from_config(cfg,
data_shape)``, ``loss(batch)``, ``evaluate(batch) -> dict[str, float]`` and
``sample(n, generator=None)``; see ``diffusion_course.models.registry``.
``evaluate`` and ``sample`` are called under ``torch.no_grad()`` in eval mode;
a model whose sampler needs input gradients (an EBM's Langevin chain) takes
them inside a local ``torch.enable_grad()``, as the samplers do. Randomness
inside ``loss`` may use the global generator: the loop seeds it per step.
"""

from diffusion_course.errors import CheckpointError, DivergenceError
from diffusion_course.train.checkpoint import load_checkpoint, load_latest, save_checkpoint
from diffusion_course.train.config import RunConfig, TrainConfig, build_config, load_config, to_dict
from diffusion_course.train.loop import (
    LossOutOfBandError,
    NonFiniteLossError,
    TrainResult,
    evaluate_model,
    train,
)

__all__ = [
    "RunConfig",
    "TrainConfig",
    "build_config",
    "load_config",
    "to_dict",
    "train",
    "TrainResult",
    "DivergenceError",
    "NonFiniteLossError",
    "LossOutOfBandError",
    "CheckpointError",
    "evaluate_model",
    "load_checkpoint",
    "load_latest",
    "save_checkpoint",
]
