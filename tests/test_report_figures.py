"""Benchmark figures pass the report's figure check (axis labels, tick labels, uncut titles).

The demo's own figures are checked while the report is built (``test_demo_report.py``,
strict mode); here the benchmark scripts' plotting helpers are drawn on small synthetic
inputs and their figures checked before they would be saved.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest
import torch

from diffusion_course.demo.figcheck import check_figure

BENCH = Path(__file__).resolve().parents[1] / "scripts" / "bench"


def _bench(name: str):
    spec = importlib.util.spec_from_file_location(f"bench_{name}_figs", BENCH / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture
def captured(monkeypatch):
    """Figures handed to a save function, checked instead of written."""
    figs = []

    def keep(fig, path, *args, **kwargs):
        figs.append((Path(path).name, check_figure(fig)))
        import matplotlib.pyplot as plt

        plt.close(fig)
        return Path(path)

    return figs, keep


def test_render_bench_strips_name_their_panels_and_curves_read(captured, monkeypatch, tmp_path):
    figs, keep = captured
    render = _bench("render")
    monkeypatch.setattr(render, "atomic_save_figure", keep)
    img = torch.rand(16, 16, 3)
    render._labelled_strip(tmp_path / "s.png", {"path\n4 spp, 1.0 s": img, "path_mis\n3 spp, 1.0 s": img,
                                                "reference\n4096 spp path_mis": img}, "cornell_box, equal time")
    curve = [{"seconds": t, "rel_mse": 0.5 / t} for t in (0.5, 1.0, 2.0, 4.0)]
    render._error_figure(tmp_path / "e.png", {"path": curve, "path_mis": curve}, "cornell_box")
    assert [name for name, _ in figs] == ["s.png", "e.png"]
    assert all(problems == [] for _, problems in figs), figs


def test_sgld_error_curve_keeps_tick_labels_on_a_narrow_log_range(captured, monkeypatch, tmp_path):
    """The mixture's TV falls from 0.5 to 0.4: less than a decade, so no major tick of the log
    axis is in view and the minor labels are the only ones (they were dropped before)."""
    figs, keep = captured
    from diffusion_course.bayes import report

    monkeypatch.setattr(report, "save_figure", keep)
    report.plot_error_curves({"SGLD": {"time": [0.1, 0.5, 1.0, 5.0], "error": [0.5, 0.46, 0.43, 0.4]}},
                             "total variation", "Mixture posterior", tmp_path / "tv.png")
    assert figs == [("tv.png", [])]
