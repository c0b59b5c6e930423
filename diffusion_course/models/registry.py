"""Model registry: config names map to ``"module:Class"`` strings, imported lazily.

``model.name`` in a run config is either a key of ``MODELS`` or a full
``"package.module:Class"`` path (a model of your own, no registration needed).
Importing this file imports no model, so ``dcourse train`` pays only for the
model it trains, and a model whose module is not written yet gives a clear
error instead of breaking the others.

A registered class offers ``Class.Config`` (a dataclass) and
``Class.from_config(cfg, data_shape) -> Class``, and its instances offer
``loss(batch)``, ``evaluate(batch) -> dict[str, float]`` and
``sample(n, generator=None)`` (see ``diffusion_course.train``).
"""

from __future__ import annotations

import importlib

__all__ = ["MODELS", "resolve_model", "build_model"]

MODELS: dict[str, str] = {
    "vae": "diffusion_course.models.vae:VAE",
    "hvae": "diffusion_course.models.hvae:HierarchicalVAE",
    "ddpm": "diffusion_course.models.diffusion:DDPM",
    "vdm": "diffusion_course.models.diffusion:VDM",
    "ebm": "diffusion_course.models.ebm:EnergyModel",
    "score": "diffusion_course.models.score:ScoreModel",
}


def resolve_model(name: str) -> type:
    """Return the model class for a registry key or a ``"module:Class"`` path.

    Raises ``KeyError`` for an unknown key and ``ImportError`` (with the
    module named) when the module cannot be imported.
    """
    target = MODELS.get(name, name)
    if ":" not in target:
        raise KeyError(f"unknown model {name!r}; known: {sorted(MODELS)} or 'module:Class'")
    module_name, _, class_name = target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as err:
        raise ImportError(f"model {name!r} lives in {module_name}, which cannot be imported "
                          f"({err})") from err
    if not hasattr(module, class_name):
        raise AttributeError(f"model {name!r}: {module_name} has no class {class_name}")
    cls = getattr(module, class_name)
    for attr in ("Config", "from_config"):
        if not hasattr(cls, attr):
            raise AttributeError(f"model {name!r}: {target} lacks {attr} (see models.registry)")
    return cls


def build_model(name: str, cfg, data_shape: tuple[int, ...]):
    """``resolve_model(name).from_config(cfg, data_shape)``."""
    return resolve_model(name).from_config(cfg, tuple(data_shape))
