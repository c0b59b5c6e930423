"""Generative models: VAE, hierarchical VAE, diffusion, energy-based, score models.

Models are imported lazily through ``diffusion_course.models.registry``
(``MODELS``, ``resolve_model``, ``build_model``); import a model's module
directly to use its class, e.g. ``from diffusion_course.models.vae import VAE``.
"""

from diffusion_course.models.registry import MODELS, build_model, resolve_model

__all__ = ["MODELS", "build_model", "resolve_model"]
