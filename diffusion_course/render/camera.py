"""The pinhole perspective camera: film coordinates to rays, and back (for light tracing).

Film coordinates ``(s, t)`` lie in ``[0, 1)^2`` with ``s`` to the right and ``t``
downwards, so image row 0 is the top (Mitsuba's convention). The field of view
is horizontal. The image plane sits at distance 1 in front of the pinhole; its
area ``A = 4 tan(fov_x / 2) tan(fov_y / 2)`` normalizes the sensor importance

    W(x_1 -> x_0) = 1 / (A cos^3 theta),                     (per unit solid angle)

so that a camera ray through a uniform film point has solid-angle density
``W`` and the path-space value ``f / p`` of a camera path is the radiance it
carries (see ``path_space.py``). Not about pixels' filtering (a box filter:
each sample counts in the pixel it falls in).
"""

from __future__ import annotations

import math

import torch

from .sampling import dot, norm

__all__ = ["PinholeCamera"]


class PinholeCamera:
    """Pinhole at ``position`` looking at ``target``; ``fov`` in degrees (horizontal).

    ``resolution`` is ``(width, height)`` in pixels.
    """

    def __init__(self, position, target, up, fov: float, resolution, device=None,
                 dtype=torch.float32):
        kw = dict(dtype=dtype, device=device)
        self.position = torch.as_tensor(position, **kw)
        forward = torch.as_tensor(target, **kw) - self.position
        self.forward = forward / forward.norm()
        right = torch.linalg.cross(self.forward, torch.as_tensor(up, **kw))
        self.right = right / right.norm()
        self.up = torch.linalg.cross(self.right, self.forward)
        self.width, self.height = int(resolution[0]), int(resolution[1])
        self.tan_x = math.tan(math.radians(fov) / 2.0)
        self.tan_y = self.tan_x * self.height / self.width
        self.film_area = 4.0 * self.tan_x * self.tan_y

    @property
    def num_pixels(self) -> int:
        return self.width * self.height

    def generate_ray(self, film: torch.Tensor):
        """Rays through film points ``(N, 2)``: origins ``(N, 3)`` and unit directions ``(N, 3)``."""
        x = (2.0 * film[:, 0] - 1.0) * self.tan_x
        y = (1.0 - 2.0 * film[:, 1]) * self.tan_y
        # Built as (3, N) and viewed as (N, 3): the layout of ``sampling.vec3``.
        d = (self.forward[:, None] + x * self.right[:, None] + y * self.up[:, None]).T
        d = d / norm(d)[:, None]
        return self.position.expand_as(d), d

    def importance(self, cos_theta: torch.Tensor) -> torch.Tensor:
        """Sensor importance ``W = 1 / (A cos^3 theta)`` per unit solid angle, ``(N,)``."""
        return 1.0 / (self.film_area * cos_theta ** 3)

    def project(self, p: torch.Tensor):
        """Where points ``p (N, 3)`` land on the film.

        Returns ``film (N, 2)``, ``visible (N,)`` bool (in front and inside the
        frame), unit direction from the pinhole to ``p`` ``(N, 3)``, distance ``(N,)``
        and ``cos_theta`` with the optical axis ``(N,)``.
        """
        v = p - self.position
        dist = norm(v)
        d = v / dist.clamp_min(1e-30)[:, None]
        cos = dot(d, self.forward)
        z = cos.clamp_min(1e-30)
        s = 0.5 * (dot(d, self.right) / (z * self.tan_x) + 1.0)
        t = 0.5 * (1.0 - dot(d, self.up) / (z * self.tan_y))
        visible = (cos > 1e-6) & (s >= 0) & (s < 1) & (t >= 0) & (t < 1)
        return torch.stack([s, t], -1), visible, d, dist, cos

    def pixel_index(self, film: torch.Tensor) -> torch.Tensor:
        """Flat pixel index ``row * width + col`` ``(N,)`` of film points ``(N, 2)``."""
        col = (film[:, 0] * self.width).long().clamp(0, self.width - 1)
        row = (film[:, 1] * self.height).long().clamp(0, self.height - 1)
        return row * self.width + col
