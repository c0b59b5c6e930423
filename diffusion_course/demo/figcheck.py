"""Can a student read this figure? Checks on a matplotlib Figure before it is saved.

A plot (an axes with data and visible axes) needs a label on each axis and at
least two tick labels on each: a log axis whose range spans less than a decade
otherwise shows no labelled tick at all. A picture (an image with its axes
turned off, or with no ticks) needs a title. Every title, the figure's
suptitle included, must lie inside the figure and must not run into another
title: that is what a title "cut off" at the edge, or two long titles
overprinting each other, look like. Colorbars and legends are left alone.
"""

from __future__ import annotations

__all__ = ["check_figure", "FigureQualityError"]


class FigureQualityError(ValueError):
    """A figure that fails ``check_figure``."""


def _shown_labels(axis) -> list:
    """Tick labels a reader sees: visible, non-empty, at a tick inside the view limits
    (a locator also returns ticks just outside the view, which are never drawn)."""
    lo, hi = sorted(axis.get_view_interval())
    span = (hi - lo) * 1e-9
    out = []
    for tick in list(axis.get_major_ticks()) + list(axis.get_minor_ticks()):
        loc = tick.get_loc()
        if loc is None or not lo - span <= loc <= hi + span:
            continue
        for label in (tick.label1, tick.label2):
            if label.get_visible() and label.get_text().strip():
                out.append(label)
    return out


def _is_colorbar(ax) -> bool:
    return hasattr(ax, "_colorbar") or ax.get_label() == "<colorbar>"


def _is_picture(ax) -> bool:
    """An image shown as a picture: axes off, or images with both tick sets empty."""
    if not ax.axison:
        return True
    return bool(ax.images) and not ax.get_xticks().size and not ax.get_yticks().size


def _titles(fig, ax_list):
    out = []
    if fig._suptitle is not None and fig._suptitle.get_text().strip():
        out.append(("suptitle", fig._suptitle))
    for i, ax in enumerate(ax_list):
        for loc in ("title", "_left_title", "_right_title"):
            t = getattr(ax, loc)
            if t.get_visible() and t.get_text().strip():
                out.append((f"axes {i} title {t.get_text().splitlines()[0]!r}", t))
    return out


def _shares_labelled(ax, axis: str) -> bool:
    """True when ``ax`` shares ``axis`` with a sibling that carries the label (sharey rows)."""
    group = ax.get_shared_y_axes() if axis == "y" else ax.get_shared_x_axes()
    for other in group.get_siblings(ax):
        if other is not ax:
            label = other.get_ylabel() if axis == "y" else other.get_xlabel()
            if label.strip():
                return True
    return False


def _overlap(a, b, tol: float = 2.0) -> bool:
    """Boxes that share more than ``tol`` pixels in both directions (text boxes include
    their descent, so boxes placed edge to edge touch)."""
    return (min(a.x1, b.x1) - max(a.x0, b.x0) > tol) and (min(a.y1, b.y1) - max(a.y0, b.y0) > tol)


def check_figure(fig) -> list[str]:
    """Problems a reader would hit in ``fig``, as sentences; ``[]`` when it reads well.

    Draws the figure once on its canvas (Agg) to measure text extents.
    """
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    problems: list[str] = []
    axes = [ax for ax in fig.axes if ax.get_visible() and not _is_colorbar(ax)]
    has_content = [ax for ax in axes if ax.lines or ax.collections or ax.patches or ax.images
                   or ax.texts or ax.containers]
    if not has_content:
        problems.append("figure has no axes with content")
    for i, ax in enumerate(has_content):
        name = ax.get_title().splitlines()[0] if ax.get_title() else f"axes {i}"
        if _is_picture(ax):
            if not (ax.get_title().strip() or (fig._suptitle and fig._suptitle.get_text().strip())):
                problems.append(f"picture {name!r} has no title")
            continue
        for axis in ("x", "y"):
            label = ax.get_xlabel() if axis == "x" else ax.get_ylabel()
            labels = _shown_labels(ax.xaxis if axis == "x" else ax.yaxis)
            if not label.strip() and not _shares_labelled(ax, axis):
                problems.append(f"{name!r} has no {axis} label")
            if len(labels) < 2 and not _shares_labelled(ax, axis):
                problems.append(f"{name!r} has fewer than two {axis} tick labels")
            shown = [t.get_window_extent(renderer) for t in labels]
            if any(_overlap(a, b) for k, a in enumerate(shown) for b in shown[k + 1:]):
                problems.append(f"{name!r} has {axis} tick labels printed over each other")
    box = fig.bbox
    titles = _titles(fig, axes)
    extents = []
    for label, t in titles:
        e = t.get_window_extent(renderer)
        extents.append(e)
        if e.x0 < box.x0 - 1 or e.x1 > box.x1 + 1 or e.y0 < box.y0 - 1 or e.y1 > box.y1 + 1:
            problems.append(f"{label} is cut off by the figure's edge")
    for a in range(len(titles)):
        for b in range(a + 1, len(titles)):
            if _overlap(extents[a], extents[b]):
                problems.append(f"{titles[a][0]} overlaps {titles[b][0]}")
    return problems
