"""``scripts/benchmark.py``: a quick run writes to a scratch folder, never over benchmarks/."""

import importlib.util
import types
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _runner():
    spec = importlib.util.spec_from_file_location("benchmark_runner", ROOT / "scripts" /
                                                  "benchmark.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _snapshot(folder: Path) -> dict:
    return {p.name: p.stat().st_mtime_ns for p in folder.iterdir()} if folder.is_dir() else {}


def test_quick_run_goes_to_the_scratch_folder(tmp_path, monkeypatch, capsys):
    bench = _runner()
    seen = []

    def fake_run(out_dir, quick=False):
        seen.append((Path(out_dir), quick))
        (Path(out_dir) / "sgld_result.json").write_text("{}")
        return "## SGLD (quick)"

    monkeypatch.setattr(bench, "_load", lambda name: types.SimpleNamespace(run=fake_run))
    monkeypatch.setattr(bench, "SCRATCH", tmp_path / "bench-quick")
    before = _snapshot(bench.BENCH)
    assert bench.main(["sgld", "--quick", "--heartbeat", "0"]) == 0
    assert seen == [(tmp_path / "bench-quick", True)]
    assert _snapshot(bench.BENCH) == before  # not one committed file touched
    for name in ("sgld_result.json", "sgld.md", "BENCHMARKS.md"):
        assert (tmp_path / "bench-quick" / name).is_file(), name
    out = capsys.readouterr().out
    assert "[bench] sgld done in" in out
    md = (tmp_path / "bench-quick" / "sgld.md").read_text()
    assert md.startswith("## SGLD (quick)\n") and "Load average (1 min)" in md.splitlines()[-1]
    with pytest.raises(SystemExit):  # and it cannot be pointed at benchmarks/ either
        bench.main(["sgld", "--quick", "--out", str(bench.BENCH)])


def test_a_long_section_prints_progress(tmp_path, monkeypatch, capsys):
    import time

    bench = _runner()
    monkeypatch.setattr(bench, "_load", lambda name: types.SimpleNamespace(
        run=lambda out_dir, quick=False: time.sleep(0.35) or "## slow"))
    assert bench.main(["vae", "--out", str(tmp_path), "--heartbeat", "0.1"]) == 0
    assert capsys.readouterr().out.count("[bench] vae: still running") >= 2


def test_headline_statistics():
    import math
    import sys

    sys.path.insert(0, str(ROOT / "scripts" / "bench"))
    from _headline import fmt_spread, over_seeds, tail_median

    # the median of the last five, not the luck of the last one
    assert tail_median([9.0, 0.3, 0.1, 0.2, 0.5, 0.4, 0.07]) == 0.2  # of 0.1 0.2 0.5 0.4 0.07
    assert math.isnan(tail_median([float("nan")]))
    s = over_seeds([0.056, 0.201, 0.074, 0.14, 0.12])
    assert (s["median"], s["min"], s["max"], s["n"]) == (0.12, 0.056, 0.201, 5)
    assert (s["q25"], s["q75"]) == (0.074, 0.14)
    assert over_seeds([1.0, math.inf])["n"] == 1  # a run that never got there is not a value
    assert fmt_spread(s) == "0.120 [0.056, 0.201] (n = 5)"
