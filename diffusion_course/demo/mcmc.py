"""Report chapters of the course's MCMC methods: Metropolis–Hastings, Langevin Monte Carlo,
annealed Langevin and Hamiltonian Monte Carlo (course Sections 2.3.1-2.3.4).

Each chapter shows its kernel's path on the banana from one start (the same
start for all three) and one measurement that the course states in words.
Kernels, adaptation and diagnostics are the sampler core's.
"""

from __future__ import annotations

import math

import torch

from ..samplers import HMC, MALA, ULA, AnnealedLangevin, RandomWalkMH, noise_levels, sample
from ..samplers.diagnostics import ess
from ..samplers.targets import Gaussian, GaussianMixture, Rosenbrock
from .plotting import density_image, figure, not_converged
from .results import ChapterResult, Measure, Table

__all__ = ["mh", "lmc", "annealed_lmc", "hmc"]

BANANA_BOX = (-2.5, 4.5, -2.0, 12.0)
BANANA_SCALE = 0.5  # x2 | x1 ~ N(x1^2, 0.5^2): every kernel's path is visible in 150 steps
START = torch.tensor([[-1.5, 2.2]], dtype=torch.float64)


def _tuned(kernel, target, seed: int, warmup: int):
    """``kernel`` with its step size (and HMC's metric) adapted on 32 warm-up chains."""
    x0 = torch.tensor([[0.0, 0.5]], dtype=torch.float64) + 0.1 * torch.randn(
        32, 2, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    return sample(kernel, target, x0, 1, warmup=warmup, seed=seed).kernel


def _path_panel(ax, kernel, target, name: str, steps: int) -> tuple[float, float]:
    """Draw ``steps`` steps of one chain from START; return (acceptance, seconds)."""
    res = sample(kernel, target, START, steps, adapt=None, seed=5)
    xs = torch.cat([START, res.samples[:, 0]]).numpy()
    density_image(ax, target.log_prob, BANANA_BOX)
    ax.plot(xs[:, 0], xs[:, 1], "-o", ms=2.5, lw=0.8, color="tab:red")
    ax.plot(*xs[0], "s", color="black", ms=6)
    h = float(torch.as_tensor(kernel.step_size).double().mean())
    # An unadjusted kernel (ULA) has no accept/reject step: its "acceptance" of 1 means nothing.
    adjusted = getattr(kernel, "target_accept", None) is not None
    ax.set_title(f"{name}: h = {h:.3g}, " + (f"accept {res.accept_rate:.2f}" if adjusted
                                             else "no accept/reject step"))
    return (res.accept_rate if adjusted else float("nan")), float(res.timestamps[-1])


def _std_normal(dim: int) -> Gaussian:
    return Gaussian(torch.zeros(dim, dtype=torch.float64), torch.eye(dim, dtype=torch.float64))


def mh(ctx) -> ChapterResult:
    """Random-walk MH on the banana, and acceptance / ESS against the proposal scale."""
    target = Rosenbrock(scale=BANANA_SCALE)
    fig, axes = figure(3, width=4.0, height=3.6)
    kernel = _tuned(RandomWalkMH(0.5), target, 2, ctx.size(100, 400))
    acc, secs = _path_panel(axes[0], kernel, target, "random-walk MH", ctx.size(60, 150))
    numbers = [Measure("acceptance of the adapted random walk on the banana", acc, "", secs)]
    dim = 10
    std = _std_normal(dim)
    chains, draws = ctx.size(16, 64), ctx.size(200, 1000)
    factors = [0.25, 0.5, 1.0, 2.0, 4.0]
    accs, esss = [], []
    for f in factors:
        scale = f * 2.38 / math.sqrt(dim)
        with ctx.clock() as c:
            res = sample(RandomWalkMH(scale), std, torch.randn(chains, dim, dtype=torch.float64,
                         generator=torch.Generator().manual_seed(1)), draws, adapt=None, seed=3)
        accs.append(res.accept_rate)
        esss.append(float(ess(res.samples).min()) / (draws * chains))
        numbers.append(Measure(f"scale {f:g} x 2.38/sqrt(d): acceptance, min ESS per draw",
                               f"{accs[-1]:.2f}, {esss[-1]:.4f}", "", c.seconds))
    axes[1].semilogx(factors, accs, "o-")
    axes[1].axhline(0.234, color="gray", ls=":", label="0.234 (optimal scaling)")
    axes[1].set(xlabel="proposal scale / (2.38 / √d)", ylabel="acceptance rate",
                title=f"acceptance on N(0, I_{dim})")
    axes[1].legend(fontsize=8)
    axes[2].semilogx(factors, esss, "o-", color="tab:green")
    axes[2].set(xlabel="proposal scale / (2.38 / √d)", ylabel="min ESS per draw",
                title="efficiency peaks near 2.38 / √d")
    for ax in axes[1:]:
        ax.set_xticks(factors, [f"{f:g}" for f in factors])
        ax.xaxis.set_minor_formatter(__import__("matplotlib.ticker").ticker.NullFormatter())
    return ChapterResult(
        text=["Metropolis–Hastings proposes a move and accepts it with a probability that makes "
              "the target invariant; it needs only the density up to a constant and no gradient. "
              "Its one knob is the proposal's scale: too small and nearly every move is accepted "
              "but goes nowhere, too large and nearly every move is rejected. On a Gaussian in d "
              "dimensions the best scale is about 2.38/√d, at an acceptance near 0.234."],
        equation=["α(x → y) = min(1, p(y) q(x | y) / (p(x) q(y | x))),   y ~ q(· | x)"],
        figures=[ctx.figure(fig, "mh.png", "150 random-walk MH steps on the banana from the "
                            "black square; acceptance and min ESS per draw against the scale.")],
        numbers=numbers)


def lmc(ctx) -> ChapterResult:
    """ULA and MALA at the same step on the banana: MALA's test removes ULA's bias."""
    target = Rosenbrock(scale=BANANA_SCALE)
    fig, axes = figure(3, width=4.0, height=3.6)
    mala = _tuned(MALA(0.01), target, 3, ctx.size(100, 400))
    h = float(torch.as_tensor(mala.step_size).double().mean())
    # ULA is stable only where h * curvature < 2; the banana's curvature grows in its tails,
    # so ULA runs at a tenth of MALA's adapted step.
    ula = ULA(0.1 * h)
    numbers = []
    acc, secs = _path_panel(axes[0], mala, target, "MALA", ctx.size(60, 150))
    numbers.append(Measure("MALA acceptance along the path", acc, "", secs))
    _path_panel(axes[1], ula, target, "ULA", ctx.size(60, 150))
    chains, draws = ctx.size(32, 64), ctx.size(300, 2000)
    x0 = torch.tensor([[1.0, 1.5]], dtype=torch.float64).expand(chains, 2).clone()
    rows = []
    for kernel, name in ((mala, "MALA"), (ULA(h), "ULA at MALA's step"), (ula, "ULA at h/10")):
        with ctx.clock() as c:
            res = sample(kernel, target, x0, draws, warmup=200, adapt=None, seed=7)
        d = res.samples.reshape(-1, 2)
        finite = torch.isfinite(d).all(1)
        m = d[finite].mean(0)
        err = ((m - target.mean).abs() / target.cov.diagonal().sqrt()).max().item()
        rows.append([name, f"{float(torch.as_tensor(kernel.step_size).mean()):.3g}",
                     f"{res.accept_rate:.2f}", f"{err:.3g}", f"{c.seconds:.2f}"])
        numbers.append(Measure(f"{name}: max |mean error| / sd", err, "", c.seconds))
    errs = [float(r[3]) for r in rows]
    shown = [min(e, 1e3) if math.isfinite(e) else 1e3 for e in errs]  # a blown-up chain: capped bar
    axes[2].bar([r[0] for r in rows], shown, color=["tab:blue", "tab:red", "tab:orange"])
    for i, e in enumerate(errs):
        if not (math.isfinite(e) and e <= 1e3):
            axes[2].text(i, 1e3, "diverged", ha="center", va="top", fontsize=8, color="white")
    axes[2].set(yscale="log", ylabel="max |mean error| / sd", xlabel="kernel",
                title=f"{chains} chains x {draws} draws")
    axes[2].tick_params(axis="x", labelsize=7)
    return ChapterResult(
        text=["Langevin Monte Carlo follows the gradient of log p and adds noise: the Euler–"
              "Maruyama step of the Langevin diffusion. Without a correction (ULA) it samples a "
              "slightly wrong distribution, and where the step times the curvature exceeds two "
              "it is unstable. MALA treats the same step as a proposal and adds a Metropolis "
              "test, which removes the bias and rejects the unstable moves."],
        equation=["y = x + h ∇ log p(x) + √(2h) ξ,   ξ ~ N(0, I)",
                  "MALA: accept y with min(1, p(y) q(x | y) / (p(x) q(y | x))),   "
                  "q(y | x) = N(y; x + h ∇ log p(x), 2h I)"],
        figures=[ctx.figure(fig, "lmc.png", "MALA and ULA paths on the banana, and the error of "
                            "their means against the exact moments.")],
        numbers=numbers,
        tables=[Table("Bias of unadjusted and adjusted Langevin on the banana",
                      ["kernel", "step h", "acceptance", "max |mean error| / sd", "seconds"], rows)])


class _SmoothedRing:
    """The 8-mode ring convolved with N(0, sigma^2 I): its score at every noise level is exact."""

    def __init__(self):
        self.ring = GaussianMixture.ring()

    def grad_log_prob(self, x, sigma):
        eye = torch.eye(2, dtype=x.dtype)
        mix = GaussianMixture(self.ring.means, self.ring.covs + float(sigma) ** 2 * eye,
                              self.ring.weights)
        return mix.grad_log_prob(x)


def _modes(x, ring) -> torch.Tensor:
    """Index of the nearest mode centre per point, ``(n,)``."""
    return torch.cdist(x, ring.means.to(x.dtype)).argmin(1)


def annealed_lmc(ctx) -> ChapterResult:
    """From one mode of the ring, ULA stays; annealed Langevin (large to small noise) finds all."""
    ring = GaussianMixture.ring()
    chains = ctx.size(400, 2000)
    start = ring.means[:1].expand(chains, 2).clone() + 0.05 * torch.randn(
        chains, 2, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    steps_per_level = ctx.size(20, 50)
    sigmas = torch.logspace(math.log10(3.0), math.log10(0.05), 10, dtype=torch.float64)
    schedule = noise_levels(sigmas, steps_per_level)
    # Step h sigma_k^2 / sigma_min^2 = 0.2 sigma_k^2 at level k: against the smoothed curvature
    # 1 / (s^2 + sigma_k^2) every level steps at h * curvature <= 0.2, well inside stability.
    eps = 0.2 * float(sigmas.min()) ** 2
    n = schedule.levels.numel()
    numbers, runs = [], {}
    with ctx.clock() as c:
        ula = sample(ULA(0.02), ring, start, 1, warmup=n - 1, adapt=None, seed=1)
    runs["ULA at T = 1"] = (ula.final_state.x, c.seconds)
    with ctx.clock() as c:
        ann = sample(AnnealedLangevin(eps, schedule), _SmoothedRing(), start, 1, warmup=n - 1,
                     adapt=None, seed=1)
    runs["annealed Langevin"] = (ann.final_state.x, c.seconds)
    fig, axes = figure(2, width=4.0, height=3.8)
    warnings = []
    for ax, (name, (x, secs)) in zip(axes, runs.items()):
        counts = torch.bincount(_modes(x, ring), minlength=8).double()
        found = int((counts > 0.02 * chains).sum())
        weight_tv = 0.5 * (counts / chains - 1 / 8).abs().sum().item()
        numbers += [Measure(f"{name}: modes holding > 2% of {chains} chains after {n} steps",
                            found, "of 8", secs),
                    Measure(f"{name}: total variation of the mode weights", weight_tv)]
        density_image(ax, ring.log_prob, (-4, 4, -4, 4))
        ax.scatter(x[:, 0], x[:, 1], s=2, alpha=0.4, color="tab:orange")
        ax.plot(*ring.means[0], "o", color="red")
        ax.set(title=f"{name}: {found}/8 modes", aspect="equal")
        if name.startswith("annealed") and found < 8:
            warnings.append(not_converged(fig, f"annealed run found {found} of 8 modes"))
    return ChapterResult(
        text=["Langevin steps cannot cross the empty space between modes: a chain started in one "
              "mode of the ring stays there for a very long time. Annealing starts from a target "
              "smoothed by a large noise level (the mixture convolved with N(0, σ²I)), where the "
              "modes overlap, and lowers σ step by step; the chains spread over every mode first "
              "and then settle into them. Score-based generative models sample in exactly this "
              "way, with a learned score (Section 5.3)."],
        equation=["x ← x + h_k ∇ log p_{σ_k}(x) + √(2 h_k) ξ,   h_k = h σ_k² / σ_min²,   "
                  "σ_1 > σ_2 > … > σ_K",
                  "p_σ = p ∗ N(0, σ² I)"],
        figures=[ctx.figure(fig, "annealed.png", f"{chains} chains started in the red mode after "
                            f"{n} Langevin steps: at the target's temperature, and annealed "
                            f"over 10 noise levels from 3 to 0.05.")],
        numbers=numbers, warnings=warnings)


def hmc(ctx) -> ChapterResult:
    """HMC on the banana, and ESS per gradient against the trajectory length on a Gaussian."""
    target = Rosenbrock(scale=BANANA_SCALE)
    fig, axes = figure(2, width=4.4, height=3.6)
    kernel = _tuned(HMC(0.05, 20, jitter=0.5), target, 4, ctx.size(100, 400))
    acc, secs = _path_panel(axes[0], kernel, target, "HMC, 20 leapfrog steps", ctx.size(60, 150))
    numbers = [Measure("HMC acceptance along the path", acc, "", secs)]
    dim, chains, draws = 20, ctx.size(16, 32), ctx.size(100, 400)
    std = Gaussian(torch.zeros(dim, dtype=torch.float64),
                   torch.diag(torch.linspace(0.25, 1.0, dim, dtype=torch.float64) ** 2))
    x0 = torch.randn(chains, dim, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    adapted = sample(HMC(0.1, 10), std, x0, 1, warmup=ctx.size(100, 300), seed=2).kernel
    lengths = [1, 2, 4, 8, 16, 32]
    per_grad = []
    for L in lengths:
        k = HMC(adapted.step_size, L, inverse_mass=adapted.inverse_mass, jitter=0.3)
        with ctx.clock() as c:
            res = sample(k, std, x0, draws, adapt=None, seed=3)
        per_grad.append(float(ess(res.samples).min()) / max(res.grad_evals, 1))
        numbers.append(Measure(f"L = {L}: min ESS per gradient", per_grad[-1], "", c.seconds))
    axes[1].loglog(lengths, per_grad, "o-")
    axes[1].set(xlabel="leapfrog steps L (trajectory length L h)", ylabel="min ESS per gradient",
                title=f"HMC on a {dim}-d Gaussian, h = {float(adapted.step_size):.2f}")
    axes[1].set_xticks(lengths, [str(L) for L in lengths])
    axes[1].xaxis.set_minor_formatter(__import__("matplotlib.ticker").ticker.NullFormatter())
    return ChapterResult(
        text=["Hamiltonian Monte Carlo draws a fresh momentum, follows the leapfrog for L steps "
              "and accepts the end point with the Metropolis test on the change of total energy. "
              "Long trajectories make distant, nearly independent proposals; their cost is L "
              "gradients each. Too short a trajectory is a random walk, too long one turns back "
              "on itself: the efficiency per gradient has a maximum in between."],
        equation=["m ~ N(0, M);   (x', m') = leapfrog_L(x, m, h);   "
                  "accept with min(1, exp(H(x, m) - H(x', m')))"],
        figures=[ctx.figure(fig, "hmc.png", "An HMC chain on the banana from the black square, "
                            "and min ESS per gradient against the number of leapfrog steps.")],
        numbers=numbers)
