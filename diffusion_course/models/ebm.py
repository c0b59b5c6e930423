"""Energy-based model p_theta(x) = exp(f_theta(x)) / Z_theta, trained by contrastive divergence.

The log-likelihood gradient of an EBM is a difference of two expectations,

    grad_theta log p_theta(x) = grad_theta f_theta(x) - E_{x' ~ p_theta}[grad_theta f_theta(x')],

(Hinton 2002; the second term is grad_theta log Z_theta). Contrastive divergence
estimates the second term with *negative samples* x' from a short MCMC run on
p_theta, so the loss minimized here is

    L(theta) = mean_j f(x'_j) - mean_i f(x_i) + alpha (mean_i f(x_i)^2 + mean_j f(x'_j)^2),

whose gradient is minus the CD estimate, plus the optional L2 energy
regularizer of Du & Mordatch (2019). The negatives come from the sampler core
(``ebm_sampling``): ULA, MALA, random-walk MH, or the decoupled-noise
heuristic (named apart: it is not ULA). They start from noise (short-run
chains, Nijkamp et al. 2019), from the data batch (CD-k), or from a replay
buffer of past negatives (persistent CD, Tieleman 2008; Du & Mordatch 2019),
with a re-initialization probability. Negatives carry no autograd history.

Stabilizers, each optional: the L2 energy regularizer (``energy_reg``), clipping
of the sampler's score (``score_clip``; clipping the parameter gradient is the
training loop's ``train.grad_clip``), spectral normalization
(``spectral_norm``). Energies that leave ``[-max_energy, max_energy]`` or turn
non-finite make the loss +inf, with a ``RuntimeWarning`` that says why: the
training loop then stops (``NonFiniteLossError``) before the step is applied
and keeps the last good checkpoint; every process of a distributed run sees
the same non-finite loss, so all stop together.

The model follows the training contract (``diffusion_course.train``):
``loss(batch)``, ``evaluate(batch)``, ``sample(n, generator)``. Relative
importance exp(f(x) - f(x')) needs no Z (``relative_importance``), and
``sample_with`` samples a trained model with any kernel of the core.
"""

from __future__ import annotations

import contextlib
import math
import warnings
from dataclasses import dataclass
from typing import Literal

import torch
import torch.distributed as dist
from torch import nn

from diffusion_course.errors import check_at_least
from diffusion_course.metrics import density_grid
from diffusion_course.models.ebm_eval import grid_metrics
from diffusion_course.models.ebm_nets import MLPEnergy, QuadraticEnergy
from diffusion_course.models.ebm_sampling import (
    ClippedScore,
    EnergyTarget,
    build_kernel,
    run_chains,
)

__all__ = ["EnergyModel", "EnergyConfig", "cd_loss", "energies_exploded"]

_GRID_REFERENCES = (None, "", "eight_gaussians", "two_moons", "swiss_roll", "checkerboard")


# ---------------------------------------------------------------------------
# Config, error, loss


@dataclass
class EnergyConfig:
    """Settings of ``EnergyModel`` (YAML section ``model:``, name ``ebm``).

    Network: ``net`` (``mlp`` or ``quadratic``, the Gaussian family), ``hidden``,
    ``activation``, ``spectral_norm``.
    Negatives: ``sampler`` (``ula``, ``mala``, ``mh``, ``decoupled_noise``),
    ``mcmc_steps`` per training step, ``step_size`` (h for ULA/MALA, the
    random-walk scale for MH, the gradient factor a for decoupled_noise),
    ``noise_scale`` (sigma of decoupled_noise only), ``init`` (``noise``,
    ``data`` or ``buffer``), ``buffer_size``, ``reinit_prob`` (chance that a
    buffer chain restarts from noise), ``num_negatives`` (0: the batch size),
    ``init_range`` (box of the uniform noise, and the 2-D evaluation grid),
    ``clamp`` (project negatives and samples onto ``init_range``, for images:
    a projection after the chain, not part of the MCMC).
    Stabilizers: ``energy_reg`` (alpha), ``score_clip`` (0: off), ``max_energy``.
    Diagnostics: ``min_accept`` (warn below this MH/MALA acceptance).
    Sampling: ``sample_steps``, ``sample_from`` (``noise`` or ``buffer``).
    Evaluation: ``grid_resolution`` and ``grid_reference`` (a toy density's
    name for the exact grid KL, or null; 2-D data only).

    Randomness: every method takes an optional ``generator``; without one the
    global torch generator is used, which the training loop seeds from
    ``(train.seed, step)`` for exact resume.
    """

    net: Literal["mlp", "quadratic"] = "mlp"
    hidden: tuple[int, ...] = (128, 128)
    activation: Literal["silu", "tanh", "gelu", "relu"] = "silu"
    spectral_norm: bool = False
    sampler: Literal["ula", "mala", "mh", "decoupled_noise"] = "ula"
    mcmc_steps: int = 20
    step_size: float = 0.01
    noise_scale: float = 0.0
    init: Literal["noise", "data", "buffer"] = "buffer"
    buffer_size: int = 10000
    reinit_prob: float = 0.05
    num_negatives: int = 0
    init_range: tuple[float, float] = (-4.0, 4.0)
    clamp: bool = False
    energy_reg: float = 0.0
    score_clip: float = 0.0
    max_energy: float = 1e4
    min_accept: float = 0.01
    sample_steps: int = 200
    sample_from: Literal["noise", "buffer"] = "noise"
    grid_resolution: int = 180
    grid_reference: str | None = None

    def __post_init__(self) -> None:
        check_at_least(self, 1, "mcmc_steps", "buffer_size", "sample_steps")
        if any(h < 1 for h in self.hidden):
            raise ValueError(f"hidden must hold sizes >= 1, got {tuple(self.hidden)}")
        if not (math.isfinite(self.step_size) and self.step_size > 0):
            raise ValueError(f"step_size must be > 0, got {self.step_size}")
        if self.noise_scale < 0 or (self.sampler == "decoupled_noise") != (self.noise_scale > 0):
            raise ValueError(f"noise_scale must be > 0 exactly when sampler is decoupled_noise, "
                             f"got {self.noise_scale} with sampler {self.sampler}")
        if not 0.0 <= self.reinit_prob <= 1.0:
            raise ValueError(f"reinit_prob must be in [0, 1], got {self.reinit_prob}")
        check_at_least(self, 0, "num_negatives")
        lo, hi = self.init_range if len(self.init_range) == 2 else (0.0, -1.0)
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ValueError(f"init_range must be [lo, hi] with lo < hi, got {list(self.init_range)}")
        check_at_least(self, 0, "energy_reg", "score_clip", "min_accept")
        if not self.max_energy > 0:
            raise ValueError(f"max_energy must be > 0, got {self.max_energy}")
        if self.grid_resolution < 2:
            raise ValueError(f"grid_resolution must be >= 2, got {self.grid_resolution}")
        if self.grid_reference not in _GRID_REFERENCES:
            raise ValueError(f"grid_reference must be null or one of {list(_GRID_REFERENCES[2:])}, "
                             f"got {self.grid_reference!r}")


def energies_exploded(f: torch.Tensor, max_energy: float) -> str | None:
    """``None`` if all energies ``f`` are finite and ``|f| <= max_energy``, else the reason."""
    bad = ~torch.isfinite(f)
    worst = math.inf if bad.any() else f.abs().max().item()
    if worst <= max_energy:
        return None
    return (f"EBM energies exploded: max |f| = {worst:.3g} exceeds model.max_energy = "
            f"{max_energy:g}; the loss is set to +inf so training stops. Lower train.lr or "
            "model.step_size, raise model.energy_reg, or set model.spectral_norm: true")


def cd_loss(f_data: torch.Tensor, f_neg: torch.Tensor, energy_reg: float = 0.0) -> torch.Tensor:
    """The contrastive-divergence loss, a scalar.

    ``mean f(x') - mean f(x) + alpha (mean f(x)^2 + mean f(x')^2)`` for
    ``f_data: (n,)`` (f at data) and ``f_neg: (m,)`` (f at negatives, which
    must carry no autograd history through x'). Its gradient is the negated
    CD estimate of grad_theta log p_theta, plus the regularizer's.
    """
    ### BEGIN SOLUTION ebm.1
    loss = f_neg.mean() - f_data.mean()
    if energy_reg > 0:
        loss = loss + energy_reg * ((f_data * f_data).mean() + (f_neg * f_neg).mean())
    ### END SOLUTION
    #: # TODO(ebm.1): mean f at the negatives minus mean f at the data, plus the regularizer.
    #: raise NotImplementedError("ebm.1")
    return loss


# ---------------------------------------------------------------------------
# The model


class EnergyModel(nn.Module):
    """An EBM over data of shape ``data_shape``: f_theta on the flattened input.

    ``energy``: any module mapping ``(..., dim) -> (...)`` (dim = prod(data_shape));
    when omitted it is built from ``cfg``. Batches are ``(batch, *data_shape)``.
    """

    Config = EnergyConfig

    def __init__(self, cfg: EnergyConfig, data_shape: tuple[int, ...],
                 energy: nn.Module | None = None) -> None:
        super().__init__()
        if not isinstance(cfg, EnergyConfig):
            raise ValueError(f"cfg must be an EnergyConfig, got {type(cfg).__name__}")
        self.cfg, self.data_shape = cfg, tuple(int(s) for s in data_shape)
        if not self.data_shape or any(s < 1 for s in self.data_shape):
            raise ValueError(f"data_shape must be positive sizes, got {tuple(data_shape)}")
        self.dim = math.prod(self.data_shape)
        if energy is None:
            energy = (QuadraticEnergy(self.dim) if cfg.net == "quadratic" else
                      MLPEnergy(self.dim, cfg.hidden, cfg.activation, cfg.spectral_norm))
        self.energy = energy
        self.kernel = build_kernel(cfg.sampler, cfg.step_size, cfg.noise_scale)
        self.last_terms: dict[str, float] = {}
        # The replay buffer lives in the state dict, so a resumed run continues its chains.
        self.register_buffer("replay", self._uniform(cfg.buffer_size if cfg.init == "buffer" else 0,
                                                     torch.device("cpu"), torch.float32, None))

    @classmethod
    def from_config(cls, cfg: EnergyConfig, data_shape: tuple[int, ...]) -> "EnergyModel":
        """The training contract's constructor."""
        return cls(cfg, data_shape)

    # -- helpers ------------------------------------------------------------

    def _uniform(self, n: int, device, dtype, generator) -> torch.Tensor:
        lo, hi = self.cfg.init_range
        u = torch.rand(n, self.dim, generator=generator, device=device, dtype=dtype)
        return lo + (hi - lo) * u

    def flatten(self, batch: torch.Tensor, name: str = "batch") -> torch.Tensor:
        """``(batch, *data_shape) -> (batch, dim)``; ``ValueError`` naming ``name`` on a bad shape."""
        if not isinstance(batch, torch.Tensor) or not batch.is_floating_point():
            raise ValueError(f"{name} must be a floating-point tensor of shape (batch, "
                             f"{', '.join(map(str, self.data_shape))})")
        if tuple(batch.shape[1:]) != self.data_shape or batch.shape[0] < 1:
            raise ValueError(f"{name} must have shape (batch, {', '.join(map(str, self.data_shape))}); "
                             f"got {tuple(batch.shape)}")
        if not torch.isfinite(batch).all():
            raise ValueError(f"{name} must be finite")
        return batch.reshape(batch.shape[0], self.dim)

    def log_prob_unnormalized(self, x: torch.Tensor) -> torch.Tensor:
        """f_theta(x) = log p_theta(x) + log Z_theta for flattened ``x: (..., dim) -> (...)``."""
        return self.energy(x)

    def target(self):
        """The EBM as a sampler target over ``(chains, dim)`` (score clipped if configured).

        Valid for the current parameters only: rebuild it (and re-``init`` the
        kernel) after every optimizer step.
        """
        t = EnergyTarget(self.log_prob_unnormalized)
        return ClippedScore(t, self.cfg.score_clip) if self.cfg.score_clip > 0 else t

    def _project(self, x: torch.Tensor) -> torch.Tensor:
        return x.clamp(*self.cfg.init_range) if self.cfg.clamp else x

    @contextlib.contextmanager
    def _frozen(self):
        """Eval mode and no parameter gradients for the block, then the previous mode.

        In eval mode spectral norm's power iteration is frozen, so a sampler sees
        one fixed density for a whole chain. The core still takes scores with
        autograd on x (it enables grad locally).
        """
        was_training = self.training
        self.eval()
        try:
            with torch.no_grad():
                yield
        finally:
            self.train(was_training)

    def _chains(self, x0: torch.Tensor, num_steps: int, generator, kernel=None):
        """Run the configured (or given) kernel on the frozen EBM."""
        with self._frozen():
            x, report = run_chains(kernel or self.kernel, self.target(), x0, num_steps, generator)
        return self._project(x), report

    def _report(self, report, where: str) -> None:
        """Chain diagnostics into ``last_terms``; warn on divergences and very low acceptance."""
        self.last_terms.update(accept_rate=report.accept_rate, divergent_frac=report.divergent_frac)
        if report.divergent_frac > 0:
            warnings.warn(f"EBM {where}: {report.divergent_frac:.1%} of {self.cfg.sampler} chains "
                          f"diverged (non-finite step); model.step_size={self.cfg.step_size} is "
                          "too large for this energy", RuntimeWarning, stacklevel=3)
        if self.cfg.sampler in ("mh", "mala") and report.accept_rate < self.cfg.min_accept:
            warnings.warn(f"EBM {where}: {self.cfg.sampler} acceptance {report.accept_rate:.2g} is "
                          f"below model.min_accept={self.cfg.min_accept}: the negatives barely move; "
                          "lower model.step_size", RuntimeWarning, stacklevel=3)

    # -- negatives and the loss ------------------------------------------------

    def negatives(self, x_data: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """Negative samples ``(m, dim)`` for a flattened data batch ``(n, dim)``, no autograd history.

        Starts from uniform noise, from the batch, or from the replay buffer
        (restarting each chain from noise with probability ``reinit_prob``),
        runs ``mcmc_steps`` of the kernel, writes the chains back to the buffer.
        """
        cfg, dev, dtype = self.cfg, x_data.device, x_data.dtype
        g = generator
        m = cfg.num_negatives or x_data.shape[0]
        idx = None
        if cfg.init == "noise":
            x0 = self._uniform(m, dev, dtype, g)
        elif cfg.init == "data":
            x0 = x_data[torch.randint(x_data.shape[0], (m,), generator=g, device=dev)]
        else:
            idx = torch.randint(cfg.buffer_size, (m,), generator=g, device=dev)
            restart = torch.rand(m, generator=g, device=dev) < cfg.reinit_prob
            x0 = torch.where(restart[:, None], self._uniform(m, dev, dtype, g),
                             self.replay[idx].to(dtype))
        x, report = self._chains(x0.detach(), cfg.mcmc_steps, g)
        self._report(report, "negative sampling")
        if idx is not None:
            self._write_replay(idx, x.to(self.replay.dtype))
        return x

    def _write_replay(self, idx: torch.Tensor, x: torch.Tensor) -> None:
        """Write chains ``x: (m, dim)`` to rows ``idx: (m,)`` of the replay buffer.

        Under data parallelism (an initialized ``torch.distributed`` group, in
        training) every process draws its own rows and chains, and DDP would
        overwrite the others' buffers with rank 0's at the next forward. So the
        writes are shared on purpose: all processes gather every rank's
        ``(idx, x)`` and apply them in rank order (a row two ranks drew takes the
        higher rank's chain), which keeps one identical buffer everywhere -- the
        buffer a single process drawing all the rows would hold -- and lets rank
        0's checkpoint carry all of it.
        """
        if self.training and dist.is_available() and dist.is_initialized() \
                and dist.get_world_size() > 1:
            world = dist.get_world_size()
            all_idx = [torch.empty_like(idx) for _ in range(world)]
            all_x = [torch.empty_like(x) for _ in range(world)]
            dist.all_gather(all_idx, idx.contiguous())
            dist.all_gather(all_x, x.contiguous())
            for rows, chains in zip(all_idx, all_x):
                self.replay[rows] = chains
        else:
            self.replay[idx] = x

    def loss(self, batch: torch.Tensor, negatives: torch.Tensor | None = None,
             generator: torch.Generator | None = None) -> torch.Tensor:
        """The CD loss (``cd_loss``) of a data batch ``(batch, *data_shape)``, a scalar.

        ``negatives``: optional fixed negatives ``(m, *data_shape)`` (detached);
        otherwise drawn by ``negatives``. Per-term floats go to ``last_terms``.
        Exploding energies (``energies_exploded``) give +inf and a ``RuntimeWarning``.
        """
        x = self.flatten(batch)
        self.last_terms = {}
        if negatives is None:
            neg = self.negatives(x, generator)
        else:
            ### BEGIN SOLUTION ebm.2
            neg = self.flatten(negatives, "negatives").detach()
            ### END SOLUTION
            #: # TODO(ebm.2): the given negatives, flattened, with no autograd history.
            #: raise NotImplementedError("ebm.2")
        # One forward pass over both sets: one spectral-norm power iteration, the same weights for both.
        f = self.log_prob_unnormalized(torch.cat([x, neg.to(x.dtype)]))
        f_data, f_neg = f[: x.shape[0]], f[x.shape[0]:]
        loss = cd_loss(f_data, f_neg, self.cfg.energy_reg)
        reason = energies_exploded(f.detach(), self.cfg.max_energy)
        if reason is not None:
            warnings.warn(reason, RuntimeWarning, stacklevel=2)
            self.last_terms["exploded"] = 1.0
            # +inf keeps the graph (backward still runs) and trips the loop's non-finite check.
            loss = loss + math.inf
        self.last_terms.update(cd=(f_neg.mean() - f_data.mean()).item(),
                               f_data=f_data.mean().item(), f_neg=f_neg.mean().item())
        return loss

    # -- evaluation, importance, sampling -------------------------------------------

    @torch.no_grad()
    def log_relative_importance(self, x: torch.Tensor, x_prime: torch.Tensor) -> torch.Tensor:
        """log p(x) / p(x') = f(x) - f(x'): Z_theta cancels. ``(batch, *data_shape) -> (batch,)``."""
        return (self.log_prob_unnormalized(self.flatten(x, "x"))
                - self.log_prob_unnormalized(self.flatten(x_prime, "x_prime")))

    def relative_importance(self, x: torch.Tensor, x_prime: torch.Tensor) -> torch.Tensor:
        """exp(f(x) - f(x')) = p(x) / p(x'), ``(batch,)``."""
        return torch.exp(self.log_relative_importance(x, x_prime))

    @property
    def grid_box(self) -> tuple[float, float, float, float]:
        """``(xmin, xmax, ymin, ymax)``: the square ``init_range^2`` of the 2-D grid metrics."""
        lo, hi = self.cfg.init_range
        return (lo, hi, lo, hi)

    def density_grid(self, resolution: int | None = None) -> torch.Tensor:
        """exp(f) normalized on the grid cells (``metrics.density_grid``), ``(R, R)`` in
        ``[ix, iy]`` order; 2-D data only."""
        if self.dim != 2:
            raise ValueError(f"grid evaluation needs 2-D data; data_shape is {self.data_shape}")
        with self._frozen():
            # float64 softmax: cells far below the modes keep a tiny, non-zero mass
            return density_grid(lambda x: self.log_prob_unnormalized(x).double(), self.grid_box,
                                resolution or self.cfg.grid_resolution,
                                device=next(self.parameters()).device)

    @torch.no_grad()
    def evaluate(self, batch: torch.Tensor) -> dict[str, float]:
        """Held-out metrics on ``(batch, *data_shape)``.

        Always ``f_data`` (mean f on the batch). For 2-D data, ``grid_nll``:
        -mean log q(x) with q = exp(f) normalized on the grid (a held-out
        negative log-likelihood, nats), and with ``grid_reference`` set,
        ``grid_kl`` = KL(true || model) on the grid (``ebm_eval``).
        """
        x = self.flatten(batch)
        with self._frozen():
            f = self.log_prob_unnormalized(x)
            out = {"f_data": f.mean().item()}
            if self.dim == 2:
                out.update(grid_metrics(self.log_prob_unnormalized, f, self.cfg.init_range,
                                        self.cfg.grid_resolution, self.cfg.grid_reference,
                                        device=x.device))
        return out

    def _initial(self, n: int, device, dtype, g) -> torch.Tensor:
        if self.cfg.sample_from == "buffer" and self.replay.shape[0] > 0:
            idx = torch.randint(self.replay.shape[0], (n,), generator=g, device=device)
            return self.replay[idx].to(dtype)
        return self._uniform(n, device, dtype, g)

    def sample(self, n: int, generator: torch.Generator | None = None, num_steps: int | None = None,
               kernel=None) -> torch.Tensor:
        """``n`` samples ``(n, *data_shape)``: ``num_steps`` (default ``sample_steps``) steps
        of ``kernel`` (default: the configured sampler) from noise or the buffer."""
        if not (isinstance(n, int) and n >= 1):
            raise ValueError(f"n must be an int >= 1, got {n!r}")
        p = next(self.parameters())
        g = generator
        x0 = self._initial(n, p.device, p.dtype, g)
        x, report = self._chains(x0, num_steps or self.cfg.sample_steps, g, kernel)
        self._report(report, "sampling")
        return x.reshape(n, *self.data_shape)

    def sample_with(self, kernel, n: int, num_samples: int = 1, warmup: int = 200, adapt="auto",
                    x0: torch.Tensor | None = None, generator: torch.Generator | None = None,
                    progress: bool = False):
        """Sample the trained EBM with any kernel of the core through ``samplers.sample``.

        ``x0``: ``(n, *data_shape)`` starting points (default: from noise or the
        buffer). Returns the core's ``SampleResult`` (draws ``(num_samples, n, dim)``,
        acceptance, divergences, timestamps); reshape draws with ``data_shape``.
        """
        from diffusion_course.samplers import sample as core_sample

        p = next(self.parameters())
        g = generator
        start = self._initial(n, p.device, p.dtype, g) if x0 is None else self.flatten(x0, "x0")
        with self._frozen():
            return core_sample(kernel, self.target(), start.detach(), num_samples=num_samples,
                               warmup=warmup, adapt=adapt, generator=g, progress=progress)
