"""NumPyro NUTS, BlackJAX ChEES-HMC and Pyro NUTS on the benchmark's own targets, when installed.

Every library gets the target's exact potential (``-log p``): NumPyro and
BlackJAX as a JAX function written from the same data (the logistic
regression's ``X, y``, the Gaussian's precision, the eight schools' and
kidiq's data in the same unconstrained coordinates as ours), Pyro as a
``potential_fn`` that calls our torch ``log_prob``, so Pyro's time over ours
is its bookkeeping alone. All run in float64, like our chains, on the CPU
with one XLA thread. Everything here is optional: ``available()`` says what
is installed and the benchmark skips the rest with a note.

Timing. NumPyro and BlackJAX compile on first use. A run is timed as a user
meets it: the warm-up call (which compiles its loop), then a sampling call
(which compiles the sampling loop); "whole run" is the sum of the two.
NumPyro's sampling phase is that one call, its compilation included (a
second call would double the longest runs of the benchmark); its compile
time alone is measured by a probe (a separate ``MCMC`` with one warm-up
iteration and one draw: an upper bound), reported beside. BlackJAX's
sampling loop is cheap, so a second, identical call from where the first
ended gives its sampling phase free of compilation.

Gradients. NumPyro's ``num_steps`` is each chain's own number of leapfrog
steps; its vectorized chains run one batched tree, so the work it really
does per iteration is the deepest chain's count times the chains. Both are
reported ("own" and "batched"), as for our NUTS.
"""

from __future__ import annotations

import importlib.util
import os
import time

import numpy as np
import torch

from diffusion_course.samplers.diagnostics import ess, rhat
from diffusion_course.samplers.posteriordb import EightSchoolsNoncentered, LinearRegressionPosterior
from diffusion_course.samplers.targets import BayesianLogisticRegression, Gaussian


def available() -> dict:
    """Which comparison libraries are importable: ``{"numpyro", "blackjax", "pyro"}`` -> bool."""
    has = lambda name: importlib.util.find_spec(name) is not None
    return {"numpyro": has("numpyro") and has("jax"),
            "blackjax": has("blackjax") and has("jax") and has("optax"), "pyro": has("pyro")}


def _summary(draws: np.ndarray, grads: int, seconds: float) -> dict:
    """draws: (num_samples, chains, dim) -> min bulk / tail ESS, ESS/s, ESS/1000 grads, max R-hat."""
    e = float(np.min(ess(draws, "bulk")))
    return {"ess_bulk_min": e, "ess_tail_min": float(np.min(ess(draws, "tail"))),
            "ess_per_s": e / seconds, "ess_per_1000_grads": 1000.0 * e / grads,
            "rhat_max": float(np.max(rhat(draws))), "grad_evals": int(grads), "time_s": seconds}


def _batched(num_steps: np.ndarray) -> int:
    """``(chains, iterations)`` own counts -> the batched work: deepest chain per iteration x chains."""
    return int(num_steps.max(0).sum()) * num_steps.shape[0]


def _jax_setup():
    # One XLA thread, as torch gets one: the comparison is of samplers, not of thread pools.
    os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false "
                                       "intra_op_parallelism_threads=1")
    import jax
    jax.config.update("jax_enable_x64", True)
    return jax


# ---------------------------------------------------------------------------
# The targets in JAX


def _jax_potential(target):
    """``-log p`` of one of the benchmark's targets as a JAX function of ``x: (dim,)``."""
    import jax.numpy as jnp
    from jax.nn import softplus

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
    if isinstance(target, EightSchoolsNoncentered):
        y, sigma = jnp.asarray(target.y.numpy()), jnp.asarray(target.sigma.numpy())

        def potential(x):  # (theta_trans, mu, log tau), tau ~ HalfCauchy(0, 5) with its Jacobian
            z, mu, l = x[:-2], x[-2], x[-1]
            theta = mu + jnp.exp(l) * z
            lp = (-0.5 * jnp.sum(((y - theta) / sigma) ** 2) - 0.5 * z @ z - mu ** 2 / 50.0
                  - softplus(2.0 * (l - jnp.log(5.0))) + l)
            return -lp
        return potential
    if isinstance(target, LinearRegressionPosterior) and target.weight_sd is None \
            and target.scale_prior[0] == "half_cauchy":  # kidiq: flat weights
        Z, y, scale = jnp.asarray(target.Z.numpy()), jnp.asarray(target.y.numpy()), target.scale_prior[1]

        def potential(x):  # (w, log sigma), sigma ~ HalfCauchy(0, scale) with its Jacobian
            w, l = x[:-1], x[-1]
            r = y - Z @ w
            lp = (-y.shape[0] * l - 0.5 * (r @ r) * jnp.exp(-2.0 * l)
                  - softplus(2.0 * (l - jnp.log(scale))) + l)
            return -lp
        return potential
    raise ValueError(f"no JAX potential for target {type(target).__name__}")


# ---------------------------------------------------------------------------
# NumPyro


def run_numpyro(target, x0: torch.Tensor, num_samples: int, warmup: int, dense: bool,
                seed: int = 0) -> dict:
    """NumPyro NUTS with ``x0.shape[0]`` vectorized chains; see the module docstring for timing."""
    jax = _jax_setup()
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
    steps = lambda: np.asarray(mcmc.get_extra_fields(group_by_chain=True)["num_steps"]).astype(np.int64)

    start = time.perf_counter()
    mcmc.warmup(keys[0], init_params=init, extra_fields=("num_steps",), collect_warmup=True)
    jax.block_until_ready(mcmc.last_state)
    warm_time = time.perf_counter() - start
    warm_steps = steps()
    mcmc.post_warmup_state = mcmc.last_state
    start = time.perf_counter()
    mcmc.run(keys[1], extra_fields=("num_steps",))
    jax.block_until_ready(mcmc.get_samples())
    time1 = time.perf_counter() - start
    draws = np.array(mcmc.get_samples(group_by_chain=True)).transpose(1, 0, 2)  # (n, chains, dim)
    steps1 = steps()
    sampling = _summary(draws, int(steps1.sum()), time1)
    whole = _summary(draws, int(warm_steps.sum() + steps1.sum()), warm_time + time1)
    return {"library": "numpyro", "version": numpyro.__version__, "algorithm": "NUTS", "chains": chains,
            "mass": "dense" if dense else "diag", "warmup": warmup, "samples": num_samples,
            "sampling": sampling, "whole": whole,
            "sampling_batched_grads": _batched(steps1),
            "whole_batched_grads": _batched(warm_steps) + _batched(steps1),
            "warmup_time_s": warm_time, "warmup_grad_evals": int(warm_steps.sum()),
            "compile_time_s": compile_time, "sampling_includes_compile": True,
            "mean_tree_steps": float(steps1.mean()),
            "mean": draws.reshape(-1, draws.shape[-1]).mean(0).tolist()}


# ---------------------------------------------------------------------------
# BlackJAX ChEES-HMC


def run_blackjax_chees(target, x0: torch.Tensor, num_samples: int, warmup: int, seed: int = 0,
                       learning_rate: float = 0.025) -> dict:
    """BlackJAX's ``chees_adaptation`` (diagonal metric) then jittered dynamic HMC, vectorized chains.

    Adam's rate is ours (``ChEESHMC.learning_rate``); the start step 0.1 as ours.
    Timed like NumPyro: warm-up call, then two identical sampling calls.
    """
    jax = _jax_setup()
    import blackjax
    import optax

    chains = x0.shape[0]
    potential = _jax_potential(target)
    logdensity = lambda x: -potential(x)
    init = jax.numpy.asarray(x0.detach().to(torch.float64).cpu().numpy())
    keys = jax.random.split(jax.random.PRNGKey(seed), 3)
    adaptation = blackjax.chees_adaptation(logdensity, chains, mass_matrix_estimation="diagonal")

    start = time.perf_counter()
    (states, params), info = adaptation.run(keys[0], init, 0.1, optax.adam(learning_rate), warmup)
    jax.block_until_ready(states)
    warm_time = time.perf_counter() - start
    warm_steps = np.asarray(info.info.num_integration_steps).astype(np.int64).T  # (chains, warmup)
    kernel = blackjax.dynamic_hmc(logdensity, **params)

    @jax.jit
    def sample_loop(states, key):
        def one(states, k):
            states, step_info = jax.vmap(kernel.step)(jax.random.split(k, chains), states)
            return states, (states.position, step_info.num_integration_steps)
        return jax.lax.scan(one, states, jax.random.split(key, num_samples))

    calls = []
    for key in keys[1:3]:
        start = time.perf_counter()
        states, (positions, steps) = sample_loop(states, key)
        jax.block_until_ready(positions)
        calls.append((np.asarray(positions), np.asarray(steps).astype(np.int64).T,
                      time.perf_counter() - start))
    (draws1, steps1, time1), (draws2, steps2, time2) = calls
    return {"library": "blackjax", "version": blackjax.__version__, "algorithm": "ChEES-HMC",
            "chains": chains, "mass": "diag", "warmup": warmup, "samples": num_samples,
            "sampling": _summary(draws2, int(steps2.sum()), time2),
            "whole": _summary(draws1, int(warm_steps.sum() + steps1.sum()), warm_time + time1),
            "sampling_batched_grads": _batched(steps2),
            "whole_batched_grads": _batched(warm_steps) + _batched(steps1),
            "warmup_time_s": warm_time, "warmup_grad_evals": int(warm_steps.sum()),
            "first_sampling_call_s": time1, "step_size": float(params["step_size"]),
            "mean_tree_steps": float(steps2.mean())}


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


__all__ = ["available", "run_numpyro", "run_blackjax_chees", "run_pyro"]
