"""Small drawing helpers the report's segments share (matplotlib, Agg backend).

``figure`` makes a constrained-layout figure (titles are then never cut);
``density_image`` draws a 2-D density as a labelled plot; ``image_grid`` lays
out images with a gap between them (an unpadded grid of digits reads as
stripes); ``not_converged`` writes on a figure that what it shows is not yet
the answer.
"""

from __future__ import annotations

import math

import torch

from ..metrics import density_grid

__all__ = ["pyplot", "figure", "density_image", "image_grid", "not_converged", "log_ticks",
           "fit_slope"]


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def figure(ncols: int = 1, nrows: int = 1, width: float = 4.0, height: float = 3.4, **kw):
    """``(fig, axes)`` with constrained layout, ``width x height`` inches per panel."""
    plt = pyplot()
    fig, axes = plt.subplots(nrows, ncols, figsize=(width * ncols, height * nrows),
                             layout="constrained", squeeze=False, **kw)
    return fig, axes.ravel()


def density_image(ax, log_prob, box, resolution: int = 120, cmap: str = "Greys") -> None:
    """``exp(log_prob)`` on ``box = (x0, x1, y0, y1)`` as an image with labelled axes."""
    p = density_grid(log_prob, box, resolution, dtype=torch.float64)
    ax.imshow(p.T.numpy(), origin="lower", extent=box, aspect="auto", cmap=cmap)
    ax.set(xlim=box[:2], ylim=box[2:], xlabel="x1", ylabel="x2")


def image_grid(images: torch.Tensor, nrow: int, pad: int = 1, pad_value: float = 0.3) -> torch.Tensor:
    """``(n, C, H, W)`` or ``(n, H, W)`` images in [0, 1] -> one ``(rows*(H+pad)+pad, ...)`` array
    (``(h, w)`` for one channel, ``(h, w, C)`` otherwise) with ``pad`` pixels of ``pad_value``
    between them (a light grey under ``gray_r``, distinct from the digits' white ground)."""
    x = images.detach().float().cpu()
    if x.dim() == 3:
        x = x[:, None]
    n, c, h, w = x.shape
    rows = math.ceil(n / nrow)
    out = torch.full((c, rows * (h + pad) + pad, nrow * (w + pad) + pad), pad_value)
    for k in range(n):
        i, j = divmod(k, nrow)
        out[:, pad + i * (h + pad):pad + i * (h + pad) + h,
            pad + j * (w + pad):pad + j * (w + pad) + w] = x[k]
    return out[0] if c == 1 else out.permute(1, 2, 0)


def not_converged(fig, reason: str) -> str:
    """Stamp ``fig`` with "not converged: <reason>" in red along its bottom edge (a figure-level
    label, which the constrained layout makes room for); return the sentence for the page."""
    text = f"not converged in this short run: {reason}"
    fig.supxlabel(text, color="#b00000", fontsize=9, fontweight="bold")
    return text[0].upper() + text[1:] + "."


def log_ticks(ax, values=None, axis: str = "x", num: int = 4) -> None:
    """Label a log axis at ``values`` (as ``%g``; default ``num`` round values spread
    geometrically over the axis' data range) and drop the minor labels, which crowd and
    overprint each other on a range of one or two decades."""
    import matplotlib.ticker as mt

    a = ax.xaxis if axis == "x" else ax.yaxis
    if values is None:
        lo, hi = (ax.dataLim.x0, ax.dataLim.x1) if axis == "x" else (ax.dataLim.y0, ax.dataLim.y1)
        lo, hi = max(lo, 1e-300), max(hi, 1e-300)
        view = sorted(ax.get_xlim() if axis == "x" else ax.get_ylim())
        raw = [lo * (hi / lo) ** (k / (num - 1)) for k in range(num)] if hi > lo else [lo, lo]
        for digits in (1, 2, 3):  # the fewest significant digits that still give two ticks
            values = sorted({float(f"{v:.{digits}g}") for v in raw})
            values = [v for v in values if view[0] <= v <= view[1]]
            if len(values) >= 2:
                break
    values = _spaced(sorted(values))
    a.set_major_locator(mt.FixedLocator(list(values)))
    a.set_major_formatter(mt.FixedFormatter([f"{v:g}" for v in values]))
    a.set_minor_formatter(mt.NullFormatter())


def _spaced(values: list[float], ratio: float = 1.4) -> list[float]:
    """``values`` (sorted, positive) without neighbours closer than ``ratio`` on a log axis,
    whose labels would touch (0.09 beside 0.1): of two such, the shorter label stays.
    Never fewer than two values."""
    out: list[float] = []
    for v in values:
        if out and 0 < out[-1] and v < ratio * out[-1]:
            if len(f"{v:g}") < len(f"{out[-1]:g}"):
                out[-1] = v
            continue
        out.append(v)
    return out if len(out) >= 2 else values


def fit_slope(x, y) -> float:
    """Least-squares slope of log y against log x (finite, positive points only)."""
    pts = [(math.log(a), math.log(b)) for a, b in zip(x, y)
           if a > 0 and b > 0 and math.isfinite(a) and math.isfinite(b)]
    if len(pts) < 2:
        return float("nan")
    mx = sum(p[0] for p in pts) / len(pts)
    my = sum(p[1] for p in pts) / len(pts)
    sxx = sum((p[0] - mx) ** 2 for p in pts)
    return sum((p[0] - mx) * (p[1] - my) for p in pts) / sxx if sxx > 0 else float("nan")
