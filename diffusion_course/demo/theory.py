"""Report chapters of the course's theory part: Markov chains, SDEs, Brownian motion,
Langevin and Hamiltonian dynamics, Monte Carlo integration (course Sections 2-2.2).

Every picture is drawn from the sampler core's own kernels and integrators
(``samplers.MALA``, ``integrators.euler_maruyama``, ``brownian_motion``,
``leapfrog``); this file only sets up targets, measures and draws.
"""

from __future__ import annotations

import math

import torch

from ..metrics import density_grid, grid_total_variation, histogram_grid
from ..samplers import MALA, brownian_motion, euler_maruyama, leapfrog
from ..samplers.targets import Gaussian, GaussianMixture, log_prob_and_score, score
from .plotting import density_image, figure, fit_slope, log_ticks, not_converged
from .results import ChapterResult, Measure

__all__ = ["markov_chains", "sdes", "brownian", "langevin", "hamiltonian", "monte_carlo"]

RING_BOX = (-4.0, 4.0, -4.0, 4.0)


def _gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


# ---------------------------------------------------------------------------
# Markov chains (Fig. 2)


def markov_chains(ctx) -> ChapterResult:
    """Many MALA chains started near the origin grow toward the 8-mode ring."""
    target = GaussianMixture.ring()
    steps_at = ctx.size((0, 3, 15, 60), (0, 3, 15, 60, 300), (0, 3, 15, 60, 300, 1000))
    chains = ctx.size(512, 4096)
    g = _gen(0)
    kernel = MALA(step_size=0.05)  # acceptance about 0.9 on modes of sd 0.35
    numbers, snaps = [], {}
    with ctx.clock() as c:
        state = kernel.init(0.3 * torch.randn(chains, 2, generator=g, dtype=torch.float64), target)
        done = 0
        for steps in steps_at:
            for _ in range(steps - done):
                state, _ = kernel.step(state, target, g)
            done = steps
            snaps[steps] = state.x.clone()
    p = density_grid(target.log_prob, RING_BOX, 60, dtype=torch.float64)
    fig, axes = figure(len(steps_at) + 1, width=2.6, height=2.8)
    for ax, (steps, xs) in zip(axes, snaps.items()):
        h = histogram_grid(xs, RING_BOX, 60)
        tv = grid_total_variation(p, h, RING_BOX, 60)
        numbers.append(Measure(f"grid total variation after {steps} steps", tv))
        ax.imshow(h.T.numpy(), origin="lower", extent=RING_BOX, cmap="viridis")
        ax.set(title=f"step {steps}: TV {tv:.2f}", xlabel="x1", ylabel="x2")
    axes[-1].imshow(p.T.numpy(), origin="lower", extent=RING_BOX, cmap="viridis")
    axes[-1].set(title="target density", xlabel="x1", ylabel="x2")
    fig.suptitle(f"{chains} MALA chains (h = 0.05) growing from one start toward the 8-mode ring")
    numbers.append(Measure(f"{done} MALA steps of {chains} chains", done, "steps", c.seconds))
    return ChapterResult(
        text=["A Markov chain moves from state to state with a rule that looks only at the "
              "current state. Started anywhere, a chain whose rule leaves the target invariant "
              "forgets its start: the histogram of many chains run side by side (chains are a "
              "tensor dimension here, not a loop) drifts from the starting blob to the target.",
              "The grid total variation cannot reach zero: a histogram of finitely many chains "
              "has its own noise floor."],
        equation=["x_{t+1} ~ K(x_t, ·),   p K = p   (p is invariant under the transition kernel K)"],
        figures=[ctx.figure(fig, "chain_growth.png", "Fig. 2: histograms of the chains after "
                            "increasing numbers of steps, beside the target.")],
        numbers=numbers)


# ---------------------------------------------------------------------------
# SDEs: Euler–Maruyama on an Ornstein–Uhlenbeck process with a closed form


def sdes(ctx) -> ChapterResult:
    """Euler–Maruyama against the exact law of dx = -theta x dt + sigma dW."""
    theta, sigma, x0, T = 1.0, 1.0, 2.0, 2.0
    chains = ctx.size(4000, 40000, 200000)
    dts = [0.4, 0.2, 0.1, 0.05]
    exact_var = sigma ** 2 / (2 * theta) * (1 - math.exp(-2 * theta * T))
    drift = lambda x, t: -theta * x
    errors, numbers = [], []
    for k, dt in enumerate(dts):
        times = torch.linspace(0, T, round(T / dt) + 1, dtype=torch.float64)
        with ctx.clock() as c:
            xT = euler_maruyama(torch.full((chains, 1), x0, dtype=torch.float64), drift, sigma,
                                times, generator=_gen(k), keep_path=False)
        err = abs(xT.var().item() - exact_var)
        errors.append(err)
        numbers.append(Measure(f"|Var x_T - exact|, dt = {dt}", err, "", c.seconds))
    slope = fit_slope(dts, errors)
    # Monte Carlo error of a variance: sd ~ var * sqrt(2 / n).
    floor = exact_var * math.sqrt(2.0 / chains)
    numbers += [Measure("fitted order of the weak error (theory: 1)", slope),
                Measure("Monte Carlo noise floor of the variance", floor)]
    times = torch.linspace(0, T, 201, dtype=torch.float64)
    paths = euler_maruyama(torch.full((30, 1), x0, dtype=torch.float64), drift, sigma, times,
                           generator=_gen(9))
    fig, axes = figure(2, width=4.6, height=3.4)
    t = times.numpy()
    mean = x0 * torch.exp(-theta * times)
    sd = torch.sqrt(sigma ** 2 / (2 * theta) * (1 - torch.exp(-2 * theta * times)))
    axes[0].plot(t, paths[:, :, 0].numpy(), lw=0.6, color="tab:blue", alpha=0.6)
    axes[0].fill_between(t, (mean - 2 * sd).numpy(), (mean + 2 * sd).numpy(), color="tab:orange",
                         alpha=0.3, label="exact mean ± 2 sd")
    axes[0].set(xlabel="t", ylabel="x_t", title="30 Euler–Maruyama paths, dt = 0.01")
    axes[0].legend(fontsize=8)
    axes[1].loglog(dts, errors, "o-", label="measured")
    axes[1].loglog(dts, [errors[0] * d / dts[0] for d in dts], "k--", label="slope 1")
    axes[1].axhline(floor, color="gray", lw=0.8, label="Monte Carlo floor")
    axes[1].set(xlabel="time step dt", ylabel="|Var x_T - exact Var|",
                title=f"weak error, fitted order {slope:.2f}")
    log_ticks(axes[1], dts)
    axes[1].legend(fontsize=8)
    return ChapterResult(
        text=["A stochastic differential equation adds noise to an ordinary one: a drift moves "
              "the state, a diffusion term shakes it. The Ornstein–Uhlenbeck process has a "
              "Gaussian law at every time in closed form, so the error of the Euler–Maruyama "
              "scheme can be measured exactly: its bias in the variance shrinks in proportion "
              "to the step, until the Monte Carlo noise of the finite ensemble hides it."],
        equation=["dx_t = μ(x_t, t) dt + σ(x_t, t) dW_t",
                  "x_{n+1} = x_n + μ(x_n, t_n) Δt + σ √Δt ξ_n,   ξ_n ~ N(0, I)"],
        figures=[ctx.figure(fig, "ou_euler_maruyama.png",
                            f"Ornstein–Uhlenbeck dx = -x dt + dW from x_0 = 2: paths against the "
                            f"exact band, and the weak error at T = 2 over {chains} chains.")],
        numbers=numbers)


# ---------------------------------------------------------------------------
# Brownian motion, free and restricted to a set (Fig. 3)


class _NearSet:
    """A density concentrated on a set S: log p(x) = -dist(x, S)^2 / (2 eps^2). ``(chains, 2)``."""

    def __init__(self, dist, eps: float):
        self.dist, self.eps = dist, eps

    def log_prob(self, x):
        return -self.dist(x) ** 2 / (2 * self.eps ** 2)


def _sets():
    norm = lambda x, c=(0.0, 0.0): torch.linalg.vector_norm(x - torch.tensor(c, dtype=x.dtype), dim=-1)
    return {
        "(b) a curve (circle)": (lambda x: (norm(x) - 2.0).abs(), "curve"),
        "(c) a region (disk)": (lambda x: (norm(x, (1.0, 1.0)) - 1.2).clamp_min(0), "region"),
        "(d) two touching circles": (
            lambda x: torch.minimum((norm(x, (-1.0, 0.0)) - 1.0).abs(),
                                    (norm(x, (1.0, 0.0)) - 1.0).abs()), "curve"),
        "(e) a sine curve": (lambda x: (x[:, 1] - torch.sin(2 * x[:, 0])).abs(), "curve"),
    }


def brownian(ctx) -> ChapterResult:
    """Fig. 3: free Brownian motion, and the Langevin diffusion toward sets of small width."""
    eps, T = 0.1, ctx.size(1.0, 3.0)
    dt = 0.2 * eps ** 2  # explicit steps are stable for dt * curvature < 2; curvature is 1/eps^2
    times = torch.linspace(0, T, round(T / dt) + 1, dtype=torch.float64)
    chains = ctx.size(100, 400)
    start = torch.tensor([[0.0, -2.0]], dtype=torch.float64).expand(chains, 2).clone()
    fig, axes = figure(5, width=3.0, height=3.2)
    with ctx.clock() as c:
        free = brownian_motion(start, times, generator=_gen(1))
    numbers = [Measure(f"free endpoint variance per coordinate at t = {T:g} (exact {T:g})",
                       free[-1].var(0).mean().item(), "", c.seconds)]
    panels = [("(a) free Brownian motion", free, None, None)]
    for k, (title, (dist, kind)) in enumerate(_sets().items()):
        target = _NearSet(dist, eps)
        with ctx.clock() as c:
            path = euler_maruyama(start, lambda x, t, target=target: score(target, x), math.sqrt(2.0), times,
                                  generator=_gen(2 + k))
        near = (dist(path[-1]) < 3 * eps).double().mean().item()
        numbers.append(Measure(f"{title[4:]}: Langevin endpoints within 3 eps of the set", near, "fraction",
                               c.seconds))
        panels.append((title, path, dist, kind))
    grid = torch.stack(torch.meshgrid(torch.linspace(-3.5, 3.5, 200, dtype=torch.float64),
                                      torch.linspace(-3.5, 3.5, 200, dtype=torch.float64),
                                      indexing="xy"), -1).reshape(-1, 2)
    for ax, (title, path, dist, kind) in zip(axes, panels):
        if dist is not None:
            d = dist(grid).reshape(200, 200).numpy()
            if kind == "curve":
                ax.contour(d, levels=[0.02], extent=(-3.5, 3.5, -3.5, 3.5), colors="tab:blue",
                           linestyles="dashed")
            else:
                ax.contourf(d, levels=[-1, 1e-9], extent=(-3.5, 3.5, -3.5, 3.5), colors=["#9ecae1"])
        for j in range(4):
            ax.plot(path[:, j, 0].numpy(), path[:, j, 1].numpy(), lw=0.5, alpha=0.8)
        ax.scatter(path[-1, :, 0], path[-1, :, 1], s=3, color="black", alpha=0.5, zorder=3)
        ax.plot(0.0, -2.0, "o", color="red", ms=6, zorder=4)
        ax.set(xlim=(-3.5, 3.5), ylim=(-3.5, 3.5), aspect="equal", title=title, xlabel="x1",
               ylabel="x2")
    fig.suptitle(f"Brownian motion from the red dot, free and restricted (eps = {eps}, "
                 f"t = {T:g}, {chains} endpoints in black)")
    return ChapterResult(
        text=["Brownian motion is the random walk in the continuum limit: independent Gaussian "
              "increments whose variance grows with elapsed time. Adding a drift along the "
              "gradient of log p, with p concentrated on a set, keeps the walk near that set "
              "while it still wanders along it: the same Langevin diffusion that samples any "
              "target, here toward a curve or a region."],
        equation=["W_0 = x_0,   W_{t} - W_{s} ~ N(0, (t - s) I),   increments independent",
                  "restricted: dx = ∇ log p(x) dt + √2 dW,   log p(x) = -dist(x, S)² / (2 ε²)"],
        figures=[ctx.figure(fig, "brownian_sets.png",
                            "Fig. 3: (a) free Brownian paths; (b-e) the Langevin diffusion toward "
                            "a circle, a disk (blue region), two circles and a sine curve (dashed "
                            "blue).")],
        numbers=numbers)


# ---------------------------------------------------------------------------
# Langevin dynamics (Fig. 4a) and the bias of its discretization


def _two_modes():
    means = torch.tensor([[-1.5, -1.0], [1.5, 1.2]], dtype=torch.float64)
    covs = torch.stack([torch.eye(2, dtype=torch.float64) * 0.35,
                        torch.tensor([[0.5, 0.25], [0.25, 0.4]], dtype=torch.float64)])
    return GaussianMixture(means, covs, torch.tensor([0.5, 0.5], dtype=torch.float64))


def langevin(ctx) -> ChapterResult:
    """The score field, Langevin-diffusion paths, and ULA's stationary variance against h."""
    target = _two_modes()
    box = (-3.5, 3.5, -3.5, 3.5)
    fig, axes = figure(3, width=3.8, height=3.6)
    density_image(axes[0], target.log_prob, box)
    g = torch.linspace(-3.2, 3.2, 15, dtype=torch.float64)
    pts = torch.stack(torch.meshgrid(g, g, indexing="xy"), -1).reshape(-1, 2)
    s = score(target, pts)
    s = s / s.norm(dim=1, keepdim=True).clamp_min(1e-12) * s.norm(dim=1, keepdim=True).clamp_max(4)[:, :]
    axes[0].quiver(pts[:, 0], pts[:, 1], s[:, 0], s[:, 1], color="tab:red", angles="xy")
    axes[0].set_title("(a) the score ∇ log p as a vector field")
    times = torch.linspace(0, ctx.size(2.0, 5.0), ctx.size(200, 500) + 1, dtype=torch.float64)
    x0 = torch.tensor([[3.0, -3.0]], dtype=torch.float64).expand(ctx.size(200, 1000), 2).clone()
    with ctx.clock() as c:
        path = euler_maruyama(x0, lambda x, t: score(target, x), math.sqrt(2.0), times,
                              generator=_gen(3))
    density_image(axes[1], target.log_prob, box)
    for j in range(5):
        axes[1].plot(path[:, j, 0].numpy(), path[:, j, 1].numpy(), lw=0.6)
    axes[1].scatter(path[-1, :, 0], path[-1, :, 1], s=2, color="tab:orange", alpha=0.5)
    axes[1].plot(3.0, -3.0, "o", color="red")
    axes[1].set_title(f"(b) Langevin paths to t = {times[-1]:.0f}")
    mode1 = (path[-1] @ torch.tensor([1.0, 0.8], dtype=torch.float64) > 0).double().mean().item()
    numbers = [Measure("Langevin-diffusion endpoints in the upper-right mode (exact 0.5)", mode1,
                       "fraction", c.seconds)]
    warnings = []
    if abs(mode1 - 0.5) > 3 * math.sqrt(0.25 / x0.shape[0]):  # 3 binomial standard errors
        warnings.append(not_converged(fig, f"{mode1:.2f} of the endpoints in the upper mode, "
                                           "exact 0.5"))
    # ULA on N(0, 1) with step h is exactly Gaussian with variance 1 / (1 - h / 2).
    hs = [0.05, 0.2, 0.5, 1.0]
    std = Gaussian(torch.zeros(1, dtype=torch.float64), torch.eye(1, dtype=torch.float64))
    from ..samplers import ULA, sample

    measured = []
    for h in hs:
        with ctx.clock() as c:
            res = sample(ULA(h), std, torch.zeros(ctx.size(500, 2000), 1, dtype=torch.float64),
                         ctx.size(100, 400), warmup=100, adapt=None, seed=4)
        v = res.samples.var().item()
        measured.append(v)
        numbers.append(Measure(f"ULA stationary variance on N(0, 1), h = {h} "
                               f"(exact {1 / (1 - h / 2):.3f})", v, "", c.seconds))
    hh = torch.linspace(0.01, 1.2, 100)
    axes[2].plot(hh, 1 / (1 - hh / 2), "k-", label="exact 1 / (1 - h/2)")
    axes[2].plot(hs, measured, "o", color="tab:red", label="measured")
    axes[2].axhline(1.0, color="gray", ls=":", label="target variance 1")
    axes[2].set(xlabel="step size h", ylabel="stationary variance",
                title="(c) ULA's bias on N(0, 1)")
    axes[2].legend(fontsize=8)
    return ChapterResult(
        text=["Langevin dynamics pushes a particle down the potential U = -log p while thermal "
              "noise shakes it; with noise of the right strength its stationary law is exactly p. "
              "The score ∇ log p is all it needs, so an unnormalized density is enough.",
              "Discretized with a step h (the unadjusted Langevin algorithm, ULA) the chain keeps "
              "a bias of order h: on a standard Gaussian its variance is exactly 1 / (1 - h/2), "
              "measured here against that closed form. A Metropolis test removes the bias (MALA, "
              "Section 2.3.2)."],
        equation=["dx_t = ∇ log p(x_t) dt + √2 dW_t",
                  "x_{k+1} = x_k + h ∇ log p(x_k) + √(2h) ξ_k"],
        figures=[ctx.figure(fig, "langevin_field.png",
                            "Fig. 4(a): the score of a two-mode density, Langevin-diffusion paths "
                            "from the red dot, and ULA's stationary variance against its step.")],
        numbers=numbers, warnings=warnings)


# ---------------------------------------------------------------------------
# Hamiltonian dynamics (Fig. 4b, c): orbits within and toward a mode


def hamiltonian(ctx) -> ChapterResult:
    """Leapfrog orbits on a Gaussian: with enough momentum they circle the mode; without,
    they fall into it. Energy error against step size shows the integrator's order."""
    cov = torch.tensor([[1.0, 0.6], [0.6, 1.0]], dtype=torch.float64)
    target = Gaussian(torch.zeros(2, dtype=torch.float64), cov)
    grad_fn = lambda x: log_prob_and_score(target, x)
    std = Gaussian(torch.zeros(2, dtype=torch.float64), torch.eye(2, dtype=torch.float64))
    std_grad = lambda x: log_prob_and_score(std, x)
    box = (-3.2, 3.2, -3.2, 3.2)
    fig, axes = figure(3, width=3.8, height=3.6)
    # On N(0, I) the flow is a rotation with unit frequency: q0 = (r, 0), m0 = (0, r) circles the
    # mode at radius r. r = sqrt(2) is where the 2-d density puts most of its mass (the typical set).
    r = math.sqrt(2.0)
    starts = [("(b) orbit within the typical set", torch.tensor([[r, 0.0]], dtype=torch.float64),
               torch.tensor([[0.0, r]], dtype=torch.float64)),
              ("(c) no momentum: a fall toward the mode",
               torch.tensor([[2.3, 1.9]], dtype=torch.float64), torch.zeros(1, 2, dtype=torch.float64))]
    angle = torch.linspace(0, 2 * math.pi, 200)
    for ax, (title, x, p) in zip(axes[:2], starts):
        xs = [x]
        for _ in range(50):
            x, p, _, _ = leapfrog(x, p, std_grad, 0.1, 1)
            xs.append(x)
        xs = torch.cat(xs).numpy()
        density_image(ax, std.log_prob, box)
        ax.plot(r * torch.cos(angle), r * torch.sin(angle), "--", color="tab:blue", lw=0.8,
                label="typical set, |q| = √2")
        ax.plot(xs[:, 0], xs[:, 1], ".-", color="tab:red", lw=1.0, ms=3, label="leapfrog, h = 0.1")
        ax.plot(xs[0, 0], xs[0, 1], "o", color="red")
        ax.set(title=title, aspect="equal")
    axes[0].legend(fontsize=7, loc="lower left")
    # Energy error after a fixed trajectory length: O(h^2) for the leapfrog.
    hs = [0.4, 0.2, 0.1, 0.05, 0.025]
    x = torch.randn(256, 2, generator=_gen(5), dtype=torch.float64)
    p = torch.randn(256, 2, generator=_gen(6), dtype=torch.float64)
    H = lambda x, p: -grad_fn(x)[0] + 0.5 * (p * p).sum(1)
    errs, numbers = [], []
    for h in hs:
        with ctx.clock() as c:
            x1, p1, _, _ = leapfrog(x, p, grad_fn, h, round(2.0 / h))
        e = (H(x1, p1) - H(x, p)).abs().mean().item()
        errs.append(e)
        numbers.append(Measure(f"mean |energy error| after time 2, h = {h}", e, "", c.seconds))
    slope = fit_slope(hs, errs)
    numbers.append(Measure("fitted order of the energy error (theory: 2)", slope))
    axes[2].loglog(hs, errs, "o-", label="leapfrog, correlated Gaussian")
    axes[2].loglog(hs, [errs[-1] * (h / hs[-1]) ** 2 for h in hs], "k--", label="slope 2")
    axes[2].set(xlabel="step size h", ylabel="mean |H(end) - H(start)|",
                title=f"energy error, order {slope:.2f}")
    log_ticks(axes[2], hs)
    axes[2].legend(fontsize=8)
    return ChapterResult(
        text=["Hamiltonian dynamics lifts the position q to phase space (q, m) with a momentum m "
              "and moves along level sets of the total energy H = U + K. With momentum matched "
              "to the pull of the density the point orbits the mode inside the typical set; "
              "with none, it falls toward the mode and swings through it.",
              "The leapfrog integrator keeps volume exactly and the energy nearly: its energy "
              "error after a fixed time falls with the square of the step, which is why HMC "
              "can take long trajectories and still accept most of them."],
        equation=["dq/dt = ∂H/∂m,   dm/dt = -∂H/∂q,   H(q, m) = U(q) + K(m),   U = -log p",
                  "m ← m + (h/2) ∇ log p(q);   q ← q + h M⁻¹ m;   m ← m + (h/2) ∇ log p(q)"],
        figures=[ctx.figure(fig, "hamiltonian_orbits.png",
                            "Fig. 4(b, c): leapfrog orbits on N(0, I) from the red dots, and the "
                            "energy error against step size on a correlated Gaussian.")],
        numbers=numbers)


# ---------------------------------------------------------------------------
# Monte Carlo integration: uniform against importance sampling


def monte_carlo(ctx) -> ChapterResult:
    """I = int_[0,1]^2 exp(-|x - c|^2 / (2 s^2)) dx by uniform and by importance sampling."""
    c, s = torch.tensor([0.7, 0.4], dtype=torch.float64), 0.05
    one_d = lambda a: 0.5 * (math.erf((1 - a) / (s * math.sqrt(2))) + math.erf(a / (s * math.sqrt(2))))
    exact = 2 * math.pi * s * s * one_d(0.7) * one_d(0.4)
    f = lambda x: torch.exp(-((x - c) ** 2).sum(-1) / (2 * s * s)) * ((x >= 0) & (x <= 1)).all(-1)
    q_sd = 1.5 * s
    ns = [10, 100, 1000, 10000]
    reps = ctx.size(50, 200)
    g = _gen(7)
    rms = {"uniform": [], "importance (Gaussian proposal)": []}
    numbers = []
    for n in ns:
        with ctx.clock() as clk:
            u = torch.rand(reps, n, 2, generator=g, dtype=torch.float64)
            est_u = f(u).mean(1)
            y = c + q_sd * torch.randn(reps, n, 2, generator=g, dtype=torch.float64)
            q = torch.exp(-((y - c) ** 2).sum(-1) / (2 * q_sd ** 2)) / (2 * math.pi * q_sd ** 2)
            est_i = (f(y) / q).mean(1)
        for name, est in zip(rms, (est_u, est_i)):
            rms[name].append(((est - exact) ** 2).mean().sqrt().item() / exact)
        numbers.append(Measure(f"relative RMS error, N = {n}: uniform / importance",
                               f"{rms['uniform'][-1]:.3g} / {rms['importance (Gaussian proposal)'][-1]:.3g}",
                               "", clk.seconds))
    fig, axes = figure(1, width=5.0, height=3.6)
    for name, e in rms.items():
        slope = fit_slope(ns, e)
        numbers.append(Measure(f"fitted rate, {name} (theory: -1/2)", slope))
        axes[0].loglog(ns, e, "o-", label=f"{name}, slope {slope:.2f}")
    axes[0].set(xlabel="samples N", ylabel="relative RMS error",
                title=f"Monte Carlo error over {reps} repeats")
    axes[0].legend(fontsize=8)
    return ChapterResult(
        text=["A Monte Carlo estimator averages f(x)/p(x) over draws from p; its error falls as "
              "1/√N whatever the dimension. Importance sampling keeps that rate but shrinks the "
              "constant when p resembles f: here a narrow bump, which uniform sampling mostly "
              "misses. The rendering chapters meet the same estimator, pixel by pixel."],
        equation=["I = ∫ f(x) dx ≈ I_N = (1/N) Σ_{i<N} f(x_i) / p(x_i),   x_i ~ p",
                  "Var I_N = Var_p[f / p] / N"],
        figures=[ctx.figure(fig, "mc_error.png",
                            "Relative RMS error of the two estimators of a narrow Gaussian bump's "
                            "integral over the unit square, against the number of samples.")],
        numbers=numbers)
