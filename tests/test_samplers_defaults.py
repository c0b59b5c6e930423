"""HMC() with no arguments: its defaults sample well, and their lengths are recorded.

The failure these defaults exist to prevent: with a fixed h * L near a whole
period 2 pi sqrt(lambda) of the whitened target, every proposal comes back
near its start (acceptance ~0.98, ESS ~100 of 128,000 draws).
"""

import math

import torch
from mcse import z_scores
from sampler_runs import start_points

from diffusion_course.samplers import HMC, sample
from diffusion_course.samplers.diagnostics import ess
from diffusion_course.samplers.targets import Gaussian

Z = 4.5  # see test_samplers_kernels.py
DIAG6 = Gaussian(torch.zeros(6), torch.diag(torch.tensor([1.0, 2.0, 3.0, 0.5, 1.0, 4.0])))


def test_default_hmc_adapts_a_quarter_period_and_gets_the_moments():
    kernel = HMC()
    assert kernel.num_leapfrog is None and kernel.jitter == 0.5
    res = sample(kernel, DIAG6, start_points(32, 6, seed=1), 300, warmup=300, seed=2)
    rec = res.extra["trajectory"]
    assert res.num_leapfrog == rec["num_leapfrog"] == res.kernel.num_leapfrog
    # The rule: ceil((pi/2) sqrt(lambda_max) / h) steps.
    assert rec["num_leapfrog"] == math.ceil(0.5 * math.pi * math.sqrt(rec["whitened_scale"])
                                            / rec["step_size"])
    # No jittered length comes within 10% of a whole period of the widest direction.
    longest = (1 + kernel.jitter) * rec["step_size"] * rec["num_leapfrog"]
    assert longest < 0.9 * 2 * math.pi * math.sqrt(rec["whitened_scale"])
    zm, zv = z_scores(res.samples, DIAG6.mean, DIAG6.cov.diagonal())
    assert zm.abs().max() < Z and zv.abs().max() < Z, (zm, zv)
    assert ess(res.samples).min() > 0.5 * 300 * 32  # a quarter period decorrelates (ESS ~ N)


def test_a_hand_set_length_of_one_period_is_rescued_by_the_default_jitter():
    """On N(0, I) the leapfrog turns by acos(1 - h^2/2) per step, so L = 10 steps of
    h = 2 sin(pi/10) make exactly one period: without jitter each proposal lands
    back on its start (ESS of a frozen chain); with the default jitter the ESS is
    a sizeable fraction of the draws."""
    h = 2 * math.sin(math.pi / 10)

    def run(jitter):
        res = sample(HMC(step_size=h, num_leapfrog=10, jitter=jitter), Gaussian(torch.zeros(6), torch.eye(6)),
                     start_points(32, 6, seed=3), 300, seed=4, adapt=None)
        return ess(res.samples).min().item(), res
    locked, _ = run(0.0)
    free, res = run(HMC().jitter)
    assert res.num_leapfrog == 10  # a given length is kept as given
    assert locked < 0.02 * 300 * 32, locked
    assert free > 0.2 * 300 * 32, free
