"""Chains across processes: wall time of ``sample`` with 4,096 chains in 1 process and in 2.

The one-process run is the plain call (``distributed=False``) in a fresh
Python process; the two-process run is the same call with
``distributed=True`` under ``torchrun --nproc_per_node 2`` (gloo), each rank
with one thread. The time is rank 0's wall time around ``sample`` (warm-up,
sampling and the gather of the run onto rank 0), process start-up excluded.
The two are run alternately ``repeats`` times; the median of each and of
their ratios is reported with the min-max range. The kernels are the ones
``distributed=True`` accepts: HMC with a given number of leapfrog steps, and
MALA. This file is also the worker that the launcher runs.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
CASES = {  # name -> (target, kernel, warm-up, draws)
    "HMC L=5, logistic regression": ("logreg", "HMC", 3, 6),
    "MALA, logistic regression": ("logreg", "MALA", 25, 50),
    "HMC L=5, eight schools": ("eight_schools", "HMC", 50, 100),
}


def _case(name: str, chains: int):
    import torch

    from diffusion_course.samplers import HMC, MALA
    from diffusion_course.samplers import targets as T
    from diffusion_course.samplers.posteriordb import load_posterior

    target_name, kernel_name, warmup, draws = CASES[name]
    target = T.BayesianLogisticRegression.synthetic(1000, 25, seed=0) if target_name == "logreg" \
        else load_posterior("eight_schools-eight_schools_noncentered")
    kernel = HMC(step_size=0.05, num_leapfrog=5) if kernel_name == "HMC" else MALA(0.01)
    g = torch.Generator().manual_seed(3)
    x0 = 0.1 * torch.randn(chains, target.dim, generator=g, dtype=torch.float64)
    return kernel, target, x0, warmup, draws


def _worker(name: str, chains: int, distributed: bool, out: str) -> None:
    import torch

    from diffusion_course.samplers import sample

    torch.set_num_threads(1)
    kernel, target, x0, warmup, draws = _case(name, chains)
    start = time.perf_counter()
    res = sample(kernel, target, x0, draws, warmup=warmup, seed=1, distributed=distributed,
                 diagnose_run=False, store=False)
    seconds = time.perf_counter() - start
    if res is not None:  # rank 0, or the single process
        Path(out).write_text(json.dumps({"seconds": seconds, "grad_evals": res.grad_evals
                                         + res.warmup_grad_evals}))


def _launch(name: str, chains: int, processes: int, timeout: float) -> dict:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    with tempfile.TemporaryDirectory() as tmp:
        out = str(Path(tmp) / "out.json")
        me = [str(Path(__file__).resolve()), name, str(chains)]
        if processes == 1:
            cmd = [sys.executable] + me + ["0", out]
        else:
            torchrun = shutil.which("torchrun", path=str(Path(sys.executable).parent)) or "torchrun"
            cmd = [torchrun, "--standalone", "--nnodes=1", f"--nproc_per_node={processes}"] + me \
                + ["1", out]
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
        if proc.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} failed:\n{proc.stderr[-2000:]}")
        return json.loads(Path(out).read_text())


def run(cfg: dict) -> dict:
    """``cfg``: chains, repeats, cases (names of ``CASES``). Returns the JSON-ready record."""
    out = {"config": dict(cfg), "cases": {}}
    for name in cfg["cases"]:
        one, two = [], []
        for _ in range(cfg["repeats"]):
            one.append(_launch(name, cfg["chains"], 1, 1800)["seconds"])
            two.append(_launch(name, cfg["chains"], 2, 1800)["seconds"])
        ratio = np.array(one) / np.array(two)
        target, kernel, warmup, draws = CASES[name]
        out["cases"][name] = {"one_process_s": one, "two_processes_s": two,
                              "speedup_median": float(np.median(ratio)),
                              "speedup_range": [float(ratio.min()), float(ratio.max())],
                              "warmup": warmup, "samples": draws,
                              "load_after": os.getloadavg()[0] if hasattr(os, "getloadavg") else None}
    return out


__all__ = ["run", "CASES"]

if __name__ == "__main__":
    _worker(sys.argv[1], int(sys.argv[2]), sys.argv[3] == "1", sys.argv[4])
