"""Small fixtures the checkers share: seeded float64 tensors and a Gaussian target."""

from __future__ import annotations

import torch

F64 = torch.float64
EXACT = "float64 round-off of an independent formula"


def randn(*shape, seed: int = 0, dtype=F64) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(*shape, generator=g, dtype=dtype)


def rand(*shape, seed: int = 0, dtype=F64) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.rand(*shape, generator=g, dtype=dtype)


class DiagGaussian:
    """N(mean, diag(var)) with ``log_prob`` and ``grad_log_prob`` on ``(chains, dim)``."""

    def __init__(self, mean: torch.Tensor, var: torch.Tensor):
        self.mean, self.var = mean, var

    def log_prob(self, x):
        return -0.5 * (((x - self.mean) ** 2) / self.var).sum(-1)

    def grad_log_prob(self, x):
        return -(x - self.mean) / self.var

    def both(self, x):
        return self.log_prob(x), self.grad_log_prob(x)


def leapfrog_reference(x, p, target: DiagGaussian, h: float, n: int, inv_mass=None):
    """Kick(h/2)-drift(h)-kick(h/2) repeated ``n`` times, written out step by step."""
    m = torch.ones_like(x) if inv_mass is None else inv_mass
    for _ in range(n):
        p = p + 0.5 * h * target.grad_log_prob(x)
        x = x + h * m * p
        p = p + 0.5 * h * target.grad_log_prob(x)
    return x, p


# The integration tier's runs print one JSON line: each is a short script for a
# fresh interpreter in which the student's copies shadow the library.
GAUSS_1D = '''
import json, math, torch
from diffusion_course.samplers import sample
class Std:
    def log_prob(self, x): return -0.5 * (x * x).sum(-1)
    def grad_log_prob(self, x): return -x
def last_draw_moments(kernel, chains=2000, steps=300, seed=0):
    x0 = torch.zeros(chains, 1, dtype=torch.float64)
    r = sample(kernel, Std(), x0, num_samples=1, warmup=steps, adapt=None, seed=seed)
    z = r.samples[-1, :, 0]
    return {"mean": z.mean().item(), "var": z.var().item(), "n": chains}
'''


def furnace_scene(max_depth: int) -> str:
    """Script lines that build ``scene``: a white furnace (albedo 0.5, Le = 1) around the camera.

    Its radiance is ``(1 - 0.5 ** max_depth) / 0.5`` along every ray, for a
    renderer's integration check in ``ctx.overlaid``.
    """
    return f'''
import json, torch
from diffusion_course.render.film import get_integrator
from diffusion_course.render.loader import scene_from_dict
scene = scene_from_dict({{
    "camera": {{"position": [0.1, -0.2, 0.05], "target": [1, 0.3, 0.2], "fov": 70, "resolution": [8, 8]}},
    "materials": {{"m": {{"type": "diffuse", "reflectance": 0.5}}}},
    "shapes": [{{"type": "sphere", "center": [0, 0, 0], "radius": 1.0, "material": "m",
                "flip": True, "emission": 1.0}}],
    "render": {{"max_depth": {max_depth}, "rr_depth": 3}}}})
'''
