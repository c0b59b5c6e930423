"""The 2-D toy densities of the course, with exact log-densities where they exist.

Conventions follow FFJORD (Grathwohl et al. 2019), the usual reference sets:

* ``EightGaussians``: equal-weight N(c_k, s^2 I), c_k = r (cos 2 pi k/8, sin 2 pi k/8),
  r = 4/sqrt(2), s = 0.5/sqrt(2). Exact ``log_prob``.
* ``Checkerboard``: uniform on the 8 "black" 2x2 squares of [-4, 4]^2
  (density 1/32 there, 0 elsewhere). Exact ``log_prob`` (-inf off the squares).
* ``TwoMoons``: two half circles, 2 (cos t, sin t) + (-1, -0.2) and
  2 (1 - cos t, 0.5 - sin t) + (-1, -0.2), t ~ U[0, pi], plus N(0, 0.2^2 I).
* ``SwissRoll``: (t cos t, t sin t) / 5 + N(0, 0.2^2 I), t ~ U[1.5 pi, 4.5 pi].
* ``Pinwheel``: 5 arms, a radial N(1, 0.3^2) and tangential N(0, 0.1^2)
  Gaussian bent by an angle 0.25 exp(radial), scaled by 2. No ``log_prob``:
  the bent map has no closed-form inverse, so the class deliberately lacks it.

TwoMoons and SwissRoll are a uniform curve convolved with a Gaussian,
p(x) = E_t[N(x; c(t), s^2 I)]; their ``log_prob`` integrates t numerically
(midpoint rule, ``nodes`` points spaced at most s/7 along the curve: the
log-density is within 0.01 of an 8192-node rule wherever log p > -10, the
worst case being near the curve's ends; below plotting and grid-KL accuracy). Every ``sample(n, generator)``
returns ``(n, 2)`` on the generator's device; ``log_prob(x)`` maps
``(..., 2) -> (...)``.
"""

from __future__ import annotations

import abc
import math

import torch

__all__ = [
    "EightGaussians",
    "Checkerboard",
    "TwoMoons",
    "SwissRoll",
    "Pinwheel",
    "TOY_DENSITIES",
    "toy_density",
]


def _device(generator: torch.Generator | None) -> torch.device:
    return generator.device if generator is not None else torch.device("cpu")


def _check_points(x: torch.Tensor) -> None:
    if x.shape[-1] != 2:
        raise ValueError(f"x must have shape (..., 2), got {tuple(x.shape)}")


def _log_normal_2d(x: torch.Tensor, mean: torch.Tensor, std: float) -> torch.Tensor:
    """log N(x; mean, std^2 I) in 2-D, broadcasting over leading dimensions."""
    sq = ((x - mean) ** 2).sum(-1)
    return -0.5 * sq / std**2 - math.log(2 * math.pi * std**2)


class EightGaussians:
    """Mixture of 8 equal-weight isotropic Gaussians on a circle of radius 4/sqrt(2)."""

    radius = 4.0 / math.sqrt(2.0)
    std = 0.5 / math.sqrt(2.0)

    def centers(self, device=None, dtype=torch.float32) -> torch.Tensor:
        """The 8 means, ``(8, 2)``."""
        angle = 2 * math.pi * torch.arange(8, device=device, dtype=dtype) / 8
        return self.radius * torch.stack([angle.cos(), angle.sin()], -1)

    def sample(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """``n`` draws, ``(n, 2)``."""
        dev = _device(generator)
        k = torch.randint(8, (n,), generator=generator, device=dev)
        eps = torch.randn(n, 2, generator=generator, device=dev)
        return self.centers(dev)[k] + self.std * eps

    def log_prob(self, x: torch.Tensor) -> torch.Tensor:
        """Exact log-density, ``(..., 2) -> (...)``."""
        _check_points(x)
        c = self.centers(x.device, x.dtype)
        comp = _log_normal_2d(x.unsqueeze(-2), c, self.std)  # (..., 8)
        return torch.logsumexp(comp, -1) - math.log(8)


class Checkerboard:
    """Uniform density 1/32 on the 8 squares of [-4, 4]^2 whose integer cells
    (floor(x/2), floor(y/2)) have an even sum (FFJORD's checkerboard)."""

    def sample(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """``n`` draws, ``(n, 2)``: pick one of the 8 squares, then a uniform point."""
        dev = _device(generator)
        u = torch.rand(n, 2, generator=generator, device=dev)
        col = torch.randint(4, (n,), generator=generator, device=dev)  # cell column 0..3
        row_pair = torch.randint(2, (n,), generator=generator, device=dev)
        # rows with (col + row) even: row = 2 * row_pair + (col % 2)
        row = 2 * row_pair + col % 2
        cell = torch.stack([col, row], -1).to(u.dtype)
        return 2.0 * (cell + u) - 4.0

    def log_prob(self, x: torch.Tensor) -> torch.Tensor:
        """Exact log-density: -log 32 on the squares, -inf elsewhere."""
        _check_points(x)
        cell = torch.floor((x + 4.0) / 2.0)
        inside = ((cell >= 0) & (cell <= 3)).all(-1)
        even = (cell.sum(-1) % 2) == 0
        out = torch.full(x.shape[:-1], -math.inf, dtype=x.dtype, device=x.device)
        return torch.where(inside & even, torch.full_like(out, -math.log(32.0)), out)


class _CurvePlusNoise(abc.ABC):
    """A uniformly drawn point of a curve plus N(0, std^2 I); the density by quadrature."""

    std: float
    nodes: int = 1024

    @abc.abstractmethod
    def sample(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """``n`` draws, ``(n, 2)``."""

    @abc.abstractmethod
    def _quadrature(self, device, dtype) -> tuple[torch.Tensor, torch.Tensor]:
        """Curve points at quadrature nodes ``(m, 2)`` and their log weights ``(m,)``."""

    def log_prob(self, x: torch.Tensor, chunk: int = 4096) -> torch.Tensor:
        """log E_t N(x; curve(t), std^2 I) by the midpoint rule, ``(..., 2) -> (...)``."""
        _check_points(x)
        pts, logw = self._quadrature(x.device, x.dtype)
        flat = x.reshape(-1, 2)
        out = [torch.logsumexp(_log_normal_2d(xb.unsqueeze(-2), pts, self.std) + logw, -1)
               for xb in flat.split(chunk)]
        return torch.cat(out).reshape(x.shape[:-1])


class TwoMoons(_CurvePlusNoise):
    """Two interleaved half circles (scaled by 2, shifted by (-1, -0.2)) plus noise 0.2."""

    std = 0.2
    nodes = 512  # 256 per moon: spacing 0.025 along the arcs, std / 8

    def _moon(self, t: torch.Tensor, lower: torch.Tensor) -> torch.Tensor:
        upper_pts = torch.stack([t.cos(), t.sin()], -1)
        lower_pts = torch.stack([1.0 - t.cos(), 0.5 - t.sin()], -1)
        pts = torch.where(lower.unsqueeze(-1), lower_pts, upper_pts)
        return 2.0 * pts + torch.tensor([-1.0, -0.2], dtype=t.dtype, device=t.device)

    def sample(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """``n`` draws, ``(n, 2)``: a random moon, a uniform angle, Gaussian noise."""
        dev = _device(generator)
        t = math.pi * torch.rand(n, generator=generator, device=dev)
        lower = torch.rand(n, generator=generator, device=dev) < 0.5
        eps = torch.randn(n, 2, generator=generator, device=dev)
        return self._moon(t, lower) + self.std * eps

    def _quadrature(self, device, dtype):
        m = self.nodes // 2
        t = math.pi * (torch.arange(m, device=device, dtype=dtype) + 0.5) / m
        t = torch.cat([t, t])
        lower = torch.arange(2 * m, device=device) >= m
        return self._moon(t, lower), torch.full((2 * m,), -math.log(2 * m), dtype=dtype,
                                                device=device)


class SwissRoll(_CurvePlusNoise):
    """The 2-D Swiss roll (t cos t, t sin t)/5, t ~ U[1.5 pi, 4.5 pi], plus noise 0.2."""

    std = 0.2
    t0, t1 = 1.5 * math.pi, 4.5 * math.pi
    nodes = 1024  # spacing <= 0.028 along the ~18-long curve, std / 7

    def _curve(self, t):
        return torch.stack([t * t.cos(), t * t.sin()], -1) / 5.0

    def sample(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """``n`` draws, ``(n, 2)``: a uniform t, its curve point, Gaussian noise."""
        dev = _device(generator)
        t = self.t0 + (self.t1 - self.t0) * torch.rand(n, generator=generator, device=dev)
        eps = torch.randn(n, 2, generator=generator, device=dev)
        return self._curve(t) + self.std * eps

    def _quadrature(self, device, dtype):
        m = self.nodes
        t = self.t0 + (self.t1 - self.t0) * (torch.arange(m, device=device, dtype=dtype) + 0.5) / m
        return self._curve(t), torch.full((m,), -math.log(m), dtype=dtype, device=device)


class Pinwheel:
    """Five bent Gaussian arms (FFJORD's pinwheel). Samples only: no ``log_prob``."""

    radial_std, tangential_std, num_arms, rate = 0.3, 0.1, 5, 0.25

    def sample(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """``n`` draws, ``(n, 2)``."""
        dev = _device(generator)
        feats = torch.randn(n, 2, generator=generator, device=dev)
        feats = feats * torch.tensor([self.radial_std, self.tangential_std], device=dev)
        feats[:, 0] += 1.0
        arm = torch.randint(self.num_arms, (n,), generator=generator, device=dev)
        angle = 2 * math.pi * arm / self.num_arms + self.rate * feats[:, 0].exp()
        c, s = angle.cos(), angle.sin()
        x = c * feats[:, 0] - s * feats[:, 1]
        y = s * feats[:, 0] + c * feats[:, 1]
        return 2.0 * torch.stack([x, y], -1)


TOY_DENSITIES = {
    "eight_gaussians": EightGaussians,
    "checkerboard": Checkerboard,
    "two_moons": TwoMoons,
    "swiss_roll": SwissRoll,
    "pinwheel": Pinwheel,
}


def toy_density(name: str):
    """The toy density object for ``name`` (a key of ``TOY_DENSITIES``)."""
    if name not in TOY_DENSITIES:
        raise ValueError(f"name must be one of {sorted(TOY_DENSITIES)}, got {name!r}")
    return TOY_DENSITIES[name]()
