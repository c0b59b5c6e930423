"""The learned ``model(x_t, t)``: a small network behind the samplers' calling convention.

The samplers and losses call ``model(x_t, t)`` with ``t`` in the schedule's own
unit; the networks of ``nets/`` take ``tau in [0, 1]``. ``Denoiser`` does that
conversion (``tau = t / (T - 1)`` on a discrete schedule, ``tau = t`` on a
continuous one) and picks the network for the data's shape: ``TimeMLP`` for
vectors ``(batch, dim)``, ``UNet`` for images ``(batch, C, H, W)``.
"""

from __future__ import annotations

import torch
from torch import nn

from diffusion_course.nets.time_mlp import TimeMLP
from diffusion_course.nets.unet import UNet

__all__ = ["Denoiser"]


class Denoiser(nn.Module):
    """``(x_t (batch, *data_shape), t (batch,)) -> (batch, *data_shape)``.

    Args:
        data_shape: ``(dim,)`` or ``(C, H, W)``.
        t_end: ``T - 1`` for a discrete schedule, ``1.0`` for a continuous one.
        width, depth: of the ``TimeMLP``; channels: of the ``UNet``; emb_dim: both.
    """

    def __init__(self, data_shape: tuple[int, ...], t_end: float, width: int = 128,
                 depth: int = 3, channels: tuple[int, ...] = (32, 64), emb_dim: int = 64):
        super().__init__()
        self.data_shape = tuple(data_shape)
        self.t_end = float(max(t_end, 1.0))
        if len(self.data_shape) == 1:
            self.net = TimeMLP(self.data_shape[0], width, depth, emb_dim)
        elif len(self.data_shape) == 3:
            self.net = UNet(self.data_shape[0], tuple(channels), emb_dim)
        else:
            raise ValueError(f"data_shape: need (dim,) or (C, H, W), got {self.data_shape}")

    def forward(self, x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        tau = t.to(torch.float32) / self.t_end
        return self.net(x_t, tau.to(x_t.device))
