"""The optimizer and the learning-rate schedule a ``TrainConfig`` asks for.

Both come from torch: ``torch.optim`` optimizers and ``torch.optim.lr_scheduler``
schedulers (``LinearLR`` for the warm-up, ``CosineAnnealingLR`` or ``LinearLR``
for the decay, chained by ``SequentialLR``), so their state dicts go into the
checkpoint and a resumed run continues the same schedule.
"""

from __future__ import annotations

import torch
from torch.optim import lr_scheduler

__all__ = ["build_optimizer", "build_scheduler"]


def build_optimizer(cfg, params) -> torch.optim.Optimizer:
    """``train.optimizer`` (adam, adamw or sgd) at ``train.lr`` over ``params``."""
    t = cfg.train
    if t.optimizer == "adam":
        return torch.optim.Adam(params, lr=t.lr, weight_decay=t.weight_decay)
    if t.optimizer == "adamw":
        return torch.optim.AdamW(params, lr=t.lr, weight_decay=t.weight_decay)
    return torch.optim.SGD(params, lr=t.lr, weight_decay=t.weight_decay)


def build_scheduler(cfg, optimizer) -> lr_scheduler.LRScheduler | None:
    """Linear warm-up over ``warmup_steps`` (lr (s+1)/W at step s), then the decay, or None."""
    t = cfg.train
    parts = []
    if t.warmup_steps > 1:
        parts.append(lr_scheduler.LinearLR(optimizer, start_factor=1.0 / t.warmup_steps,
                                           end_factor=1.0, total_iters=t.warmup_steps - 1))
    decay_steps = max(t.steps - t.warmup_steps, 1)
    if t.lr_schedule == "cosine":
        parts.append(lr_scheduler.CosineAnnealingLR(optimizer, T_max=decay_steps,
                                                    eta_min=t.lr * t.lr_final_ratio))
    elif t.lr_schedule == "linear":
        parts.append(lr_scheduler.LinearLR(optimizer, start_factor=1.0,
                                           end_factor=max(t.lr_final_ratio, 1e-12),
                                           total_iters=decay_steps))
    if len(parts) == 2:
        return lr_scheduler.SequentialLR(optimizer, parts, milestones=[t.warmup_steps])
    return parts[0] if parts else None
