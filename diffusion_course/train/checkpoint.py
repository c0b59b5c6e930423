"""Checkpoints: atomic, rotated, checksummed writes and verified loads with a fallback.

A checkpoint is written to a temporary file in the same folder and moved over
the old one with ``os.replace`` (``diffusion_course.atomic``): a run killed
mid-write leaves the previous checkpoint intact. The last ``keep`` are kept:
``checkpoint.pt`` is the newest, ``checkpoint.1.pt`` the one before, and so on;
the older ones move down just before the new one takes its place.

Each payload carries a SHA-256 digest of its contents (every tensor's bytes,
dtype and shape, every plain value's ``repr``), checked on load: torch's zip
reader catches a truncated or empty file, but not a flipped byte inside a
tensor. A file that cannot be read, is not a checkpoint, or fails its digest
raises ``CheckpointError`` naming the file and the reason; ``load_latest``
then falls back to the previous checkpoint with a warning.
"""

from __future__ import annotations

import hashlib
import os
import warnings
from pathlib import Path
from typing import Any

import torch

from ..atomic import atomic_write, atomic_write_bytes, atomic_write_text
from ..errors import CheckpointError

__all__ = ["atomic_write_bytes", "atomic_write_text", "save_checkpoint", "load_checkpoint",
           "load_latest", "checkpoint_paths", "remove_stale_temporaries", "payload_digest"]

# what a training checkpoint must hold (format 1 had no digest)
_REQUIRED = {"format": int, "config": dict, "model_name": str, "data_shape": list, "step": int,
             "model": dict, "optimizer": dict, "records": list}
# what rebuilding the model needs (a shipped model keeps no optimizer state)
_MODEL_REQUIRED = {k: _REQUIRED[k] for k in ("config", "model_name", "data_shape", "model")}


def payload_digest(obj: Any) -> str:
    """SHA-256 (hex) of a checkpoint payload's contents, independent of pickling details."""
    h = hashlib.sha256()

    def feed(o: Any) -> None:
        if isinstance(o, torch.Tensor):
            t = o.detach().cpu().contiguous().reshape(-1)
            h.update(f"T{t.dtype}{tuple(o.shape)}".encode())
            h.update(t.view(torch.uint8).numpy().tobytes())
        elif isinstance(o, dict):
            h.update(b"{")
            for k in sorted(o, key=repr):
                h.update(repr(k).encode())
                feed(o[k])
            h.update(b"}")
        elif isinstance(o, (list, tuple)):
            h.update(b"[")
            for v in o:
                feed(v)
            h.update(b"]")
        else:
            h.update(repr(o).encode())

    feed(obj)
    return h.hexdigest()


def checkpoint_paths(path: str | Path, keep: int) -> list[Path]:
    """``[checkpoint.pt, checkpoint.1.pt, ...]``: the ``keep`` names, newest first."""
    path = Path(path)
    return [path] + [path.with_name(f"{path.stem}.{i}{path.suffix}") for i in range(1, keep)]


def save_checkpoint(path: str | Path, payload: dict[str, Any], keep: int = 1) -> None:
    """``torch.save(payload + digest)`` to ``path`` atomically, keeping ``keep - 1`` older ones."""
    payload = {k: v for k, v in payload.items() if k != "sha256"}
    payload["sha256"] = payload_digest(payload)
    names = checkpoint_paths(path, keep)

    def rotate() -> None:  # oldest first, so nothing is overwritten before it has moved
        for older, newer in zip(reversed(names[1:]), reversed(names[:-1])):
            if newer.exists():
                os.replace(newer, older)

    atomic_write(path, lambda fh: torch.save(payload, fh), before_replace=rotate)


def _check_structure(path: Path, ckpt: Any, required: dict = _REQUIRED) -> None:
    if not isinstance(ckpt, dict):
        raise CheckpointError(f"checkpoint {str(path)!r}: not a training checkpoint "
                              f"(holds a {type(ckpt).__name__}, not a dict)")
    for key, kind in required.items():
        if not isinstance(ckpt.get(key), kind):
            raise CheckpointError(f"checkpoint {str(path)!r}: not a training checkpoint "
                                  f"({key!r} missing or not a {kind.__name__})")
    if not all(isinstance(v, torch.Tensor) for v in ckpt["model"].values()):
        raise CheckpointError(f"checkpoint {str(path)!r}: 'model' is not a state dict of tensors")


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu",
                    training: bool = False, model_only: bool = False) -> dict[str, Any]:
    """Load a checkpoint written by ``save_checkpoint`` (tensors and plain data only).

    A missing file is a ``ValueError``; a file that is empty, truncated or
    fails its digest is a ``CheckpointError``, and so is one that lacks the
    keys of a training run's checkpoint when ``training`` is true (with
    ``model_only``, just the keys that rebuild the model: config, name, data
    shape and weights).
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"checkpoint {str(path)!r} does not exist")
    if path.stat().st_size == 0:
        raise CheckpointError(f"checkpoint {str(path)!r} is empty (0 bytes)")
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as err:  # torch raises RuntimeError, EOFError, UnpicklingError, ...
        first = (str(err).strip().splitlines() or [""])[0][:100]
        raise CheckpointError(f"checkpoint {str(path)!r} cannot be read: truncated or not a "
                              f"checkpoint ({type(err).__name__}{': ' + first if first else ''})"
                              ) from None
    if training:
        _check_structure(path, ckpt, _MODEL_REQUIRED if model_only else _REQUIRED)
    if isinstance(ckpt, dict) and "sha256" in ckpt and payload_digest(
            {k: v for k, v in ckpt.items() if k != "sha256"}) != ckpt["sha256"]:
        raise CheckpointError(f"checkpoint {str(path)!r} is corrupt: its contents do not "
                              "match the SHA-256 digest written with them")
    return ckpt


def load_latest(path: str | Path, map_location: str | torch.device = "cpu"
                ) -> tuple[dict[str, Any], Path] | None:
    """The newest readable checkpoint among ``path``, ``path.1``, ... as ``(payload, file)``.

    An unreadable one is skipped with a ``RuntimeWarning`` naming it and the one
    used instead. Returns None when none exists; raises ``CheckpointError``
    when some exist and none can be read.
    """
    path = Path(path)
    def number(p: Path) -> str:
        return p.name[len(path.stem) + 1: len(p.name) - len(path.suffix)]

    olders = sorted((p for p in path.parent.glob(f"{path.stem}.*{path.suffix}")
                     if number(p).isdigit()), key=lambda p: int(number(p)))
    candidates = [p for p in [path, *olders] if p.is_file()]
    errors = []
    for cand in candidates:
        try:
            ckpt = load_checkpoint(cand, map_location, training=True)
        except CheckpointError as err:
            errors.append(str(err))
            continue
        if errors:
            warnings.warn(f"{'; '.join(errors)}; resuming from the older {str(cand)!r} "
                          f"(step {ckpt['step']}) instead", RuntimeWarning, stacklevel=2)
        return ckpt, cand
    if errors:
        raise CheckpointError("; ".join(errors) + " (no readable checkpoint left: delete "
                              "these files, or train again without --resume)")
    return None


def remove_stale_temporaries(folder: str | Path) -> list[Path]:
    """Delete ``.<name>.*.tmp`` files that an interrupted atomic write left in ``folder``."""
    folder = Path(folder)
    stale = sorted(folder.glob(".*.tmp")) if folder.is_dir() else []
    for p in stale:
        p.unlink(missing_ok=True)
    return stale
