"""Chains across processes: ``sample(..., distributed=True)`` under ``torchrun`` (gloo).

Two processes holding 3 + 2 of 5 chains must give the same run, bit for bit, as
one process holding all 5: the same draws, adapted step size and inverse mass
(random-walk MH, MALA, HMC with a diagonal metric, and ULA).
Exact equality is the property (the kernels draw the noise of all chains and
keep their rows; warm-up pools over all chains), so no tolerance is involved.
The target is elementwise (a diagonal Gaussian), so a chain's arithmetic does
not depend on how many chains share its tensors.

This file is also the worker script torchrun runs (``python -m`` style, below).
"""

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parent.parent
CHAINS, DIM, WARMUP, SAMPLES = 5, 3, 120, 40
KERNELS = ("RandomWalkMH", "MALA", "HMC", "ULA")
# the workers inherit DC_SEED_OFFSET, so both sides of the comparison shift alike
SEED = 5 + int(os.environ.get("DC_SEED_OFFSET", "0"))


class DiagonalGaussian:
    """N(mu, diag(sd^2)), written elementwise."""

    def __init__(self, fail_after=None):
        self.mu = torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64)
        self.sd = torch.tensor([0.5, 2.0, 1.0], dtype=torch.float64)
        self.calls, self.fail_after = 0, fail_after

    def log_prob(self, x):
        self.calls += 1
        if self.fail_after is not None and self.calls > self.fail_after:
            raise ValueError("planted failure on rank 1")
        return -0.5 * (((x - self.mu) / self.sd) ** 2).sum(-1)

    def grad_log_prob(self, x):
        return -(x - self.mu) / self.sd ** 2


def _kernel(name):
    from diffusion_course.samplers import HMC, MALA, ULA, RandomWalkMH
    return {"RandomWalkMH": lambda: RandomWalkMH(scale=0.5), "MALA": lambda: MALA(step_size=0.2),
            "HMC": lambda: HMC(step_size=0.2, num_leapfrog=5),
            "ULA": lambda: ULA(step_size=0.05)}[name]()


def _x0():
    g = torch.Generator().manual_seed(11 + SEED)
    return 3.0 * torch.randn(CHAINS, DIM, generator=g, dtype=torch.float64)


def _run(name, distributed, target=None):
    from diffusion_course.samplers import sample
    return sample(_kernel(name), target or DiagonalGaussian(), _x0(), SAMPLES, warmup=WARMUP,
                  seed=SEED, distributed=distributed, diagnose_run=False)


def _record(result):
    return {"samples": result.samples, "step_size": torch.as_tensor(result.step_size),
            "inverse_mass": result.inverse_mass, "grad_evals": result.grad_evals,
            "ranks": result.extra["rank_timestamps"].shape[0] if "rank_timestamps" in result.extra
            else 1}


def _worker(mode, out):
    rank = int(os.environ["RANK"])
    if mode == "raise":
        _run("MALA", True, DiagonalGaussian(fail_after=30 if rank == 1 else None))
        return
    records = {name: _run(name, True) for name in KERNELS}
    if rank == 0:
        torch.save({k: _record(r) for k, r in records.items()}, out)
    else:
        assert all(r is None for r in records.values())


def _torchrun(tmp_path, mode, timeout):
    torchrun = shutil.which("torchrun", path=str(Path(sys.executable).parent)) or "torchrun"
    env = {**os.environ, "OMP_NUM_THREADS": "1",
           "PYTHONPATH": os.pathsep.join([str(ROOT / "tests"), str(ROOT)])}
    out = tmp_path / "run.pt"
    cmd = [torchrun, "--standalone", "--nnodes=1", "--nproc_per_node=2",
           str(Path(__file__)), mode, str(out)]
    start = time.perf_counter()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
    return proc, out, time.perf_counter() - start


needs_torchrun = pytest.mark.skipif(
    shutil.which("torchrun", path=str(Path(sys.executable).parent)) is None
    and shutil.which("torchrun") is None, reason="torchrun not installed")


@needs_torchrun
def test_two_processes_equal_one_bit_for_bit(tmp_path):
    proc, out, _ = _torchrun(tmp_path, "run", timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    got = torch.load(out, weights_only=False)
    for name in KERNELS:
        want = _record(_run(name, False))
        assert got[name]["ranks"] == 2
        assert torch.equal(got[name]["samples"], want["samples"]), name
        assert torch.equal(got[name]["step_size"], want["step_size"]), name
        assert got[name]["grad_evals"] == want["grad_evals"], name
        if name == "HMC":  # the pooled diagonal mass matrix, from all chains' warm-up draws
            assert torch.equal(got[name]["inverse_mass"], want["inverse_mass"])


@needs_torchrun
def test_a_rank_that_raises_stops_all(tmp_path):
    proc, _, seconds = _torchrun(tmp_path, "raise", timeout=120)
    assert proc.returncode != 0
    assert "planted failure on rank 1" in proc.stderr + proc.stdout
    assert seconds < 60, seconds  # stopped, not left waiting on a collective's timeout


def test_unsupported_kernels_are_refused():
    from diffusion_course.samplers import HMC, NUTS, sample
    for kernel in (NUTS(), HMC()):  # NUTS's trees; HMC's adapted num_leapfrog
        with pytest.raises(ValueError, match="distributed=True"):
            sample(kernel, DiagonalGaussian(), _x0(), 2, distributed=True)


if __name__ == "__main__":
    _worker(sys.argv[1], sys.argv[2])
