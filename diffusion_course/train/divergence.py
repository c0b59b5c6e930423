"""Divergence beyond NaN: the training loss leaving a band set by its own running statistics.

A minimized loss that falls is progress; a run diverges when its loss rises far
above where it has been, and stays there. ``LossBand`` keeps exponentially
weighted statistics of the per-step training loss -- its mean ``m``, variance
``v`` and mean absolute value ``a`` -- with time constant ``tau`` steps (the
first ``tau`` steps are weighted ``1/n``, a plain running mean, so the start is
not biased toward zero). A step is *out of band* when

    loss > m + k * max(sqrt(v), rel * a) * (early if n < warmup else 1)

with ``k = train.divergence_sigmas``. The floor ``rel * a`` gives the band a
width before the variance has been seen and for a loss that is nearly constant;
during the first ``warmup`` steps, when ``v`` rests on a handful of values,
only a rise by orders of magnitude (``early`` times the band) counts -- an lr
far too large blows the loss up by that much at the first step. Out-of-band
steps are left out of the statistics (so a blow-up cannot drag the band up
after itself), and ``train.divergence_patience`` consecutive ones stop the run.
Falling losses are never flagged, and update the statistics, so the band
follows fast progress; a steady upward drift (a KL warm-up) shows up in ``v``
as the lag of ``m`` and widens the band with it.

The band watches the training loss, not the held-out metrics: it is known at
every step and on every process (the all-reduced mean), so all processes stop
at the same step. A loss that diverges downward (an EBM whose contrastive loss
runs to minus infinity) is caught by the non-finite check and the EBM's own
energy bound, not here.
"""

from __future__ import annotations

import math

__all__ = ["LossBand"]


class LossBand:
    """Running band of the training loss; ``update(loss)`` says whether it was left.

    ``sigmas = 0`` disables the check (``update`` then always returns False).
    The state (``state_dict``) is saved in checkpoints, so a resumed run stops
    where an uninterrupted one would.
    """

    def __init__(self, sigmas: float = 10.0, patience: int = 5, tau: int = 100,
                 rel: float = 0.1, warmup: int = 20, early: float = 100.0) -> None:
        self.sigmas, self.patience, self.tau = float(sigmas), int(patience), int(tau)
        self.rel, self.warmup, self.early = float(rel), int(warmup), float(early)
        self.n, self.mean, self.var, self.mean_abs, self.streak = 0, 0.0, 0.0, 0.0, 0

    def scale(self) -> float:
        """``max(sqrt(v), rel * a)``: the band's unit."""
        return max(math.sqrt(self.var), self.rel * self.mean_abs)

    def upper(self) -> float:
        """The band's upper edge (``inf`` before the first step)."""
        if self.n == 0:
            return math.inf
        factor = 1.0 if self.n >= self.warmup else self.early
        return self.mean + self.sigmas * factor * self.scale()

    def update(self, loss: float) -> bool:
        """Take one step's (finite) loss; True when the run has diverged.

        Diverged means ``patience`` consecutive steps above ``upper()``.
        """
        if self.sigmas <= 0:
            return False
        if loss > self.upper():
            self.streak += 1
            return self.streak >= self.patience
        self.streak = 0
        self.n += 1
        w = max(1.0 / self.n, 1.0 / self.tau)
        delta = loss - self.mean
        # exponentially weighted mean and variance (West 1979's incremental form)
        self.mean += w * delta
        self.var = (1.0 - w) * (self.var + w * delta * delta)
        self.mean_abs += w * (abs(loss) - self.mean_abs)
        return False

    def describe(self) -> str:
        """One line for the stop message: the band and its statistics."""
        return (f"above the band {self.upper():.4g} (running mean {self.mean:.4g}, sd "
                f"{math.sqrt(self.var):.3g}, mean |loss| {self.mean_abs:.3g}) for {self.streak} "
                "consecutive steps")

    def state_dict(self) -> dict:
        return {"n": self.n, "mean": self.mean, "var": self.var, "mean_abs": self.mean_abs,
                "streak": self.streak}

    def load_state_dict(self, state: dict) -> None:
        self.n, self.mean, self.var = int(state["n"]), float(state["mean"]), float(state["var"])
        self.mean_abs, self.streak = float(state["mean_abs"]), int(state["streak"])
