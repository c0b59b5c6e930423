"""The one training loop every model of the course uses.

``train(cfg)`` builds the model named in the config, draws minibatches from the
fixed train split, minimizes ``model.loss(batch)``, evaluates
``model.evaluate(test_batch)`` (and optionally the Fréchet digits distance of
its samples) every ``eval_every`` steps against training wall time, and writes
an atomic checkpoint (with ``metrics.csv``/``metrics.json``) every
``checkpoint_every`` steps (the last ``keep_checkpoints`` are kept, each with a
digest checked on load); ``curve.png`` is drawn when the run ends or stops.

A run stops with a ``DivergenceError`` (``NonFiniteLossError`` for NaN/inf,
``LossOutOfBandError`` for a loss far above its running band, see
``divergence.py``) and keeps the checkpoints written before the divergence.
A checkpoint is taken at its boundary but written only once the next step's
loss (the first computed with those weights) is finite and in band, so the
newest one on disk after a stop holds weights known to be good.
The learning-rate warm-up and decay are ``torch.optim.lr_scheduler``
schedulers and the weight average is ``torch.optim.swa_utils.AveragedModel``;
both are saved in the checkpoint.

Determinism and exact resume come from making every random choice a function
of ``(seed, step)`` rather than of a running stream:

* minibatch ``s`` is rows ``s*B ... s*B+B-1`` of the endless concatenation of
  per-epoch permutations, permutation ``e`` seeded by ``(seed, e)``;
* before step ``s`` the global torch generator is seeded with
  ``(seed, s, rank)``, so the noise a model draws inside ``loss`` (the VAE's
  reparameterization) depends on the step only;
* evaluation and sampling use their own fixed seeds.

So a checkpoint needs no generator state, and a run stopped at any step and
resumed ends with bit-identical weights on CPU. The caller's global generator
is restored afterwards (``torch.random.fork_rng``).

Under ``torchrun`` the model is wrapped in ``DistributedDataParallel``; every
process draws the same global batch and keeps its ``1/W`` slice, so the
averaged gradient equals the single-process gradient on the same batch.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import torch
import yaml
from torch import nn
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn
from tqdm.auto import tqdm

from diffusion_course.data import load_dataset
from diffusion_course.models.registry import build_model
from diffusion_course.errors import DivergenceError
from diffusion_course.train.checkpoint import (
    atomic_write_text,
    load_latest,
    remove_stale_temporaries,
    save_checkpoint,
)
from diffusion_course.train.config import RunConfig, to_dict
from diffusion_course.train.distributed import (
    DistInfo,
    all_mean,
    broadcast_flag,
    init_distributed,
    shutdown_distributed,
)
from diffusion_course.train.divergence import LossBand
from diffusion_course.train.schedule import build_optimizer, build_scheduler
from diffusion_course.train.logbook import plot_curves, write_metrics

__all__ = ["train", "TrainResult", "DivergenceError", "NonFiniteLossError", "LossOutOfBandError",
           "evaluate_model", "batch_indices"]

# Keys that may change between a run and its resumption without changing the weights.
_RESUMABLE = {"train.steps", "train.progress", "train.device", "train.eval_every",
              "train.checkpoint_every", "train.eval_size", "train.eval_batch_size",
              "train.fid_samples", "train.divergence_sigmas", "train.divergence_patience",
              "train.keep_checkpoints", "out_dir"}


class NonFiniteLossError(DivergenceError):
    """Raised when the loss or the gradient becomes NaN/inf; the last good
    checkpoint on disk is left untouched."""


class LossOutOfBandError(DivergenceError):
    """Raised when the training loss stays above its running band (``LossBand``);
    the last checkpoint written before the loss left the band is kept."""


@dataclass
class TrainResult:
    """What ``train`` returns: the trained model (EMA weights if kept), the log."""

    model: nn.Module
    records: list[dict]
    run_dir: Path
    step: int


# ----------------------------------------------------------------------------
# Seeds and batches
# ----------------------------------------------------------------------------
def _mix(*values: int) -> int:
    """A 63-bit seed from integers (splitmix64 rounds), so streams never overlap."""
    h = 0x9E3779B97F4A7C15
    for v in values:
        h = (h ^ (v & 0xFFFFFFFFFFFFFFFF)) * 0xBF58476D1CE4E5B9 & 0xFFFFFFFFFFFFFFFF
        h = (h ^ (h >> 31)) * 0x94D049BB133111EB & 0xFFFFFFFFFFFFFFFF
    return h & 0x7FFFFFFFFFFFFFFF


def _epoch_perm(n: int, seed: int, epoch: int, cache: dict) -> torch.Tensor:
    key = (n, seed, epoch)
    if key not in cache:
        if len(cache) > 2:
            cache.clear()
        cache[key] = torch.randperm(n, generator=torch.Generator().manual_seed(_mix(seed, 1, epoch)))
    return cache[key]


def batch_indices(step: int, batch_size: int, n: int, seed: int, cache: dict | None = None):
    """Row indices ``(batch_size,)`` of global minibatch ``step`` (a pure function).

    Consecutive steps walk through seeded per-epoch permutations of ``range(n)``,
    so every row is seen once per epoch.
    """
    cache = {} if cache is None else cache
    start = step * batch_size
    first, last = start // n, (start + batch_size - 1) // n
    perm = torch.cat([_epoch_perm(n, seed, e, cache) for e in range(first, last + 1)])
    offset = start - first * n
    return perm[offset: offset + batch_size]


# ----------------------------------------------------------------------------
# Pieces of the loop
# ----------------------------------------------------------------------------
class _LossModule(nn.Module):
    """Routes ``forward`` to ``model.loss`` so that DDP's hooks see the call."""

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, batch: torch.Tensor) -> torch.Tensor:
        return self.model.loss(batch)


def _device(name: str, info: DistInfo) -> torch.device:
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ValueError(f"train.device: {name!r} asked for but torch.cuda.is_available() "
                             "is False")
        if info.enabled:
            return torch.device(f"cuda:{info.local_rank}")
    if name == "mps" and not torch.backends.mps.is_available():
        raise ValueError("train.device: 'mps' asked for but it is not available")
    return torch.device(name)


def _to_unit(x: torch.Tensor, pixel_range: str) -> torch.Tensor:
    return ((x + 1.0) / 2.0 if pixel_range == "signed" else x).clamp(0.0, 1.0)


@torch.no_grad()
def evaluate_model(model: nn.Module, test: torch.Tensor, batch_size: int = 512,
                   seed: int = 0) -> dict[str, float]:
    """Mean of ``model.evaluate`` over ``test`` in chunks, weighted by chunk size.

    The global generator is seeded with ``seed`` first, so the same weights
    always give the same numbers. Returns ``{metric: float}``. A metric ``m``
    reported with its per-example mean square ``m_sq`` gets its standard error
    over the whole set, ``m_se = sqrt((mean(m^2) - mean(m)^2) / (n - 1))``, in
    place of the chunks' own (``m_sq`` is not returned).
    """
    was_training = model.training
    model.eval()
    torch.manual_seed(seed)
    sums: dict[str, float] = {}
    for chunk in test.split(batch_size):
        for k, v in model.evaluate(chunk).items():
            sums[k] = sums.get(k, 0.0) + float(v) * len(chunk)
    model.train(was_training)
    out = {k: v / len(test) for k, v in sums.items()}
    n = len(test)
    for key in [k for k in out if k.endswith("_sq") and k[:-3] in out]:
        m = key[:-3]
        var = max(out.pop(key) - out[m] ** 2, 0.0) * n / max(n - 1, 1)
        out[f"{m}_se"] = math.sqrt(var / n) if n > 1 else float("nan")
    return out


def _evaluate(cfg: RunConfig, model, test, device, step) -> dict[str, float]:
    t = cfg.train
    sub = test[: t.eval_size] if t.eval_size else test
    metrics = evaluate_model(model, sub.to(device), t.eval_batch_size, _mix(t.seed, 2))
    if t.fid_samples and cfg.data.name == "digits":
        from diffusion_course.fid import frechet_digits_distance

        model.eval()
        gen = torch.Generator(device=device).manual_seed(_mix(t.seed, 3))
        with torch.no_grad():
            samples = model.sample(t.fid_samples, generator=gen)
        model.train()
        metrics["fd"] = frechet_digits_distance(_to_unit(samples, cfg.data.pixel_range),
                                                _to_unit(test, cfg.data.pixel_range))
    return metrics


def _config_diff(saved: dict, now: dict) -> str | None:
    for section in ("model", "data", "train"):
        for key in sorted(set(saved.get(section, {})) | set(now.get(section, {}))):
            dotted = f"{section}.{key}"
            if dotted in _RESUMABLE:
                continue
            a, b = saved.get(section, {}).get(key), now.get(section, {}).get(key)
            if a != b:
                return f"{dotted} differs from the checkpoint ({a!r} there, {b!r} now)"
    steps = (saved.get("train", {}).get("steps"), now.get("train", {}).get("steps"))
    if now.get("train", {}).get("lr_schedule", "constant") != "constant" and steps[0] != steps[1]:
        return (f"train.steps differs from the checkpoint ({steps[0]!r} there, {steps[1]!r} now) "
                "and train.lr_schedule decays over train.steps")
    return None


# ----------------------------------------------------------------------------
# The loop
# ----------------------------------------------------------------------------
def train(cfg: RunConfig, resume: bool = False,
          callback: Callable[[int, dict], None] | None = None) -> TrainResult:
    """Train ``cfg.model_name`` on ``cfg.data`` as ``cfg.train`` says; write the run folder.

    ``resume=True`` continues from the newest readable checkpoint in
    ``out_dir`` (``checkpoint.pt``, else ``checkpoint.1.pt`` with a warning, ...)
    when one exists; its config must match, except steps, progress, device,
    intervals, evaluation sizes and the divergence settings, which do not
    change the weights. Without it a fresh run starts, replacing the folder's
    checkpoints (the command line refuses that unless ``--overwrite``).
    ``callback(step, info)`` is called after every step with
    ``{"loss": float}`` and, at evaluation steps, the new record.
    Raises ``NonFiniteLossError`` or ``LossOutOfBandError`` (both
    ``DivergenceError``, keeping the last good checkpoint) when training
    diverges, ``CheckpointError`` when no checkpoint in ``out_dir`` can be read.
    """
    info = init_distributed(cfg.train.device)
    cuda = cfg.train.device.startswith("cuda") and torch.cuda.is_available()
    try:
        with torch.random.fork_rng(devices=[torch.cuda.current_device()] if cuda else []):
            return _train(cfg, resume, callback, info)
    finally:
        shutdown_distributed(info)


def _prepare_run_dir(run_dir: Path, fresh: bool) -> None:
    """Create ``run_dir`` (a clear error if impossible), drop stale temporaries and,
    for a fresh run, the checkpoints of an earlier one (so no fallback finds them)."""
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ValueError(f"out_dir {str(run_dir)!r} cannot be created "
                         f"({err.strerror or type(err).__name__})") from None
    remove_stale_temporaries(run_dir)
    if fresh:
        ckpt = run_dir / "checkpoint.pt"
        for old in [ckpt, *run_dir.glob(f"{ckpt.stem}.*{ckpt.suffix}")]:
            if old.is_file() and (old == ckpt or old.name.split(".")[1].isdigit()):
                old.unlink()


def _train(cfg: RunConfig, resume: bool, callback, info: DistInfo) -> TrainResult:
    t = cfg.train
    if t.batch_size % info.world_size:
        raise ValueError(f"train.batch_size ({t.batch_size}) must be divisible by the number "
                         f"of processes ({info.world_size})")
    device = _device(t.device, info)
    train_x, test_x = load_dataset(cfg.data)
    data_shape = tuple(train_x.shape[1:])
    train_x = train_x.to(device)

    torch.manual_seed(_mix(t.seed, 0))  # parameter initialization
    model = build_model(cfg.model_name, cfg.model, data_shape).to(device)
    ema = None
    if t.ema_decay > 0:
        # Parameters only: a buffer (an EBM's replay buffer, a KL warm-up counter) is
        # state to carry over, not something to average, so it is copied after each step.
        ema = AveragedModel(model, multi_avg_fn=get_ema_multi_avg_fn(t.ema_decay),
                            use_buffers=False).requires_grad_(False)
        ema.update_parameters(model)  # the average starts at the initial weights
    optimizer = build_optimizer(cfg, model.parameters())
    scheduler = build_scheduler(cfg, optimizer)
    band = LossBand(t.divergence_sigmas, t.divergence_patience)
    run_dir = Path(cfg.out_dir)
    ckpt_path = run_dir / "checkpoint.pt"
    resolved = to_dict(cfg)

    step, wall, records, loss_acc = 0, 0.0, [], [0.0, 0]
    found = load_latest(ckpt_path, map_location=device) if resume else None
    if found is not None:
        ckpt, used = found
        diff = _config_diff(ckpt["config"], resolved)
        if diff:
            raise ValueError(f"cannot resume {used}: {diff}")
        model.load_state_dict(ckpt["model"])
        optimizer.load_state_dict(ckpt["optimizer"])
        if scheduler is not None and ckpt.get("scheduler") is not None:
            scheduler.load_state_dict(ckpt["scheduler"])
        if ema is not None:
            ema.module.load_state_dict(ckpt["ema"])
            ema.n_averaged.fill_(int(ckpt.get("ema_n") or ckpt["step"] + 1))
        if ckpt.get("band") is not None:
            band.load_state_dict(ckpt["band"])
        step, wall, records = ckpt["step"], ckpt["wall_time"], list(ckpt["records"])
        loss_acc = list(ckpt["loss_acc"])
    last_good = step if found is not None else None

    if info.is_main:
        _prepare_run_dir(run_dir, fresh=found is None)
        atomic_write_text(run_dir / "config.yaml", yaml.safe_dump(resolved, sort_keys=False))
    averaged = model if ema is None else ema.module

    def snapshot() -> dict:
        """The checkpoint of this moment, its tensors copied (it may be written later)."""
        if not info.is_main:  # only rank 0 writes; the others just track the step
            return {"step": step}
        return copy.deepcopy({
            "format": 2, "config": resolved, "model_name": cfg.model_name,
            "data_shape": list(data_shape), "step": step, "wall_time": wall,
            "model": model.state_dict(), "optimizer": optimizer.state_dict(),
            "scheduler": None if scheduler is None else scheduler.state_dict(),
            "ema": None if ema is None else ema.module.state_dict(),
            "ema_n": None if ema is None else int(ema.n_averaged),
            "band": band.state_dict(), "records": records, "loss_acc": loss_acc})

    def save(payload: dict) -> None:
        nonlocal last_good
        if info.is_main:
            save_checkpoint(ckpt_path, payload, keep=t.keep_checkpoints)
            write_metrics(run_dir, payload["records"])
        last_good = payload["step"]

    def plot() -> None:  # once per session: a figure costs more than many steps
        if info.is_main:
            plot_curves(run_dir, records, title=f"{cfg.model_name} on {cfg.data.name}")

    def log_eval() -> dict:
        rec = {"step": step, "wall_time": round(wall, 4),
               "train_loss": loss_acc[0] / loss_acc[1] if loss_acc[1] else None}
        if info.is_main:
            rec.update(_evaluate(cfg, averaged, test_x, device, step))
        loss_acc[:] = [0.0, 0]
        records.append(rec)
        return rec

    def stop(error: type[DivergenceError], what: str) -> None:
        bar.close()
        if info.is_main and records:
            write_metrics(run_dir, records)
            plot()
        where = (f"the last good checkpoint {ckpt_path} (step {last_good}) is kept"
                 if last_good is not None else "no checkpoint had been written yet")
        raise error(f"{what}; training stopped and {where}. Lower train.lr, or set "
                    "train.grad_clip.")

    if step == 0:
        log_eval()
    wrapped = _LossModule(model)
    if info.enabled:
        ids = [device.index] if device.type == "cuda" else None
        wrapped = nn.parallel.DistributedDataParallel(wrapped, device_ids=ids)
    params = [p for p in model.parameters() if p.requires_grad]
    cache: dict = {}
    local = t.batch_size // info.world_size
    bar = tqdm(total=t.steps, initial=step, disable=not (t.progress and info.is_main),
               desc=f"train {cfg.model_name}", dynamic_ncols=True)
    model.train()
    pending = None  # the checkpoint of the last boundary, written at the next in-band loss
    seg_start = time.perf_counter()
    while step < t.steps:
        torch.manual_seed(_mix(t.seed, 4, step, info.rank))
        idx = batch_indices(step, t.batch_size, len(train_x), t.seed, cache)
        batch = train_x[idx[info.rank * local: (info.rank + 1) * local].to(device)]
        loss = wrapped(batch)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if t.grad_clip:
            grad_norm = torch.nn.utils.clip_grad_norm_(params, t.grad_clip)
        else:
            grad_norm = torch.nn.utils.get_total_norm([p.grad for p in params if p.grad is not None])
        mean_loss = all_mean(loss.detach(), info).item()
        bad_loss = not math.isfinite(mean_loss)
        bad = bad_loss or not bool(torch.isfinite(grad_norm))
        if broadcast_flag(bad, info, device):
            stop(NonFiniteLossError,
                 f"non-finite {'loss' if bad_loss else 'gradient'} at step {step} (loss "
                 f"{mean_loss:.4g}, gradient norm {float(grad_norm):.4g})")
        # mean_loss is the same number on every process, so all of them stop together
        if band.update(mean_loss):
            stop(LossOutOfBandError,
                 f"training loss diverged at step {step}: {mean_loss:.4g} is {band.describe()}")
        if pending is not None:
            # A checkpoint is written once the weights it holds have given an in-band
            # loss (this step's), so the one kept after a divergence is a good one.
            if band.streak == 0:
                start = time.perf_counter()
                save(pending)
                seg_start += time.perf_counter() - start  # writing is not training time
            pending = None
        optimizer.step()
        if scheduler is not None:
            scheduler.step()
        if ema is not None:
            ema.update_parameters(model)
            with torch.no_grad():
                for be, bm in zip(ema.module.buffers(), model.buffers()):
                    be.copy_(bm)
        step += 1
        loss_acc[0] += mean_loss
        loss_acc[1] += 1
        bar.update(1)
        if step % 10 == 0:
            bar.set_postfix(loss=f"{mean_loss:.4g}", refresh=False)
        event = {"loss": mean_loss}
        boundary = step % t.eval_every == 0 or step % t.checkpoint_every == 0 or step == t.steps
        if boundary:
            if device.type == "cuda":
                torch.cuda.synchronize(device)
            wall += time.perf_counter() - seg_start
            if step % t.eval_every == 0 or step == t.steps:
                event["record"] = log_eval()
            if step % t.checkpoint_every == 0 or step == t.steps:
                if step == t.steps:
                    save(snapshot())  # no later loss to wait for: the run is done
                else:
                    pending = snapshot()
            seg_start = time.perf_counter()
        if callback is not None:
            callback(step, event)
    bar.close()
    plot()
    return TrainResult(model=averaged, records=records, run_dir=run_dir, step=step)
