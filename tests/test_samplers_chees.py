"""ChEES-HMC: moments within Monte Carlo error, and the adapted length where
the criterion puts it.

On N(0, I_d) the exact flow gives ||x_t||^2 - ||x_0||^2 = sin^2 t (|p|^2 - |x|^2)
+ sin 2t x.p, so ChEES(t) = d sin^2 t; averaged over the jitter t = 2uT,
u ~ U(0, 1), it is d (1/2 - sin(4T) / (8T)), maximal where tan 4T = 4T:
T* = 1.123. The leapfrog at the adapted h ~ 0.9 turns with frequency
acos(1 - h^2/2) / h ~ 1.04, so T* ~ 1.08 there.
"""


import pytest
import torch
from mcse import z_scores
from sampler_runs import start_points

from diffusion_course.samplers import sample
from diffusion_course.samplers.chees import ChEESHMC, halton
from diffusion_course.samplers.targets import Gaussian, GaussianMixture

Z = 4.5  # see test_samplers_kernels.py

CORR = Gaussian([1.0, -2.0], [[2.0, 0.9], [0.9, 1.0]])
MIX = GaussianMixture([[-1.0, 0.0], [1.0, 0.5]], [torch.eye(2) * 0.6, torch.eye(2) * 0.8], [0.3, 0.7])


def test_halton_points_are_the_van_der_corput_sequence():
    assert [halton(i) for i in range(1, 8)] == [0.5, 0.25, 0.75, 0.125, 0.625, 0.375, 0.875]


@pytest.mark.parametrize("target", [CORR, MIX], ids=["gaussian", "mixture"])
def test_chees_reproduces_known_moments(target):
    res = sample(ChEESHMC(), target, start_points(64, 2, seed=1) + target.mean, 300, warmup=300, seed=2)
    zm, zv = z_scores(res.samples, target.mean, target.cov.diagonal())
    assert zm.abs().max() < Z and zv.abs().max() < Z, (zm, zv)
    assert res.divergences == 0 and res.extra["trajectory"]["rule"] == "ChEES"


def test_adapted_length_is_near_the_chees_optimum_on_a_standard_gaussian():
    """T* ~ 1.08 (module docstring); over seeds the averaged T lands within 0.02 of
    1.10. [0.9, 1.35] allows for the ceil(t / h) rounding of the lengths. Started
    at 0.1, a flipped gradient drives T further down and an absent one leaves it."""
    target = Gaussian(torch.zeros(20), torch.eye(20))
    res = sample(ChEESHMC(trajectory_length=0.1), target, start_points(64, 20, seed=3), 20, warmup=400,
                 adapt={"mass": None}, seed=4)
    length = res.extra["trajectory"]["trajectory_length"]
    assert 0.9 < length < 1.35, length
