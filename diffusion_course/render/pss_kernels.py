"""The core's kernels on the primary-sample-space target: the MCMC integrators' settings and schedules.

Three integrators choose primary samples with Markov chains (``pssmlt.py``
runs them); each is a *schedule*, a cycle of core kernels applied in turn:

* ``pssmlt`` (Kelemen et al. 2002): ``samplers.MetropolisHastings`` with the
  :class:`~.pss.KelemenMutation` proposal, every iteration. No gradients.
* ``mala_pss``: ``gradient_steps`` steps of ``samplers.MALA`` on log c(u), its
  score from torch autograd through ``path_trace`` (Langevin Monte Carlo
  rendering, Luan et al. 2020; H2MC, Li et al. 2015, for the Hamiltonian
  version), then one Kelemen MH step.
* ``hmc_pss``: the same with ``samplers.HMC`` (``num_leapfrog`` leapfrog steps).

Why the Kelemen step in the gradient schedules. Coordinates that make
discrete choices (Russian roulette, BSDF lobe, which emitter) have zero
gradient, and log c(u) is discontinuous at visibility edges: a Langevin step
explores them only by its noise. The Kelemen step's large steps (fresh
uniform ``u``) make the chain ergodic across disconnected regions of path
space, and its small steps move every coordinate. Each kernel leaves c(u) / b
invariant, hence so does the cycle (a composition of invariant kernels).

Boundary: the target is periodic in ``u`` (``pss.wrap_unit``), so MALA and
HMC move on the torus ``[0, 1)^D``; the integrator wraps the chain's
position after each gradient step. The Langevin and leapfrog maps commute
with integer shifts of ``u``, so their Metropolis corrections are exact on the
torus as on the plane.

:class:`MCMCOptions` are the integrators' settings, from a scene file's
``render.options.<integrator>`` mapping or ``--option`` on the command line
(``options.py``), validated with errors naming the key.
"""

from __future__ import annotations

from dataclasses import dataclass

from diffusion_course.samplers import HMC, MALA, MetropolisHastings

from .options import IntegratorOptions, boolean, choice, number, positive_int
from .pss import KelemenMutation

__all__ = ["MCMCOptions", "Schedule", "pssmlt_schedule", "mala_schedule", "hmc_schedule"]

MALA_STEP, HMC_STEP = 1e-3, 1e-2   # default steps h in primary sample space (MCMCOptions)


@dataclass(frozen=True)
class MCMCOptions(IntegratorOptions):
    """Settings of the primary-sample-space MCMC integrators (defaults work on any scene).

    chains: Markov chains run together (a tensor dimension); bootstrap: paths
    traced to estimate b and to start the chains (rounded up to whole passes
    over the film); p_large: large-step probability; mutation, s1, s2, sigma:
    the small step (:class:`~.pss.KelemenMutation`); step_size: the MALA / HMC
    step h in primary sample space (default: MALA 1e-3, HMC 1e-2, the best of
    a few on the Cornell box: MALA acceptance about 0.5, HMC about 0.5 with 4
    leapfrog steps); num_leapfrog: HMC's leapfrog steps;
    gradient_steps: gradient steps per Kelemen step (``mala_pss``, ``hmc_pss``);
    stuck_iterations: K, a chain that has not moved for K iterations counts as
    stuck; max_iterations: a cap on iterations (0: none; the budget decides);
    large_step_mis: splat every large step's proposal also as an independent
    path-tracing sample, combined with the chains' splats by MIS (Kelemen et
    al. 2002, Sec. 5; ``pssmlt.large_step_mis_weights``); off: expected values only;
    film_balance: the chains target the luminance times a per-pixel weight from half
    the bootstrap (``pssmlt.film_weight``), so they spread over the film by relative
    brightness rather than absolute; off: the luminance alone.

    Many chains by default because a call of the path tracer costs about the same
    for 1,000 rows as for 4,000 (torch's per-operation overhead): measured on the
    Cornell box, 6e3 chain steps/s with 1,024 chains, 5e4 with 16,384; at equal
    time (10 s, 128 x 128, large-step MIS) 32,768 chains gave a median relMSE
    0.69x that of 8,192.
    """

    chains: int = 32768
    bootstrap: int = 1 << 17
    p_large: float = 0.3
    mutation: str = "exponential"
    s1: float = 1.0 / 1024.0
    s2: float = 1.0 / 64.0
    sigma: float = 0.01
    step_size: float | None = None
    num_leapfrog: int = 4
    gradient_steps: int = 4
    stuck_iterations: int = 64
    max_iterations: int = 0
    large_step_mis: bool = True
    film_balance: bool = True

    ONLY = {"step_size": ("mala_pss", "hmc_pss"), "gradient_steps": ("mala_pss", "hmc_pss"),
            "num_leapfrog": ("hmc_pss",)}

    def __post_init__(self):
        positive_int("chains", self.chains)
        positive_int("bootstrap", self.bootstrap)
        number("p_large", self.p_large, 0.0, 1.0, lo_open=False)
        choice("mutation", self.mutation, ("exponential", "gaussian"))
        number("s1", self.s1, 0.0, 0.5)
        number("s2", self.s2, 0.0, 0.5)
        if not self.s1 < self.s2:
            raise ValueError(f"s1: expected s1 < s2, got s1={self.s1!r}, s2={self.s2!r}")
        number("sigma", self.sigma, 0.0, 1.0)
        if self.step_size is not None:
            number("step_size", self.step_size, 0.0, 1.0)
        positive_int("num_leapfrog", self.num_leapfrog)
        positive_int("gradient_steps", self.gradient_steps)
        positive_int("stuck_iterations", self.stuck_iterations)
        positive_int("max_iterations", self.max_iterations, lo=0)
        boolean("large_step_mis", self.large_step_mis)
        boolean("film_balance", self.film_balance)

    def mutation_proposal(self) -> KelemenMutation:
        return KelemenMutation(self.p_large, self.mutation, self.s1, self.s2, self.sigma)


@dataclass(frozen=True)
class Schedule:
    """A cycle of ``(kernel, steps)`` pairs; ``gradient`` says whether any kernel needs a score
    (only then does the integrator pay for autograd, and wrap positions after each step)."""

    steps: tuple
    gradient: bool

    def kernels(self):
        """The kernel of every iteration of one cycle, in order."""
        return [k for k, n in self.steps for _ in range(n)]


def pssmlt_schedule(opts: MCMCOptions) -> Schedule:
    """Kelemen's PSSMLT: MH with the large/small-step mutation at every iteration."""
    return Schedule(((MetropolisHastings(opts.mutation_proposal()), 1),), gradient=False)


def mala_schedule(opts: MCMCOptions) -> Schedule:
    """``gradient_steps`` MALA steps, then one Kelemen MH step (large steps for ergodicity)."""
    h = MALA_STEP if opts.step_size is None else opts.step_size
    return Schedule(((MALA(h), opts.gradient_steps),
                     (MetropolisHastings(opts.mutation_proposal()), 1)), gradient=True)


def hmc_schedule(opts: MCMCOptions) -> Schedule:
    """``gradient_steps`` HMC transitions, then one Kelemen MH step."""
    h = HMC_STEP if opts.step_size is None else opts.step_size
    return Schedule(((HMC(h, opts.num_leapfrog), opts.gradient_steps),
                     (MetropolisHastings(opts.mutation_proposal()), 1)), gradient=True)
