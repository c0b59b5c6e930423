"""A trained model for a generative chapter: the shipped one, or one trained on the spot.

The tiny and demo budgets use the model shipped in ``diffusion_course.pretrained``
when this build has it (seconds instead of minutes); the full budget, or a build
without it, trains through the shared loop. A full run shows the shipped model's
recorded metric beside its own, so the two can be compared.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .. import pretrained
from .results import Measure

__all__ = ["Trained", "trained_model"]


@dataclass
class Trained:
    """model (eval mode), its training log (``records``), its steps, what to tell the reader."""

    model: object
    records: list[dict]
    steps: int
    source: str
    numbers: list[Measure] = field(default_factory=list)


def trained_model(ctx, name: str, make_config) -> Trained:
    """The model for chapter budget ``ctx.budget``; ``make_config()`` builds the run's config."""
    if ctx.budget != "full" and name in pretrained.names():
        with ctx.clock() as c:
            model, _ = pretrained.load(name)
        meta = pretrained.info(name)
        source = (f"the model shipped as diffusion_course/pretrained/{name}.pt ({meta['steps']} "
                  f"training steps, {meta['train_seconds']:.0f} s when it was made; "
                  "scripts/pretrain.py makes it again, dcourse demo --full retrains it here)")
        return Trained(model.eval(), meta["records"], meta["steps"], source,
                       [Measure(f"loading the shipped model {name}", "done", "", c.seconds),
                        Measure(f"recorded {meta['how']}", meta["value"] if "value_se" not in meta
                                else f"{meta['value']:.4g} ± {meta['value_se']:.2g} (s.e.)"),
                        Measure("the same over 5 evaluation seeds (min, median, max)",
                                ", ".join(f"{meta['seed_spread'][k]:.4g}"
                                          for k in ("min", "median", "max")))])
    from ..train import train

    cfg = make_config()
    with ctx.clock() as c:
        result = train(cfg, resume=False)
    numbers = [Measure("training", cfg.train.steps, "steps", c.seconds)]
    if name in pretrained.names():
        meta = pretrained.info(name)
        numbers.append(Measure(f"the shipped model's {meta['how']}, for comparison", meta["value"]))
    return Trained(result.model.eval(), result.records, cfg.train.steps,
                   f"trained here for {cfg.train.steps} steps", numbers)
