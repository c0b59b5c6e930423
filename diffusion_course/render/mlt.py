"""Path-space Metropolis light transport: the integrator ``mlt`` (Veach & Guibas 1997).

Chains walk in path space with the target ``pi(x) = lum(f(x)) / b``, ``f`` the
measurement contribution of ``path_space.py`` and ``b = int lum(f) d mu``. The
image is ``b`` times the chains' histogram of ``f / lum(f)`` on the film:
pixel ``j`` gets ``num_pixels * b / M * sum f(x) / lum(f(x))`` over the ``M``
states that land in it. Phases, as in Veach's Fig. 11.3:

* **bootstrap** -- ``bootstrap`` paths of bidirectional path tracing
  (``bdpt.py``); every technique's weighted value ``w_s C_s`` is an importance
  weight for its path, so ``b`` is their mean (reported with its standard error)
  and the chains start from paths resampled in proportion to ``lum(w_s C_s)``;
* **mutate** -- each chain picks a mutation with the probabilities of
  :class:`MLTOptions` (``mlt_mutations.py``: bidirectional mutation, lens
  perturbation; ``mlt_chains.py``: lens, caustic and multi-chain perturbations
  through specular chains), the Metropolis test and the per-chain select are the
  core's (``samplers.rules``);
* **splat** -- expected values: the current path with weight ``1 - a`` and the
  proposal with ``a`` (Veach 1997, Sec. 11.5).

Chains are a tensor dimension; the only Python loops run over mutation kinds,
path lengths and vertices. Mirrors and glass are measured as ``path_specular.py``
says; on a scene without them the caustic and multi-chain perturbations are not
run (they need a specular chain) and the lens perturbation is ``mlt_mutations``'s.

Lights and normals. A path ends on an area light, a point light or the sun
(``path_space.light_ends``: a point light's vertex is its position, a delta
in position, the sun's the direction towards it, in solid angle). The
bidirectional mutation regenerates a deleted light end as a light subpath
starts (a point light with its selection probability, the sun's direction
in its cone, then the vertex after it by emission); no perturbation moves a
point light, and the lens and caustic perturbations keep the light end
where it is; a perturbation re-traced through a specular chain towards the
sun ends on the direction it leaves the scene in. Paths ending on a point
light right after a specular vertex are outside the chains' space (as they
are outside path tracing's): ``_outside_measure`` says why. Perturbed
shading normals are handled as the path tracer does: BSDFs are sampled and
evaluated about them, with the zero weight where the shading and geometric
sides disagree (``path_space._bsdf``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import torch

from ..samplers.rules import metropolis_accept, metropolis_log_ratio, select
from .bdpt import bdpt_dimension, bdpt_trace
from .options import IntegratorOptions
from .mlt_chains import caustic_perturbation, lens_chain_perturbation
from .mlt_mutations import (
    bidirectional_log_t,
    bidirectional_mutation,
    by_length,
    lens_perturbation,
    path_densities,
    split_allowed,
)
from .path_space import Path, light_ends, measurement_contribution
from .path_specular import generalized_contribution

__all__ = ["MLTOptions", "has_specular", "mlt_bootstrap", "mlt_step", "mlt_render", "luminance"]

_LUM = (0.2126, 0.7152, 0.0722)


def luminance(rgb: torch.Tensor) -> torch.Tensor:
    """Rec. 709 luminance ``(...)`` of ``(..., 3)``."""
    return rgb @ torch.tensor(_LUM, dtype=rgb.dtype, device=rgb.device)


@dataclass(frozen=True)
class MLTOptions(IntegratorOptions):
    """Settings of ``mlt`` (scene file ``render.options.mlt``, ``--option`` on the command
    line): ``chains``; ``bootstrap`` BDPT paths for the start and ``b``;
    mutation probabilities (normalized; a zero leaves the mutation out); ``max_delete``
    the most vertices a bidirectional mutation deletes or inserts; ``lens_sigma`` the lens
    (and multi-chain) perturbation's step in pixels; ``theta_min, theta_max`` the range of
    the caustic and multi-chain perturbations' rotation angle (radians). The caustic and
    multi-chain perturbations run only on scenes with mirrors or glass."""

    chains: int = 512
    bootstrap: int = 1 << 14
    p_bidirectional: float = 0.5
    p_lens: float = 0.5
    p_caustic: float = 0.25
    p_multichain: float = 0.25
    max_delete: int = 2
    lens_sigma: float = 2.0
    theta_min: float = 1e-4
    theta_max: float = 0.1

    def __post_init__(self):
        for name in ("chains", "bootstrap", "max_delete"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name}: expected a positive integer, got {v!r}")
        for name in ("p_bidirectional", "p_lens", "p_caustic", "p_multichain"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not 0 <= v < math.inf:
                raise ValueError(f"{name}: expected a probability >= 0, got {v!r}")
        if self.p_bidirectional + self.p_lens + self.p_caustic + self.p_multichain <= 0:
            raise ValueError("p_bidirectional, p_lens, p_caustic, p_multichain: at least one mutation "
                             "needs a positive probability")
        if not self.lens_sigma > 0:
            raise ValueError(f"lens_sigma: expected a positive number of pixels, got {self.lens_sigma!r}")
        if not 0 < self.theta_min < self.theta_max <= math.pi / 2:
            raise ValueError(f"theta_min, theta_max: expected 0 < theta_min < theta_max <= pi / 2, "
                             f"got {self.theta_min!r}, {self.theta_max!r}")

    def mutations(self, specular: bool = False) -> list[tuple[str, float]]:
        """``[(name, probability)]`` of the mutations run; ``specular`` whether the scene has
        mirrors or glass (without, the caustic and multi-chain perturbations are left out)."""
        kinds = [("bidirectional", self.p_bidirectional), ("lens", self.p_lens)]
        if specular:
            kinds += [("caustic", self.p_caustic), ("multichain", self.p_multichain)]
        kinds = [(n, p) for n, p in kinds if p > 0]
        total = sum(p for _, p in kinds)
        if total <= 0:
            raise ValueError("mlt: no mutation with a positive probability applies to this scene")
        return [(n, p / total) for n, p in kinds]


def has_specular(scene) -> bool:
    """Whether the scene has delta BSDFs (mirror, glass)."""
    return any(k in scene.features.materials for k in ("mirror", "dielectric"))


def _outside_measure(scene, prims, length):
    """``(C,)``: paths that end on a point light right after a specular vertex. In the measure
    of ``path_specular.py`` (free vertices after non-specular ones) such a light vertex would
    be determined by the chain, and a determined vertex lands on a given point with
    probability zero: these paths (a point light seen in a mirror, its caustics) are outside
    the chains' space, as they are outside path tracing's; only light tracing renders them."""
    k = length.clamp(min=1)
    last = prims.gather(1, (k - 1)[:, None]).squeeze(1)
    point, _, _ = light_ends(scene, last)
    before = prims.gather(1, (k - 2).clamp(min=0)[:, None]).squeeze(1)
    spec = scene.materials.delta[scene.prim_material[before.clamp(min=0)]] & (before >= 0) & (length >= 2)
    return point & spec


def _contribution(scene, points, prims, length):
    """``f (C, 3)`` of padded paths (zero where ``length`` is 0)."""
    f_of = generalized_contribution if has_specular(scene) else measurement_contribution

    def fn(rows, k):
        return (f_of(scene, Path(points[rows, :k], prims[rows, :k])),)
    return by_length(length, fn, [(points.shape[0], 3)], points.dtype)[0]


@dataclass
class ChainState:
    """Padded paths ``points (C, K, 3)``, ``prims (C, K)``, ``length (C,)`` and their cached
    ``f (C, 3)``, ``log_lum (C,)`` (the target's log density up to ``log b``) and vertex
    densities ``pc, pl (C, K + 1)`` and connectibility ``conn (C, K + 1)``
    (``mlt_mutations.path_densities``, for the transition densities)."""

    points: torch.Tensor
    prims: torch.Tensor
    length: torch.Tensor
    f: torch.Tensor
    log_lum: torch.Tensor
    pc: torch.Tensor
    pl: torch.Tensor
    conn: torch.Tensor


def _log_lum(f):
    lum = luminance(f.double())
    return torch.where(lum > 0, torch.log(lum.clamp_min(1e-300)), -math.inf)


def mlt_bootstrap(scene, config: MLTOptions, gen: torch.Generator):
    """Start states and ``b``: returns ``(state, b, b_se)``; ``state`` is ``None`` when no
    bootstrap path carries light (``b = 0``)."""
    kmax = scene.max_depth
    n = config.bootstrap
    u = torch.rand(n, bdpt_dimension(kmax), generator=gen, device=scene.device, dtype=scene.dtype)
    rec = []
    bdpt_trace(scene, u, record=rec)
    pts, prm, lens, wts = [], [], [], []
    per_path = torch.zeros(n, dtype=torch.float64, device=scene.device)
    point_spec = "point" in scene.features.emitters and has_specular(scene)
    for r in rec:
        k = r["s"] + r["t"] - 1
        w = luminance((r["value"] * r["weight"][:, None]).double())
        if point_spec:      # not in the chains' space: left out of b too (_outside_measure)
            w = torch.where(_outside_measure(scene, r["prims"], torch.full_like(r["rows"], k)), 0.0, w)
        keep = (w > 0).nonzero().squeeze(1)
        per_path.index_add_(0, r["rows"][keep], w[keep])
        p = r["points"].new_zeros(len(keep), kmax, 3)
        p[:, :k] = r["points"][keep]
        q = r["prims"].new_zeros(len(keep), kmax)
        q[:, :k] = r["prims"][keep]
        pts.append(p)
        prm.append(q)
        lens.append(torch.full((len(keep),), k, dtype=torch.long, device=scene.device))
        wts.append(w[keep])
    b = per_path.mean().item()
    b_se = per_path.std().item() / math.sqrt(n)
    weights = torch.cat(wts) if wts else torch.zeros(0, dtype=torch.float64, device=scene.device)
    if weights.numel() == 0 or not weights.sum() > 0:
        return None, 0.0, 0.0
    pick = torch.multinomial(weights, config.chains, replacement=True, generator=gen)
    points, prims, length = torch.cat(pts)[pick], torch.cat(prm)[pick], torch.cat(lens)[pick]
    f = _contribution(scene, points, prims, length)
    log_lum = _log_lum(f)
    pc, pl, conn = path_densities(scene, points, prims, length)
    # A resampled path whose f re-evaluates to zero (an edge grazed differently): redraw it
    # from the candidates that do re-evaluate positive.
    bad = ~torch.isfinite(log_lum)
    if bad.any():
        good = (~bad).nonzero().squeeze(1)
        if good.numel() == 0:
            return None, 0.0, 0.0
        fill = good[torch.randint(len(good), (int(bad.sum()),), generator=gen, device=good.device)]
        for x in (points, prims, length, f, log_lum, pc, pl, conn):
            x[bad] = x[fill]
    return ChainState(points, prims, length, f, log_lum, pc, pl, conn), b, b_se


def mlt_step(scene, state: ChainState, config: MLTOptions, gen: torch.Generator):
    """One Metropolis–Hastings step of every chain. Returns ``(state, proposal, info)``:
    ``proposal`` the proposed :class:`ChainState` (for the expected-value splat), ``info``
    per chain ``accept_prob``, ``accepted`` and ``kind`` (index into ``config.mutations()``).
    A proposal whose ``f`` or transition ratio is not finite is rejected and has ``f = 0``."""
    c = state.length.shape[0]
    dev = state.points.device
    specular = has_specular(scene)
    kinds = config.mutations(specular)
    theta = (config.theta_min, config.theta_max)
    probs = torch.tensor([p for _, p in kinds], dtype=torch.float64, device=dev)
    kind = torch.multinomial(probs, c, replacement=True, generator=gen) if len(kinds) > 1 \
        else torch.zeros(c, dtype=torch.long, device=dev)
    pts, prm, length = state.points.clone(), state.prims.clone(), state.length.clone()
    valid = torch.zeros(c, dtype=torch.bool, device=dev)
    moves = []
    for i, (name, _) in enumerate(kinds):
        rows = (kind == i).nonzero().squeeze(1)
        if rows.numel() == 0:
            continue
        xp, xq, xk = state.points[rows], state.prims[rows], state.length[rows]
        if name == "bidirectional":
            yp, yq, yk, ok, choice, _ = bidirectional_mutation(
                scene, xp, xq, xk, gen, config.max_delete, scene.max_depth)
        elif name == "lens" and not specular:
            (yp, yq, ok), yk, choice = lens_perturbation(scene, xp, xq, xk, gen, config.lens_sigma), xk, None
        elif name == "caustic":
            yp, yq, ok, choice = caustic_perturbation(scene, xp, xq, xk, gen, theta)
            yk = xk
        else:                             # lens or multi-chain through specular chains
            yp, yq, ok, choice = lens_chain_perturbation(scene, xp, xq, xk, gen, config.lens_sigma,
                                                         name == "multichain", theta)
            yk = xk
        pts[rows], prm[rows], length[rows], valid[rows] = yp, yq, yk, ok
        moves.append((name, rows, choice))
    # -- f and the vertex densities of all proposals at once --------------------------------
    v = valid.nonzero().squeeze(1)
    f = torch.zeros_like(state.f)
    f[v] = _contribution(scene, pts[v], prm[v], length[v])
    pc, pl, conn = torch.ones_like(state.pc), torch.ones_like(state.pl), torch.ones_like(state.conn)
    pc[v], pl[v], conn[v] = path_densities(scene, pts[v], prm[v], length[v])
    for name, rows, choice in moves:      # a split that cannot make y in mu~ is not proposed
        if name == "bidirectional" and specular:
            l, d, n, tc = choice
            allowed = split_allowed(conn[rows], l, n, length[rows], config.max_delete + 2)
            valid[rows] &= allowed.gather(1, tc[:, None]).squeeze(1)
    log_t = torch.zeros(c, dtype=torch.float64, device=dev)         # log T(y -> x) - log T(x -> y)
    for name, rows, choice in moves:
        if name == "bidirectional":
            l, d, n, _ = choice
            xk, yk = state.length[rows], length[rows]
            fwd = bidirectional_log_t(pc[rows], pl[rows], xk, l, d, n, config.max_delete, scene.max_depth,
                                      conn[rows] if specular else None)
            bwd = bidirectional_log_t(state.pc[rows], state.pl[rows], yk, l, n, d, config.max_delete,
                                      scene.max_depth, state.conn[rows] if specular else None)
            log_t[rows] = bwd - fwd
        elif name == "caustic":
            log_t[rows] = choice
        else:                 # the film step is symmetric; multi-chain adds its area terms
            log_t[rows] = torch.log(state.pc[rows, 1]) - torch.log(pc[rows, 1])
            if choice is not None:
                log_t[rows] += choice
    # A proposal with an undefined f or transition ratio (0 / 0, inf; -inf is a rejection
    # anyway) is rejected, and its f zeroed so that its expected-value splat (weight a = 0)
    # adds nothing rather than 0 * NaN.
    valid &= torch.isfinite(f).all(-1) & torch.isfinite(log_t)
    f = torch.where(valid[:, None], f, 0.0)
    log_lum = torch.where(valid, _log_lum(f), -math.inf)
    proposal = ChainState(pts, prm, length, f, log_lum, pc, pl, conn)
    # The core's Metropolis test: a non-finite ratio (an invalid proposal) is a rejection.
    log_ratio = metropolis_log_ratio(log_lum, state.log_lum, log_t, torch.zeros_like(log_t))
    log_u = torch.log(torch.rand(c, generator=gen, device=dev, dtype=torch.float64))
    accepted, accept_prob = metropolis_accept(log_ratio, log_u)
    new = ChainState(*(select(accepted, a, b) for a, b in zip(
        (pts, prm, length, f, log_lum, pc, pl, conn),
        (state.points, state.prims, state.length, state.f, state.log_lum, state.pc, state.pl,
         state.conn))))
    return new, proposal, {"accept_prob": accept_prob, "accepted": accepted, "kind": kind}


def _splat(accum, scene, state, weight):
    """Add ``weight * f / lum(f)`` at each path's film point (``weight (C,)``); a path that is
    the sun seen directly stores the direction to it as ``x_1``. A non-finite value raises
    ``FloatingPointError`` naming the chains instead of reaching the film."""
    x1 = state.points[:, 0]
    if "sun" in scene.features.emitters:
        x1 = torch.where((state.prims[:, 0] < 0)[:, None], scene.camera.position + x1, x1)
    film, vis, _, _, _ = scene.camera.project(x1)
    lum = luminance(state.f.double())
    w = torch.where((lum > 0) & vis, weight / lum.clamp_min(1e-300), 0.0)
    value = state.f.double() * w[:, None]
    bad = ~torch.isfinite(value).all(-1)
    if bool(bad.any()):
        rows = bad.nonzero().squeeze(1)[:4].tolist()
        raise FloatingPointError(f"mlt: a non-finite value would reach the film from chains {rows} "
                                 f"(f = {state.f[rows].tolist()}, weight = {weight[rows].tolist()})")
    accum.index_add_(0, scene.camera.pixel_index(film), value)


def mlt_render(scene, spp: int | None = None, seconds: float | None = None, seed: int = 0,
               options: MLTOptions | dict | None = None, reference: torch.Tensor | None = None,
               interval: float = 1.0, progress: bool = False):
    """Render with path-space MLT: ``spp`` mutations per pixel, or ``seconds`` of wall time.

    Returns a :class:`~.render.RenderResult` (``spp``: mutations per pixel; ``paths``:
    mutations) whose ``stats`` hold ``b``, its standard error, the acceptance per
    mutation and the fraction of chains that never moved. ``b = 0`` (no light path
    found by the bootstrap) gives a black image and says so in ``stats["message"]``.
    """
    from .film import relative_mse
    from .render import RenderResult
    if (spp is None) == (seconds is None):
        raise ValueError("render: give exactly one of spp or seconds")
    if spp is not None and (not isinstance(spp, int) or spp < 1):
        raise ValueError(f"spp: expected a positive integer, got {spp!r}")
    if seconds is not None and not seconds > 0:
        raise ValueError(f"seconds: expected a positive number, got {seconds!r}")
    cfg = MLTOptions.from_dict(options) if isinstance(options, dict) else (options or MLTOptions())
    cam = scene.camera
    npix = cam.num_pixels
    start, cpu0 = time.perf_counter(), time.process_time()
    gen = torch.Generator(device=scene.device).manual_seed(seed)
    accum = torch.zeros(npix, 3, dtype=torch.float64, device=scene.device)
    with torch.no_grad():
        state, b, b_se = mlt_bootstrap(scene, cfg, gen)
        stats = {"b": b, "b_se": b_se, "chains": cfg.chains}
        if state is None:
            stats["message"] = "mlt: the bootstrap found no path carrying light (b = 0): black image"
            img = accum.reshape(cam.height, cam.width, 3).float()
            return RenderResult(img, 0, 0, time.perf_counter() - start, [], time.process_time() - cpu0,
                                1, stats)
        rounds = None if spp is None else max(1, math.ceil(spp * npix / cfg.chains))
        moved = torch.zeros(cfg.chains, dtype=torch.bool, device=scene.device)
        kinds = cfg.mutations(has_specular(scene))
        acc = {name: [0.0, 0] for name, _ in kinds}
        curve, done, next_eval = [], 0, interval
        bar = None
        if progress:
            from tqdm import tqdm
            bar = tqdm(total=rounds, unit="round", desc=f"{scene.name}/mlt")
        while (rounds is not None and done < rounds) or (
                rounds is None and (done == 0 or time.perf_counter() - start < seconds)):
            state_old = state
            state, prop, info = mlt_step(scene, state, cfg, gen)
            a = info["accept_prob"]
            _splat(accum, scene, state_old, 1.0 - a)
            _splat(accum, scene, prop, a)
            moved |= info["accepted"]
            for i, (name, _) in enumerate(kinds):
                m = info["kind"] == i
                acc[name][0] += float(a[m].sum())
                acc[name][1] += int(m.sum())
            done += 1
            if bar is not None:
                bar.update(1)
            elapsed = time.perf_counter() - start
            if reference is not None and elapsed >= next_eval:
                img = (accum * (npix * b / (done * cfg.chains))).reshape(cam.height, cam.width, 3)
                curve.append({"seconds": elapsed, "spp": done * cfg.chains // npix,
                              "rel_mse": relative_mse(img.float(), reference)})
                next_eval = elapsed + interval
        if bar is not None:
            bar.close()
    img = (accum * (npix * b / (done * cfg.chains))).reshape(cam.height, cam.width, 3).float()
    seconds_used = time.perf_counter() - start
    if reference is not None:
        curve.append({"seconds": seconds_used, "spp": done * cfg.chains // npix,
                      "rel_mse": relative_mse(img, reference)})
    stats["acceptance"] = {k: (s / max(c, 1)) for k, (s, c) in acc.items()}
    stats["never_moved"] = float((~moved).float().mean())
    stats["rounds"] = done
    return RenderResult(img, done * cfg.chains // npix, done * cfg.chains, seconds_used, curve,
                        time.process_time() - cpu0, 1, stats)
