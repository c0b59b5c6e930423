"""Starting points and warning capture shared by the sampler tests."""

import warnings

import torch

from diffusion_course.samplers import sample
from diffusion_course.samplers.problems import SamplerWarning


def start_points(chains, dim, seed=0, scale=1.0, dtype=torch.float64):
    """``scale * N(0, I)`` starting points, ``(chains, dim)``, from their own seeded generator."""
    return scale * torch.randn(chains, dim, generator=torch.Generator().manual_seed(seed), dtype=dtype)


def sample_warned(*args, **kwargs):
    """``sample(*args, **kwargs)`` and the messages of the SamplerWarnings it raised."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = sample(*args, **kwargs)
    return res, [str(w.message) for w in caught if issubclass(w.category, SamplerWarning)]
