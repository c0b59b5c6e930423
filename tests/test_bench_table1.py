"""``scripts/bench/table1.py``: sizes, the local exponent, and the section a quick run writes."""

import importlib.util
import json
import math
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _section():
    spec = importlib.util.spec_from_file_location("bench_table1", ROOT / "scripts" / "bench" /
                                                  "table1.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_local_exponent_recovers_an_exact_power_law():
    t1 = _section()
    rows = [{"dim": d, "ess_per_eval": 3.0 * d ** -0.25} for d in (2, 10, 100, 1000)]
    assert t1._slope(rows, -2, -1) == pytest.approx(-0.25, rel=1e-12)
    assert t1._slope(rows, 0, 1) == pytest.approx(-0.25, rel=1e-12)
    assert math.isnan(t1._slope([{"dim": 2, "ess_per_eval": 0.0}, rows[1]], 0, 1))


def test_unknown_size_is_refused_by_name(monkeypatch):
    t1 = _section()
    monkeypatch.setenv("DC_TABLE1_SIZE", "huge")
    with pytest.raises(ValueError, match="DC_TABLE1_SIZE"):
        t1._size(quick=False)
    assert t1._size(quick=True) == "tiny"
    monkeypatch.setenv("DC_TABLE1_SIZE", "medium")
    assert t1.SIZES[t1._size(quick=False)].dims[-1] == 316


def test_quick_section_reports_every_row_and_its_figures(tmp_path):
    t1 = _section()
    text = t1.run(tmp_path, quick=True)
    payload = json.loads((tmp_path / "table1.json").read_text())
    assert payload["size"] == "tiny" and len(payload["load_average"]) == 2
    for name in ("table1_efficiency.png", "table1_rows.png"):
        assert (tmp_path / name).is_file() and f"![{name}]({name})" in text
    for aspect in ("efficiency", "autocorrelation", "cost per step", "convergence",
                   "multimodality", "tuning", "Scaling exponents", "load average"):
        assert aspect in text, aspect
    # The exponent table prints the payload's fitted slopes next to theory.
    for k, theory in (("MH", "-1.00"), ("MALA", "-0.33"), ("HMC", "-0.25")):
        fit = payload["exponents"]["isotropic"][k]
        assert f"| {k} | {theory} | {fit:.2f} |" in text


def test_a_sweep_without_the_acf_dimension_still_measures_every_row():
    """The report's full budget sweeps d = 2, 10, 100, 1000 and takes the autocorrelation and
    cost rows at d = 32: ``measure`` runs that d itself (the page failed with 'missing key
    MH' before). Here: the tiny sizes with the sweep moved off d = 16."""
    from dataclasses import replace

    from diffusion_course.demo.table1 import KERNELS, measure
    from diffusion_course.demo.table1_report import config_for, figures

    full = config_for("full")
    assert full.acf_dim not in full.dims                  # the case this test stands for
    cfg = replace(config_for("tiny"), dims=[2, 4])
    payload = measure(cfg, log=lambda s: None)
    assert set(payload["acf"]) == set(payload["cost"]) == set(KERNELS)
    for name in KERNELS:                                  # lags 0..acf_lags, 1 at lag 0
        assert len(payload["acf"][name]) == cfg.acf_lags + 1
        assert payload["acf"][name][0] == pytest.approx(1.0)
    made = figures(payload)
    assert len(made) >= 2
    import matplotlib.pyplot as plt

    for _, fig, _ in made:
        plt.close(fig)
