"""NumPyro NUTS and Pyro NUTS on the benchmark's own targets, when installed.

Both libraries get the target's exact potential (``-log p``): NumPyro as a
JAX function written from the same data (the logistic regression's ``X, y``,
the Gaussian's precision), Pyro as a ``potential_fn`` that calls our torch
``log_prob``, so Pyro's time over ours is its bookkeeping alone. Both run in
float64, like our chains. Everything here is optional: ``available()`` says
what is installed and the benchmark skips the rest with a note.

Timing. NumPyro compiles on first use. Its compile time is measured by a
probe: a separate ``MCMC`` with one warm-up iteration and one draw (so the
figure is an upper bound: compilation plus two iterations). The real run is
then timed in three calls on one ``MCMC`` object: the warm-up (which compiles
again, for its own object), a first sampling call and a second, identical
sampling call from where the first ended. ESS and gradient counts come from
the second call, and its time is the sampling time, free of compilation.
Pyro runs one chain (its multi-chain mode forks processes, which a 2-core
machine cannot run in parallel) and is timed from its own per-iteration hook.
"""

from __future__ import annotations

import importlib.util
import os
import time

import numpy as np
import torch

from diffusion_course.samplers.diagnostics import ess, rhat
from diffusion_course.samplers.targets import BayesianLogisticRegression, Gaussian


def available() -> dict:
    """Which comparison libraries are importable: ``{"numpyro": bool, "pyro": bool}``."""
    has = lambda name: importlib.util.find_spec(name) is not None
    return {"numpyro": has("numpyro") and has("jax"), "pyro": has("pyro")}


def _summary(draws: np.ndarray, grads: int, seconds: float) -> dict:
    """draws: (num_samples, chains, dim) -> min bulk ESS, ESS/s, ESS/1000 grads, max R-hat."""
    e = float(np.min(ess(draws, "bulk")))
    return {"ess_bulk_min": e, "ess_per_s": e / seconds, "ess_per_1000_grads": 1000.0 * e / grads,
            "rhat_max": float(np.max(rhat(draws))), "grad_evals": int(grads), "sampling_time_s": seconds}


# ---------------------------------------------------------------------------
# NumPyro


def _jax_potential(target):
    import jax.numpy as jnp

    if isinstance(target, BayesianLogisticRegression):
        X, y = jnp.asarray(target.X.numpy()), jnp.asarray(target.y.numpy())
        inv_var = 1.0 / target.prior_scale ** 2

        def potential(w):
            logits = X @ w
            return -(jnp.sum(y * logits - jnp.logaddexp(0.0, logits)) - 0.5 * inv_var * w @ w)
        return potential
    if isinstance(target, Gaussian):
        mean, prec = jnp.asarray(target.mean.numpy()), jnp.asarray(target.precision.numpy())

        def potential(x):
            d = x - mean
            return 0.5 * d @ prec @ d
        return potential
    raise ValueError(f"no JAX potential for target {type(target).__name__}")


def run_numpyro(target, x0: torch.Tensor, num_samples: int, warmup: int, dense: bool,
                seed: int = 0) -> dict:
    """NumPyro NUTS with ``x0.shape[0]`` vectorized chains; see the module docstring for timing."""
    # One XLA thread, as torch gets one: the comparison is of samplers, not of thread pools.
    os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false "
                                       "intra_op_parallelism_threads=1")
    import jax
    jax.config.update("jax_enable_x64", True)
    import numpyro
    from numpyro.infer import MCMC, NUTS

    chains = x0.shape[0]
    potential = _jax_potential(target)
    init = jax.numpy.asarray(x0.detach().to(torch.float64).cpu().numpy())
    keys = jax.random.split(jax.random.PRNGKey(seed), 4)

    start = time.perf_counter()
    probe = MCMC(NUTS(potential_fn=potential, dense_mass=dense), num_warmup=1, num_samples=1,
                 num_chains=chains, chain_method="vectorized", progress_bar=False)
    probe.run(keys[3], init_params=init)
    jax.block_until_ready(probe.get_samples())
    compile_time = time.perf_counter() - start

    kernel = NUTS(potential_fn=potential, dense_mass=dense)
    mcmc = MCMC(kernel, num_warmup=warmup, num_samples=num_samples, num_chains=chains,
                chain_method="vectorized", progress_bar=False)

    start = time.perf_counter()
    mcmc.warmup(keys[0], init_params=init, extra_fields=("num_steps",), collect_warmup=True)
    warm_steps = int(np.asarray(mcmc.get_extra_fields()["num_steps"]).sum())
    warm_time = time.perf_counter() - start
    times = []
    for key in keys[1:3]:
        mcmc.post_warmup_state = mcmc.last_state
        start = time.perf_counter()
        mcmc.run(key, extra_fields=("num_steps",))
        jax.block_until_ready(mcmc.get_samples())
        times.append(time.perf_counter() - start)
    draws = np.array(mcmc.get_samples(group_by_chain=True)).transpose(1, 0, 2)  # (n, chains, dim)
    grads = int(np.asarray(mcmc.get_extra_fields()["num_steps"]).sum())
    out = _summary(draws, grads, times[1])
    out.update(version=numpyro.__version__, chains=chains, warmup_time_s=warm_time,
               warmup_grad_evals=warm_steps, compile_time_s=compile_time,
               first_sampling_call_s=times[0], mass="dense" if dense else "diag",
               mean=draws.reshape(-1, draws.shape[-1]).mean(0).tolist())
    return out


# ---------------------------------------------------------------------------
# Pyro


def run_pyro(target, x0: torch.Tensor, num_samples: int, warmup: int, dense: bool) -> dict:
    """Pyro NUTS, one chain from ``x0[0]``, on our torch ``log_prob``."""
    import pyro
    from pyro.infer import MCMC, NUTS

    calls = [0]
    marks: dict = {}

    def potential(params):
        calls[0] += 1
        return -target.log_prob(params["x"])

    def hook(kernel, params, stage, i):
        if stage == "Sample" and "start" not in marks:
            marks.update(start=time.perf_counter(), calls=calls[0])

    pyro.set_rng_seed(0)
    kernel = NUTS(potential_fn=potential, full_mass=dense)
    mcmc = MCMC(kernel, num_samples=num_samples, warmup_steps=warmup,
                initial_params={"x": x0[0].detach().to(torch.float64).clone()},
                disable_progbar=True, hook_fn=hook)
    start = time.perf_counter()
    mcmc.run()
    end = time.perf_counter()
    draws = mcmc.get_samples()["x"].detach().numpy()[:, None, :]  # (n, 1, dim)
    # The hook fires after each iteration, so the first sampling draw's own cost
    # sits in the warm-up side of the split: negligible over num_samples draws.
    out = _summary(draws, calls[0] - marks["calls"], end - marks["start"])
    out.update(version=pyro.__version__, chains=1, warmup_time_s=marks["start"] - start,
               warmup_grad_evals=marks["calls"], mass="dense" if dense else "diag",
               time_per_grad_s=(end - marks["start"]) / max(calls[0] - marks["calls"], 1))
    return out


__all__ = ["available", "run_numpyro", "run_pyro"]
