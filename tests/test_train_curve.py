"""The training loop's ``curve.png`` reads: a grid of panels at most three to a row, each at
least 3 inches wide, with labelled axes, log y where a metric spans decades (symlog where it
changes sign), and it passes the report's figure check (``demo.figcheck``)."""

from __future__ import annotations

from pathlib import Path

import pytest

from diffusion_course.demo.figcheck import check_figure
from diffusion_course.train import load_config, logbook, train

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


@pytest.fixture
def captured(monkeypatch):
    """Each figure ``plot_curves`` saves, with its figure-check problems, then saved as usual."""
    figs = []
    save = logbook.atomic_save_figure

    def keep(fig, path, *args, **kwargs):
        axes = [ax for ax in fig.axes if ax.get_visible()]
        figs.append({"problems": check_figure(fig), "size": tuple(fig.get_size_inches()),
                     "panels": {ax.get_ylabel(): ax for ax in axes},
                     "rows": len({round(ax.get_position().y0, 3) for ax in axes}),
                     "cols": len({round(ax.get_position().x0, 3) for ax in axes})})
        return save(fig, path, *args, **kwargs)

    monkeypatch.setattr(logbook, "atomic_save_figure", keep)
    return figs


def _check_layout(fig, n):
    assert fig["problems"] == [], fig["problems"]
    assert fig["cols"] <= 3 and fig["rows"] == -(-n // 3)
    width, height = fig["size"]
    assert width / fig["cols"] >= 3 and height / fig["rows"] >= 3
    for name, ax in fig["panels"].items():
        assert ax.get_xlabel() == "training wall time (s)" and name


def test_curve_scales_follow_the_values(tmp_path, captured):
    """A DDPM-like log: terms near 1e-11 and 1e-8, a loss falling from its first value, a
    term that changes sign across decades, a bounded one that stays linear."""
    times = [0.0, 10.0, 20.0, 30.0, 40.0]
    cols = {"recon": [1.8e-11, 9.4e-12, 6.8e-12, 1.1e-11, 8e-12],
            "prior": [5.59e-8] * 5,
            "nelbo": [276.0, 129.0, 120.5, 117.7, 116.0],
            "kl": [300.0, 30.0, 3.0, 0.3, 0.03],
            "drift": [-50.0, -0.5, 0.02, 3.0, 40.0],
            "accept": [0.5, 0.6, 0.62, 0.61, 0.6],
            "gamma_0": [-13.3, -13.1, -12.9, -12.8, -12.7]}
    records = [{"step": 10 * i, "wall_time": t, "train_loss": None if i == 0 else 1.0 / i,
                **{k: v[i] for k, v in cols.items()}} for i, t in enumerate(times)]
    logbook.plot_curves(tmp_path, records, "ddpm on digits")
    assert (tmp_path / "curve.png").is_file()
    (fig,) = captured
    _check_layout(fig, 1 + len(cols))
    scale = {name: ax.get_yscale() for name, ax in fig["panels"].items()}
    assert scale == {"train_loss": "log", "recon": "log", "prior": "log", "nelbo": "linear",
                     "kl": "log", "drift": "symlog", "accept": "linear", "gamma_0": "linear"}
    # The falling loss's first value does not set the scale: the later ones fill the panel.
    lo, hi = fig["panels"]["nelbo"].get_ylim()
    assert hi < 276.0 and hi - lo < 20.0
    # The ticks of the 1e-11 panel are labelled in its own units.
    ticks = [t.get_text() for t in fig["panels"]["recon"].get_yticklabels() if t.get_text()]
    assert any("e-11" in t for t in ticks), ticks


def test_a_tiny_training_run_writes_a_readable_curve(tmp_path, captured):
    cfg = load_config(CONFIGS / "ddpm_digits.yaml", [
        "train.steps=6", "train.eval_every=2", "train.batch_size=16", "train.eval_size=64",
        "train.fid_samples=0", "model.channels=[8,16]", "model.emb_dim=16",
        "train.checkpoint_every=6", "train.progress=false", f"out_dir={tmp_path}"])
    result = train(cfg, resume=False)
    assert (tmp_path / "curve.png").is_file()
    (fig,) = captured
    metrics = [k for k in result.records[-1] if k not in ("step", "wall_time")]
    assert set(fig["panels"]) == set(metrics)
    _check_layout(fig, len(metrics))
    # The DDPM's reconstruction and prior terms are tiny: never on a linear axis.
    assert fig["panels"]["recon"].get_yscale() == "log"
    assert fig["panels"]["prior"].get_yscale() == "log"
