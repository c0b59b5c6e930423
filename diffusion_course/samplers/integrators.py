"""Integrators: Brownian motion, Euler–Maruyama for SDEs, and the leapfrog.

The course's continuous-time pictures (Brownian motion, Langevin diffusion,
the Ornstein–Uhlenbeck process, the forward noising SDE of score models) are
all ``euler_maruyama`` on some drift and diffusion; Hamiltonian Monte Carlo is
``leapfrog``. The kernels in this package call these same functions.

Everything is batched: ``x: (chains, dim)``.
"""

from __future__ import annotations

from typing import Callable

import torch

from .base import standard_normal

# ---------------------------------------------------------------------------
# Helpers


def _time_grid(times, x: torch.Tensor) -> torch.Tensor:
    t = torch.as_tensor(times, dtype=x.dtype, device=x.device).reshape(-1)
    if t.numel() < 2:
        raise ValueError(f"times must hold at least two points; got {t.numel()}")
    if not (t[1:] > t[:-1]).all():
        raise ValueError("times must be strictly increasing")
    return t


def _axpy(x, h, v):
    """``x + h * v`` as one fused op (h: a float or a ``(chains, 1)`` tensor).

    The leapfrog runs this twice per gradient; on cheap targets the saved
    temporaries are a measurable share of the step.
    """
    return torch.addcmul(x, h, v) if isinstance(h, torch.Tensor) else torch.add(x, v, alpha=h)


def _noise_like(x, generator):
    return standard_normal(x, generator)


# ---------------------------------------------------------------------------
# SDEs


def euler_maruyama_step(x, drift, diffusion, dt, noise):
    """One Euler–Maruyama step of dx = f dt + g dW: ``x + f dt + g sqrt(dt) noise``.

    Args:
        x, drift, noise: ``(chains, dim)``; diffusion: a float, ``(chains, 1)`` or
        ``(chains, dim)`` (diagonal); dt: float or ``(chains, 1)``.
    """
    ### BEGIN SOLUTION brownian.1
    return x + drift * dt + diffusion * dt ** 0.5 * noise
    ### END SOLUTION
    #: # TODO(brownian.1): drift times dt, plus g times a Gaussian increment of variance dt.
    #: raise NotImplementedError("brownian.1")


def euler_maruyama(x0: torch.Tensor, drift: Callable, diffusion, times, generator=None,
                   noise: torch.Tensor | None = None, keep_path: bool = True, callback=None):
    """Integrate dx = f(x, t) dt + g(x, t) dW on a given time grid.

    Args:
        x0: ``(chains, dim)`` initial points.
        drift: ``f(x, t) -> (chains, dim)``, with ``t`` a float.
        diffusion: a float, or ``g(x, t)`` returning a float, ``(chains, 1)`` or
            ``(chains, dim)`` (diagonal noise).
        times: ``(steps + 1,)`` increasing grid; ``x0`` sits at ``times[0]``.
        generator: source of the Gaussian increments (ignored if ``noise`` given).
        noise: optional ``(steps, chains, dim)`` standard-normal increments, for
            exact tests and common random numbers.
        keep_path: return the whole path ``(steps + 1, chains, dim)``; else only
            the final point ``(chains, dim)`` (memory O(chains * dim)).
        callback: optional ``callback({"step", "t", "x"})`` after every step.
    """
    if x0.dim() != 2:
        raise ValueError(f"x0 must have shape (chains, dim); got {tuple(x0.shape)}")
    t = _time_grid(times, x0)
    steps = t.numel() - 1
    if noise is not None and noise.shape != (steps,) + tuple(x0.shape):
        raise ValueError(f"noise must have shape {(steps,) + tuple(x0.shape)}; got {tuple(noise.shape)}")
    g_fn = diffusion if callable(diffusion) else (lambda x, s: diffusion)
    x, path = x0, [x0] if keep_path else None
    for k in range(steps):
        tk, dt = t[k].item(), (t[k + 1] - t[k]).item()
        xi = noise[k] if noise is not None else _noise_like(x, generator)
        x = euler_maruyama_step(x, drift(x, tk), g_fn(x, tk), dt, xi)
        if keep_path:
            path.append(x)
        if callback is not None:
            callback({"step": k, "t": t[k + 1].item(), "x": x})
    return torch.stack(path) if keep_path else x


def brownian_motion(x0: torch.Tensor, times, generator=None, scale: float = 1.0,
                    noise: torch.Tensor | None = None) -> torch.Tensor:
    """Paths of ``x0 + scale * W(t)``: ``(steps + 1, chains, dim)``.

    Exact at the grid points (Brownian increments are Gaussian), so this is
    Euler–Maruyama with zero drift, written through the same function.
    """
    ### BEGIN SOLUTION brownian.2
    zero = lambda x, s: torch.zeros_like(x)
    return euler_maruyama(x0, zero, scale, times, generator=generator, noise=noise)
    ### END SOLUTION
    #: # TODO(brownian.2): Brownian motion is euler_maruyama with which drift and diffusion?
    #: raise NotImplementedError("brownian.2")


# ---------------------------------------------------------------------------
# Hamiltonian dynamics


def leapfrog(x: torch.Tensor, p: torch.Tensor, grad_fn: Callable, step_size, num_steps: int,
             velocity: Callable = lambda p: p, grad=None, drift: Callable | None = None,
             score_fn: Callable | None = None):
    """Leapfrog (velocity Verlet) for H(x, p) = -log p(x) + K(p).

    Half kick, then ``num_steps - 1`` alternating drifts and full kicks, a
    drift and a final half kick — the merged form of ``num_steps`` steps of
    kick(h/2) drift(h) kick(h/2). Symplectic, reversible (with p -> -p) and
    second order.

    Args:
        x, p: ``(chains, dim)`` position and momentum.
        grad_fn: ``x -> (log_prob, score)`` with shapes ``(chains,)``, ``(chains, dim)``.
        step_size: float or ``(chains, 1)`` (one step size per chain).
        num_steps: number of leapfrog steps, >= 1.
        velocity: ``p -> dK/dp = M^{-1} p``, ``(chains, dim)``.
        grad: ``(log_prob, score)`` at ``x`` if already known (saves one evaluation).
        drift: optional ``(x, p) -> x + h * velocity(p)`` in one fused op (a
            metric's ``drift``); the same map, cheaper on small targets.
        score_fn: optional ``x -> score``, ``(chains, dim)``, for the interior
            points, whose log-density nobody reads; on targets with a separate
            gradient it skips that work. Default: ``grad_fn``'s score.
    Returns:
        ``(x, p, log_prob, score)`` at the end of the trajectory.
    """
    if num_steps < 1:
        raise ValueError(f"num_steps must be >= 1, got {num_steps}")
    lp, s = grad_fn(x) if grad is None else grad
    if score_fn is None:
        score_fn = lambda x: grad_fn(x)[1]
    ### BEGIN SOLUTION hmc.1
    half = 0.5 * step_size
    p = _axpy(p, half, s)  # p + (h/2) * score
    if drift is None:
        drift = lambda x, p: _axpy(x, step_size, velocity(p))  # x + h * M^{-1} p
    for _ in range(num_steps - 1):
        x = drift(x, p)
        p = _axpy(p, step_size, score_fn(x))  # two half kicks merged
    x = drift(x, p)
    lp, s = grad_fn(x)
    p = _axpy(p, half, s)
    ### END SOLUTION
    #: # TODO(hmc.1): half kick, alternate drifts and kicks, end with a half kick.
    #: raise NotImplementedError("hmc.1")
    return x, p, lp, s


__all__ = ["euler_maruyama_step", "euler_maruyama", "brownian_motion", "leapfrog"]


# ---------------------------------------------------------------------------
# ODE steps (the probability-flow ODE of score models)


def euler_step(x: torch.Tensor, velocity: torch.Tensor, dt):
    """One explicit Euler step of dx/dt = v: ``x + dt * v``.

    Args:
        x, velocity: ``(chains, ...)``; dt: float or broadcastable tensor (may be negative).
    """
    return x + dt * velocity


def heun_step(x: torch.Tensor, velocity: torch.Tensor, velocity_next: torch.Tensor, dt):
    """Heun's (trapezoidal) correction: ``x + dt/2 * (v(x) + v(x + dt v(x)))``.

    ``velocity_next`` is the velocity at the Euler point ``euler_step(x, velocity, dt)``
    at the end of the interval; second order.
    """
    return x + (0.5 * dt) * (velocity + velocity_next)


__all__ += ["euler_step", "heun_step"]
