"""Markov-chain rendering in primary sample space: bootstrap, chains, expected-value splats.

The loop behind the ``pssmlt``, ``mala_pss`` and ``hmc_pss`` integrators
(their kernels: ``pss_kernels.py``; the target and mutation: ``pss.py``).
Like PBRT's MLT it sits beside the pixel loop: chains splat wherever their
paths land on the film.

1. *Bootstrap.* ``N`` independent camera paths (whole stratified passes over
   the film) estimate the normalisation ``b = integral of c(u) du``, the mean
   luminance of a path value, with its standard error from the spread of the
   per-pass means (or, with fewer than 8 passes, the conservative i.i.d.
   error). The chains start at bootstrap paths resampled in proportion to
   ``c`` (sampling-importance resampling), so they start close to the
   stationary density ``c / b`` and start-up bias is small (Veach 1997, 11.3.1).
   With ``MCMCOptions.film_balance`` (the default) the first half of the passes
   sets a weight per pixel (:func:`film_weight`) and the target becomes
   ``c = luminance * weight``; b comes from the other half.
2. *Chains.* All chains step together, a tensor dimension; every iteration
   runs the schedule's next core kernel (``samplers.MetropolisHastings``,
   ``MALA`` or ``HMC``).
3. *Splats.* Each iteration splats both the current state ``x`` and the
   proposal ``y``, weighted by the kernel's per-chain acceptance probability
   ``a`` (Kelemen et al. 2002, Sec. 4; Veach 1997, Sec. 11.5 "expected values"):
   ``(1 - a) h(x) + a h(y)`` with ``h(u) = value(u) / c(u)`` at its pixel. The
   image is ``b * num_pixels / M`` times the sum over the ``M = chains *
   iterations`` steps; on the luminance target its luminance sums to
   ``b * num_pixels`` exactly and the chains only distribute it over the film
   (with the film weight, the weighted luminance does). With ``MCMCOptions.large_step_mis``
   (the default) every large step's proposal is also splatted as an independent
   path-tracing sample, and the two estimators are combined by multiple
   importance sampling (Kelemen et al. 2002, Sec. 5; :func:`large_step_mis_weights`).
4. *Diagnostics.* Per-chain acceptance, the fraction of chains that did not
   move for ``K`` consecutive iterations (``stuck_iterations``; the failure
   PSSMLT users meet on hard scenes), and start-up bias: the shift of the
   chains' mean ``log c`` over about their first quarter of iterations against
   the rest, with its z-score over chains (per-chain sums are kept in blocks of
   doubling length, iterations ``[2^k - 1, 2^(k+1) - 1)``, so the split needs no
   advance knowledge of the run's length and no per-iteration storage).

A scene with no light path at all has ``b = 0``: the result is a black
image, with a message saying so, and no chain runs.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, replace

import torch

from diffusion_course.samplers import MetropolisHastings, State

from .film import relative_mse, splat, stratified_film
from .pss import KelemenMutation, LargeStepRecord, PSSTarget, wrap_unit
from .options import resolve_options
from .pss_kernels import MCMCOptions, Schedule
from .render import RenderResult, _cpu_seconds

__all__ = ["Bootstrap", "ChainStats", "MarkovRenderResult", "normalisation", "film_weight", "bootstrap",
           "expected_value_weights", "large_step_mis_weights", "run_chains", "render_markov"]


# -- bootstrap ----------------------------------------------------------------------

@dataclass
class Bootstrap:
    """``b`` and its standard error ``b_se`` from ``paths`` independent paths; ``u (chains, D)``
    the chains' starting points (``None`` when ``b = 0``); ``zero_fraction`` of paths with c = 0."""

    b: float
    b_se: float
    paths: int
    zero_fraction: float
    u: torch.Tensor | None


def normalisation(c: torch.Tensor, passes: int) -> tuple[float, float]:
    """``(b, b_se)``: the mean of the luminances ``c (passes * num_pixels,)`` and its error.

    ``b`` estimates ``integral of c(u) du`` (Kelemen et al. 2002, Sec. 4), zeros included.
    With 8 passes or more the error is the spread of the per-pass means over
    ``sqrt(passes)`` (each pass is one stratified film sample per pixel); with fewer,
    the i.i.d. error ``std(c) / sqrt(n)``, an upper bound on the stratified one.
    """
    ### BEGIN SOLUTION pssmlt.3
    n = c.numel()
    b = float(c.mean())
    if passes >= 8:     # the per-pass means are i.i.d.: their spread is the stratified error
        per_pass = c.reshape(passes, -1).mean(1)
        b_se = float(per_pass.std() / math.sqrt(passes))
    else:               # i.i.d. error: an upper bound on the stratified one
        b_se = float(c.std() / math.sqrt(n)) if n > 1 else math.inf
    return b, b_se
    ### END SOLUTION
    #: # TODO(pssmlt.3): b is the mean of c (zeros included); its standard error from the per-pass
    #: # means when passes >= 8, else std(c) / sqrt(n) (inf for a single path).
    #: raise NotImplementedError("pssmlt.3")


def film_weight(film: torch.Tensor, c: torch.Tensor, camera, passes: int) -> torch.Tensor | None:
    """``(H * W,)`` weights ``L0 / sqrt(L^2 + (L0 / 2)^2)`` from ``passes`` stratified passes of
    paths landing at ``film (N, 2)`` with luminance ``c (N,)``; ``None`` if all ``c`` are 0.

    ``L`` is each pixel's mean luminance over the passes, blurred over its 3 x 3
    neighbours (a few paths per pixel are noisy), ``L0`` the film's mean. A chain on
    ``lum * weight`` spends its time on the film in proportion to ``L / sqrt(L^2 + (L0/2)^2)``:
    about evenly over pixels brighter than ``L0 / 2``, less on darker ones. The
    relative error of a pixel falls with the paths it gets whatever its brightness,
    so an even share is what a relative error wants; a chain on luminance alone spends
    half its steps on the light source in the Cornell box (0.7 % of its pixels). Dark
    pixels keep a share (the floor ``L0 / 2``: a pool floor the bootstrap found black
    gets the largest weight). Dimensionless: scaling the radiance scales ``c`` alone.
    """
    cam = camera
    img = torch.zeros(cam.num_pixels, dtype=torch.float64, device=c.device)
    img.index_add_(0, cam.pixel_index(film), c.double())
    img = img / passes
    l0 = float(img.mean())
    if not l0 > 0:
        return None
    blur = torch.nn.functional.avg_pool2d(img.reshape(1, 1, cam.height, cam.width), 3, stride=1,
                                          padding=1, count_include_pad=False).reshape(-1)
    return (l0 / torch.sqrt(blur ** 2 + (0.5 * l0) ** 2)).to(c.device, torch.float32)


def bootstrap(target: PSSTarget, num_paths: int, chains: int, generator: torch.Generator,
              batch_paths: int = 1 << 16, balance: bool = False) -> Bootstrap:
    """Trace whole stratified passes of at least ``num_paths`` paths; estimate b; pick the starts.

    Every pass puts one jittered film sample in each pixel (as ``render`` does),
    which removes the variance of where on the film a path lands from ``b``.
    ``balance``: the first half of the passes (at least one) sets the target's
    :attr:`~.pss.PSSTarget.film_weight` (:func:`film_weight`), and ``b`` comes from
    the other half alone (independent of the weight, so ``b`` stays unbiased); the
    starts are resampled from all passes. Off, or when the first half finds no
    light, every pass goes to ``b`` and the target is the luminance.
    """
    scene = target.scene
    cam, dev, dt = scene.camera, scene.device, scene.dtype
    passes = max(2 if balance else 1, math.ceil(num_paths / cam.num_pixels))
    with torch.no_grad():
        u = torch.rand(passes * cam.num_pixels, target.dim, generator=generator, device=dev, dtype=dt)
        u[:, :2] = stratified_film(cam, passes, generator, dev, dt)   # pass k: rows k*npix ...
        target.film_weight = None
        traced = [target.trace(chunk) for chunk in u.split(batch_paths)]
        c = torch.cat([t[3] for t in traced]).double()
        if balance:
            film = torch.cat([t[1] for t in traced])
            first = passes // 2
            split = first * cam.num_pixels
            weight = film_weight(film[:split], c[:split], cam, first)
            if weight is not None:
                target.film_weight = weight
                c = c * weight.double()[cam.pixel_index(film)]
        del traced
    start = c
    if target.film_weight is not None:     # b from the passes the weight did not see
        c, passes = c[split:], passes - first
    n = c.numel()
    b, b_se = normalisation(c, passes)
    zero = float((c == 0).double().mean())
    if not b > 0:
        return Bootstrap(0.0, b_se, n, zero, None)
    # Sampling-importance resampling: starts drawn in proportion to c (Veach 1997, 11.3.1),
    # from every pass: the more paths behind the starts, the less a rare bright one weighs
    # (on a caustic, one path can draw hundreds of chains).
    idx = torch.multinomial(start, chains, replacement=True, generator=generator)
    return Bootstrap(b, b_se, n, zero, u[idx.to(dev)])


# -- chains -------------------------------------------------------------------------

@dataclass
class ChainStats:
    """What the chains did: ``acceptance (chains,)`` mean acceptance probability per chain;
    ``stuck_fraction`` of chains that once stayed put ``stuck_iterations`` iterations in a row,
    ``stuck_at_end`` of those stuck at the end; ``startup_shift`` and ``startup_z``: mean
    ``log c`` over about the first quarter of the iterations minus over the rest, and its
    z-score over chains (NaN below 4 iterations); ``h_mean (chains, G * G, 3)`` each chain's
    mean splat ``value / c`` in each cell of a ``G x G`` grid over the film (``grid``), from
    which the image's mean over each cell, and its error, follow."""

    iterations: int
    chains: int
    acceptance: torch.Tensor
    stuck_iterations: int
    stuck_fraction: float
    stuck_at_end: float
    h_mean: torch.Tensor
    grid: int = 1
    startup_shift: float = math.nan
    startup_z: float = math.nan

    def ratio(self, cells: bool = False):
        """``(mean, standard error)`` of ``E_pi[value / c]``, ``(3,)``: the image mean over b;
        with ``cells``, of ``E_pi[value / c; cell]``, ``(G * G, 3)``.

        The error treats the chains as independent (they share only the bootstrap they
        were resampled from), so it is the spread of the chain means over sqrt(chains).
        """
        h = self.h_mean if cells else self.h_mean.sum(1)
        m = h.mean(0)
        se = h.std(0) / math.sqrt(self.chains) if self.chains > 1 else torch.full_like(m, math.inf)
        return m, se

    def summary(self) -> str:
        a = self.acceptance
        return (f"{self.chains} chains x {self.iterations} iterations; acceptance mean "
                f"{float(a.mean()):.3f} (chain min {float(a.min()):.3f}); "
                f"{100 * self.stuck_fraction:.1f}% of chains stuck >= {self.stuck_iterations} "
                f"iterations ({100 * self.stuck_at_end:.1f}% at the end); start-up shift of "
                f"mean log c {self.startup_shift:.3g} (z = {self.startup_z:.2f})")


def expected_value_weights(a: torch.Tensor, c_x: torch.Tensor, c_y: torch.Tensor):
    """Splat weights ``(w_x, w_y)``, each ``(chains,)`` float64, of the state and the proposal.

    Expected values (Kelemen et al. 2002, Sec. 4; Veach 1997, Sec. 11.5): both are
    splatted, ``(1 - a) h(x) + a h(y)`` with ``h = value / c``, so the weights are
    ``(1 - a) / c(x)`` and ``a / c(y)``, the latter 0 where ``c(y) = 0`` (there
    ``a = 0``). ``a``: the acceptance probability, float64; ``c_x``, ``c_y``: luminances.
    """
    ### BEGIN SOLUTION pssmlt.2
    w_x = (1.0 - a) / c_x.double()
    w_y = torch.where(c_y > 0, a / c_y.double().clamp_min(1e-300), 0.0)
    return w_x, w_y
    ### END SOLUTION
    #: # TODO(pssmlt.2): weight 1 - a for the current state and a for the proposal, each over its c
    #: # (the proposal's weight 0 where its c is 0).
    #: raise NotImplementedError("pssmlt.2")


def large_step_mis_weights(a: torch.Tensor, c_x: torch.Tensor, c_y: torch.Tensor,
                           large: torch.Tensor, b: float, p_large: float):
    """Splat weights ``(w_x, w_y)``, each ``(chains,)`` float64, with large steps combined by MIS.

    Two estimators of a pixel ``I = integral of f(u) du`` (``f``: the path's value
    at that pixel) share every iteration. The *chain* visits ``u`` with density
    ``c(u) / b``; its estimate is ``b f / c``, i.e. ``h = f / c`` scaled by b. The
    *large steps* are uniform draws, ``p_large`` of them per iteration on average;
    each is an independent path-tracing estimate ``f(y) / 1``. Over ``M``
    iterations the balance heuristic (Veach 1997, Sec. 9.2) with sample counts
    ``M`` (density ``c / b``) and ``p_large M`` (density 1) gives the weights

        w_chain(u) = (c(u) / b) / (c(u) / b + p_large),
        w_large(u) = p_large / (c(u) / b + p_large),     w_chain + w_large = 1,

    and each sample, of either kind, then contributes
    ``f(u) / (M (c(u) / b + p_large))``. In the units of ``h`` times ``b / M``
    (the image's scale): the chain's state and proposal, with expected values,
    weigh ``(1 - a) / (c(x) + p_large b)`` and ``a / (c(y) + p_large b)``, and a
    large step's proposal adds ``1 / (c(y) + p_large b)``, so ``w_y = (a + large) /
    (c(y) + p_large b)`` (Kelemen et al. 2002, Sec. 5). Unbiasedness: the large
    part's mean is ``b * p_large * integral of f / (c + p_large b) du =
    integral of w_large f``; the chain's, at stationarity, ``b * integral of
    (c / b) f / (c + p_large b) du = integral of w_chain f``; they sum to ``I``
    for any positive ``b`` used in the weights, so b's estimate only scales the
    chain's part, as without MIS. ``p_large`` is large steps per iteration (with
    gradient steps in the cycle: ``p_large`` times the share of Kelemen steps).
    ``p_large = 0`` gives :func:`expected_value_weights`. ``large``: ``(chains,)``
    bool, which proposals were large steps.
    """
    if p_large == 0.0:
        return expected_value_weights(a, c_x, c_y)
    pb = p_large * b
    w_x = (1.0 - a) / (c_x.double() + pb)
    w_y = (a + large.double()) / (c_y.double() + pb)
    return w_x, w_y


def _recording(cycle):
    """The cycle with each Kelemen MH kernel's proposal recording its large steps, and the
    mean number of large steps per iteration over the cycle."""
    swap = {}
    for k in cycle:
        if (id(k) not in swap and isinstance(k, MetropolisHastings)
                and isinstance(k.proposal, KelemenMutation) and k.proposal.p_large > 0):
            swap[id(k)] = MetropolisHastings(LargeStepRecord(k.proposal))
    new = [swap.get(id(k), k) for k in cycle]
    p = sum(k.proposal.p_large for k in new if isinstance(getattr(k, "proposal", None),
                                                           LargeStepRecord)) / len(new)
    return new, p


def run_chains(target: PSSTarget, schedule: Schedule, u0: torch.Tensor, generator: torch.Generator,
               iterations: int | None = None, deadline: float | None = None,
               stuck_iterations: int = 64, callback=None, grid: int = 4,
               large_step_b: float | None = None):
    """Run all chains from ``u0 (chains, D)``; return ``(accum (H * W, 3) float64, ChainStats)``.

    ``accum`` holds the expected-value splats of ``h = value / c`` (not yet
    scaled by ``b * num_pixels / M``). Stops after ``iterations`` or at
    ``deadline`` (``time.perf_counter()``), whichever comes first (at least one
    iteration). ``grid``: the cells of ``ChainStats.h_mean``.
    ``callback(accum, iteration, u)`` runs after every iteration
    (``u (chains, D)``: the chains' positions, in ``[0, 1)^D``).
    ``large_step_b``: b, to combine the large steps of the schedule's Kelemen
    kernels with the chains by MIS (:func:`large_step_mis_weights`); then the run
    ends on whole cycles of the schedule (the large steps' share is exact).
    """
    if iterations is None and deadline is None:
        raise ValueError("run_chains: give iterations or a deadline")
    cam = target.scene.camera
    chains = u0.shape[0]
    accum = torch.zeros(cam.num_pixels, 3, dtype=torch.float64, device=u0.device)
    cycle = schedule.kernels()
    p_eff = 0.0
    if large_step_b is not None:
        if not large_step_b > 0:
            raise ValueError(f"large_step_b: expected b > 0, got {large_step_b!r}")
        cycle, p_eff = _recording(cycle)
        if iterations is not None:
            iterations = math.ceil(iterations / len(cycle)) * len(cycle)
    with torch.no_grad():       # gradient kernels take their score in a local enable_grad
        state, current = None, None
        acc_sum = torch.zeros(chains, dtype=torch.float64, device=u0.device)
        run = torch.zeros(chains, dtype=torch.long, device=u0.device)
        longest = torch.zeros_like(run)
        h_sum = torch.zeros(chains * grid * grid, 3, dtype=torch.float64, device=u0.device)
        base = torch.arange(chains, device=u0.device).repeat(2) * grid * grid
        blocks = []             # per-chain sums of log c over iterations [2^k - 1, 2^(k+1) - 1)
        it, prev = 0, None
        x = u0
        while (iterations is None or it < iterations) and (
                it == 0 or deadline is None or time.perf_counter() < deadline
                or (p_eff > 0 and it % len(cycle))):
            kernel = cycle[it % len(cycle)]
            if kernel is not prev:  # another kernel: its own cached values at the current x
                if isinstance(kernel, MetropolisHastings) and state is not None:
                    state = State(x=x, log_prob=state.log_prob)   # MH caches log c only: known
                else:
                    state = kernel.init(x, target)
                if current is None:
                    current = (target.last_film, target.last_value, target.last_luminance)
                prev = kernel
            state, info = kernel.step(state, target, generator)
            y_film, y_value, y_c = target.last_film, target.last_value, target.last_luminance
            accepted, a = info.accepted, info.accept_prob.to(torch.float64)
            if schedule.gradient:   # MALA / HMC move on the plane: back onto the torus
                state = replace(state, x=wrap_unit(state.x))
            # A spot check on a few accepted rows (the whole batch would cost a full
            # gather of (chains, D) every iteration): a wrong last evaluation shows in all.
            probe = accepted.nonzero()[:8, 0]
            if probe.numel() and not torch.equal(target.last_u[probe], state.x[probe]):
                raise RuntimeError("run_chains: the kernel's last target evaluation was not its "
                                   "proposal; the splats would be wrong")
            x = state.x
            c_film, c_value, c_c = current
            if p_eff > 0:
                rec = getattr(kernel, "proposal", None)
                large = rec.large if isinstance(rec, LargeStepRecord) else torch.zeros_like(accepted)
                w_x, w_y = large_step_mis_weights(a, c_c, y_c, large, large_step_b, p_eff)
            else:
                w_x, w_y = expected_value_weights(a, c_c, y_c)
            h_x, h_y = c_value.double() * w_x[:, None], y_value.double() * w_y[:, None]
            films, hs = torch.cat([c_film, y_film]), torch.cat([h_x, h_y])
            splat(accum, cam, films, hs)
            cell = (films * grid).long().clamp(0, grid - 1)
            h_sum.index_add_(0, base + cell[:, 1] * grid + cell[:, 0], hs)
            sel = accepted[:, None]
            current = (torch.where(sel, y_film, c_film), torch.where(sel, y_value, c_value),
                       torch.where(accepted, y_c, c_c))
            acc_sum += a
            run = torch.where(accepted, 0, run + 1)
            longest = torch.maximum(longest, run)
            log_c = torch.log(current[2].double())
            if (it + 1) & it == 0:                  # it + 1 a power of two: a new block
                blocks.append(torch.zeros_like(log_c))
            blocks[-1] += log_c
            it += 1
            if callback is not None:
                callback(accum, it, x)
    stats = ChainStats(it, chains, acc_sum / it, stuck_iterations,
                       float((longest >= stuck_iterations).double().mean()),
                       float((run >= stuck_iterations).double().mean()),
                       h_sum.reshape(chains, grid * grid, 3) / it, grid)
    j = int(math.log2(it / 4 + 1)) if it >= 4 else 0   # blocks 0 .. j-1: 2^j - 1 <= it / 4
    if j >= 1 and chains > 1:
        n_first = 2 ** j - 1
        d = sum(blocks[:j]) / n_first - sum(blocks[j:]) / (it - n_first)
        se = float(d.std() / math.sqrt(chains))
        stats.startup_shift = float(d.mean())
        stats.startup_z = stats.startup_shift / se if se > 0 else math.nan
    return accum, stats


# -- the integrator -------------------------------------------------------------------

@dataclass
class MarkovRenderResult(RenderResult):
    """A :class:`~.render.RenderResult` with the bootstrap's ``b`` (and its error), the chain
    diagnostics, a ``message`` (set when something needs saying, e.g. ``b = 0``) and the
    number of chain steps ``evaluations``."""

    bootstrap: Bootstrap | None = None
    stats: ChainStats | None = None
    options: MCMCOptions | None = None
    message: str = ""
    evaluations: int = 0

    def image_mean(self, cells: bool = False):
        """``(mean, standard error)`` of the image's mean over pixels, each ``(3,)`` float64:
        ``b * E_pi[value / c]``, its error from b's and the chains' (independent) errors.
        With ``cells``: the means over the ``G x G`` film cells, ``(G * G, 3)`` (row-major)."""
        if self.stats is None:
            z = torch.zeros(3, dtype=torch.float64)
            return z, z + self.bootstrap.b_se
        r, se_r = self.stats.ratio(cells)
        if cells:               # a cell covers 1 / G^2 of the film
            r, se_r = r * self.stats.grid ** 2, se_r * self.stats.grid ** 2
        b, se_b = self.bootstrap.b, self.bootstrap.b_se
        return b * r, torch.sqrt((se_b * r) ** 2 + (b * se_r) ** 2)


def render_markov(scene, integ, spp: int | None = None, seconds: float | None = None, seed: int = 0,
                  reference=None, interval: float = 1.0, batch_paths: int = 1 << 16, features=None,
                  progress: bool = False, options: MCMCOptions | None = None,
                  snapshot=None) -> MarkovRenderResult:
    """Render with a Markov-chain integrator ``integ`` (its ``markov`` builds the schedule).

    ``spp``: chain steps per pixel (``spp * num_pixels`` steps in all, rounded
    up to whole iterations of all chains); ``seconds``: a wall-clock budget,
    bootstrap included. ``options``: an :class:`MCMCOptions` object, used as it is, or as
    ``render``'s (``options.resolve_options``: the scene's ``render.options.<integrator>``
    by default). Runs in this process (the chains are one batch); ``workers`` of
    ``render`` does not apply.
    ``snapshot(image (H, W, 3), seconds)``: called every ``interval`` seconds and at
    the end with the image so far (for measures other than relMSE, e.g. black pixels).
    """
    opts = options if isinstance(options, MCMCOptions) else resolve_options(integ, options, scene)
    cam, npix = scene.camera, scene.camera.num_pixels
    start, cpu0 = time.perf_counter(), _cpu_seconds()
    deadline = None if seconds is None else start + seconds
    gen = torch.Generator(device=scene.device).manual_seed(seed & 0xFFFFFFFFFFFF)
    target = (integ.target(scene, features=features) if getattr(integ, "target", None) is not None
              else PSSTarget(scene, nee=True, features=features))
    boot = bootstrap(target, opts.bootstrap, opts.chains, gen, batch_paths,
                     balance=opts.film_balance)
    if boot.u is None:
        msg = (f"{scene.name}/{integ.name}: no light path found in {boot.paths} bootstrap paths "
               "(b = 0): the image is black")
        warnings.warn(msg, stacklevel=2)
        image = torch.zeros(cam.height, cam.width, 3)
        curve = [] if reference is None else [{"seconds": time.perf_counter() - start, "spp": 0,
                                               "rel_mse": relative_mse(image, reference)}]
        return MarkovRenderResult(image, 0, boot.paths, time.perf_counter() - start, curve,
                                  _cpu_seconds() - cpu0, 1, stats=None, bootstrap=boot,
                                  options=opts, message=msg, evaluations=0)
    iterations = None if spp is None else math.ceil(spp * npix / opts.chains)
    if opts.max_iterations:
        iterations = min(iterations or opts.max_iterations, opts.max_iterations)
    scale_per_step = boot.b * npix / opts.chains
    curve, next_eval, bar = [], interval, None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=iterations, unit="it", desc=f"{scene.name}/{integ.name}")

    def image_of(accum, it):
        return (accum * (scale_per_step / it)).reshape(cam.height, cam.width, 3).float()

    def callback(accum, it, u):
        nonlocal next_eval
        if bar is not None:
            bar.update(1)
        elapsed = time.perf_counter() - start
        if (reference is not None or snapshot is not None) and elapsed >= next_eval:
            img = image_of(accum, it)
            if reference is not None:
                curve.append({"seconds": elapsed, "spp": it * opts.chains / npix,
                              "rel_mse": relative_mse(img, reference)})
            if snapshot is not None:
                snapshot(img, elapsed)
            next_eval = elapsed + interval

    try:
        accum, stats = run_chains(target, integ.markov(opts), boot.u, gen, iterations, deadline,
                                  opts.stuck_iterations, callback,
                                  large_step_b=boot.b if opts.large_step_mis else None)
    finally:
        if bar is not None:
            bar.close()
    image = image_of(accum, stats.iterations)
    used = time.perf_counter() - start
    steps = stats.iterations * opts.chains
    if reference is not None and (not curve or curve[-1]["spp"] != steps / npix):
        curve.append({"seconds": used, "spp": steps / npix, "rel_mse": relative_mse(image, reference)})
    if snapshot is not None:
        snapshot(image, used)
    msg = ""
    if stats.stuck_fraction > 0.5:
        msg = (f"{scene.name}/{integ.name}: {100 * stats.stuck_fraction:.0f}% of the chains stayed "
               f"put for {stats.stuck_iterations} iterations or more; try a larger p_large")
        warnings.warn(msg, stacklevel=2)
    return MarkovRenderResult(image, steps // npix, boot.paths + steps, used, curve,
                              _cpu_seconds() - cpu0, 1, stats=stats, bootstrap=boot,
                              options=opts, message=msg, evaluations=steps)
