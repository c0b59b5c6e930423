"""The course report: every chapter built with a tiny budget, every figure readable, every
image the page references present, and the page loads in a headless browser without a
broken image or a console message.

The build runs once per session (module fixture) in strict mode: a figure without
axis labels, tick labels or with a cut title fails it (``demo.figcheck``).
"""

from __future__ import annotations

import html.parser
import json
import shutil
import subprocess
from pathlib import Path

import pytest
import torch

from diffusion_course.demo import main
from diffusion_course.demo.chapters import CHAPTERS, Chapter
from diffusion_course.demo.figcheck import check_figure
from diffusion_course.demo.report import build_page, run_chapter


class _Page(html.parser.HTMLParser):
    """Collects article ids, image sources, links, scripts and external references."""

    def __init__(self):
        super().__init__()
        self.articles, self.images, self.hrefs, self.scripts = [], [], [], 0

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "article":
            self.articles.append(a.get("id"))
        elif tag == "img":
            self.images.append(a.get("src"))
        elif tag == "a":
            self.hrefs.append(a.get("href"))
        elif tag == "script":
            self.scripts += 1


def _parse(path: Path) -> _Page:
    page = _Page()
    page.feed(path.read_text())
    return page


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    assert main(["--out", str(out), "--budget", "tiny", "--strict"]) == 0
    return out


def test_every_chapter_present_in_course_order(report):
    page = _parse(report / "index.html")
    assert page.articles == [c.name for c in CHAPTERS]
    for c in CHAPTERS:
        data = json.loads((report / c.name / "chapter.json").read_text())
        assert data["budget"] == "tiny" and data["text"], c.name


def test_every_image_exists_and_nothing_is_remote(report):
    page = _parse(report / "index.html")
    for c in CHAPTERS:  # a chapter without a figure says why (its module or integrator is absent)
        data = json.loads((report / c.name / "chapter.json").read_text())
        assert data["figures"] or data["warnings"], c.name
    assert len(page.images) >= 20
    for src in page.images:
        assert not src.startswith(("http:", "https:", "//")), src
        assert (report / src).is_file() and (report / src).stat().st_size > 1000, src
    assert page.scripts == 0
    text = (report / "index.html").read_text()
    assert "http://" not in text and "https://" not in text
    for href in page.hrefs:
        if not href.startswith("#"):
            assert (report / href).resolve().exists(), href


def test_chapters_show_numbers_commands_and_links(report):
    text = (report / "index.html").read_text()
    for c in CHAPTERS:
        assert f"dcourse demo --chapter {c.name}" in text
    for name in ("markov_chains", "table1", "path_space", "sgld", "diffusion"):
        data = json.loads((report / name / "chapter.json").read_text())
        assert data["equation"] and data["figures"], name
        assert any(m["seconds"] is not None for m in data["numbers"]), name
    table = json.loads((report / "table1" / "chapter.json").read_text())["tables"][0]
    assert [r[0] for r in table["rows"]] == ["efficiency", "scalability", "gradient usage",
                                            "autocorrelation", "cost per step", "convergence",
                                            "multimodality", "tuning"]


def test_one_chapter_rebuilds_and_the_others_are_reused(report, capsys):
    before = {c.name: (report / c.name / "chapter.json").stat().st_mtime_ns for c in CHAPTERS}
    assert main(["--out", str(report), "--budget", "tiny", "--chapter", "monte_carlo"]) == 0
    after = {c.name: (report / c.name / "chapter.json").stat().st_mtime_ns for c in CHAPTERS}
    assert [n for n in before if before[n] != after[n]] == ["monte_carlo"]
    assert _parse(report / "index.html").articles == [c.name for c in CHAPTERS]
    capsys.readouterr()
    assert main(["--out", str(report), "--open"]) == 0
    assert capsys.readouterr().out.strip() == (report / "index.html").resolve().as_uri()


def test_an_absent_segment_says_so(tmp_path):
    """A chapter whose module is not in this build is shown as not built."""
    absent = Chapter("absent", "Theory", "9", "Absent", "_no_such_segment:run", "x", "y")
    res = run_chapter(absent, tmp_path, budget="tiny")
    assert res.warnings and not res.figures
    assert build_page(tmp_path).exists()


# ---------------------------------------------------------------------------
# The figure check itself: each defect it names is caught, a clean figure passes


def _fig():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt.subplots(figsize=(4, 3), layout="constrained")


def test_figure_check_passes_a_labelled_plot_and_catches_each_defect():
    import matplotlib.pyplot as plt

    fig, ax = _fig()
    ax.plot([1, 2, 3], [1, 4, 9])
    ax.set(xlabel="x", ylabel="y", title="squares")
    assert check_figure(fig) == []
    ax.set_ylabel("")                                     # planted: a missing label
    assert any("no y label" in p for p in check_figure(fig))
    plt.close(fig)
    fig, ax = _fig()
    ax.semilogy([1, 2, 3], [0.40, 0.45, 0.50])            # within one decade: only minor labels
    ax.set(xlabel="x", ylabel="y", title="narrow log axis")
    assert check_figure(fig) == []
    from matplotlib.ticker import NullFormatter

    ax.yaxis.set_minor_formatter(NullFormatter())         # planted: dropping them leaves none
    assert any("fewer than two y tick labels" in p for p in check_figure(fig))
    plt.close(fig)
    import matplotlib

    fig, ax = matplotlib.pyplot.subplots(figsize=(3, 2))  # planted: a long title, no layout
    ax.plot([0, 1], [0, 1])
    ax.set(xlabel="x", ylabel="y", title="a title far too long for a three-inch-wide figure")
    assert any("cut off" in p for p in check_figure(fig))
    plt.close(fig)
    fig, ax = _fig()
    ax.imshow([[0, 1], [1, 0]])
    ax.axis("off")                                        # a picture needs only a title
    assert any("no title" in p for p in check_figure(fig))
    ax.set_title("a picture")
    assert check_figure(fig) == []
    plt.close(fig)


def test_log_ticks_on_a_tiny_runs_short_times_do_not_overprint(monkeypatch):
    """The score chapter's error-against-time panel at the tiny budget: 0.008 to 0.05 s on a
    log axis of a 3.6-inch panel printed 0.008 over 0.01; labels spaced by at least a
    factor 1.4 (of two closer ones the shorter stays) read."""
    from diffusion_course.demo import plotting
    from diffusion_course.demo.plotting import figure, log_ticks

    fig, axes = figure(3, width=3.6, height=3.6)
    for ax in axes[:2]:
        ax.plot([0, 1], [0, 1])
        ax.set(xlabel="x", ylabel="y")
    ax = axes[2]
    ax.loglog([0.00795, 0.0134, 0.0484], [6.6, 0.42, 0.26], "o-")
    ax.set(xlabel="wall-clock seconds", ylabel="sliced W2", title="error against time")
    with monkeypatch.context() as m:
        m.setattr(plotting, "_spaced", lambda values: values)  # planted: no spacing
        log_ticks(ax)
        assert any("x tick labels printed over each other" in p for p in check_figure(fig))
    log_ticks(ax)
    assert check_figure(fig) == []
    log_ticks(ax, num=3)
    log_ticks(ax, [0.26, 0.42, 6.6], axis="y")
    assert check_figure(fig) == []
    log_ticks(ax, [0.09, 0.1, 0.2], axis="y")
    assert list(ax.yaxis.get_majorticklocs()) == [0.1, 0.2]
    fig.clf()


# ---------------------------------------------------------------------------
# The page in a real browser

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
          "--disable-component-update", "--disable-sync", "--no-first-run",
          "--enable-logging=stderr", "--v=0", "--virtual-time-budget=10000"]
# Records images that failed to load; added to a copy of the page only (the page has no script).
_PROBE = ("<script>window.addEventListener('load', function () { var bad = []; "
          "for (var i = 0; i < document.images.length; i++) { var im = document.images[i]; "
          "if (!im.complete || im.naturalWidth === 0) bad.push(im.getAttribute('src')); } "
          "document.body.setAttribute('data-broken', bad.join('|')); "
          "document.body.setAttribute('data-images', String(document.images.length)); });"
          "</script></body>")


def _chromium(tmp_path, *args):
    profile = tmp_path / f"profile{len(list(tmp_path.glob('profile*')))}"
    return subprocess.run([CHROMIUM, *_FLAGS, f"--user-data-dir={profile}", *args],
                          capture_output=True, text=True, timeout=120)


@pytest.mark.skipif(CHROMIUM is None, reason="no headless Chromium on this machine "
                    "(Debian package 'chromium'; .ci/run installs it when it runs as root)")
def test_page_in_headless_chromium(report, tmp_path):
    index = report / "index.html"
    shot = tmp_path / "page.png"
    run = _chromium(tmp_path, f"--screenshot={shot}", "--window-size=1280,2000", index.as_uri())
    assert run.returncode == 0, run.stderr[-2000:]
    assert shot.stat().st_size > 20_000                   # a rendered page, not a blank one
    consoles = [line for line in run.stderr.splitlines() if ":CONSOLE" in line]
    assert consoles == []
    probe = report / "_probe.html"
    probe.write_text(index.read_text().replace("</body>", _PROBE))
    # A planted broken image must be reported, or the probe proves nothing.
    planted = report / "_planted.html"
    planted.write_text(index.read_text().replace("</body>", '<img src="no/such.png" alt="x">'
                                                             + _PROBE))
    try:
        dom = _chromium(tmp_path, "--dump-dom", probe.as_uri()).stdout
        bad = _chromium(tmp_path, "--dump-dom", planted.as_uri()).stdout
    finally:
        probe.unlink()
        planted.unlink()
    assert 'data-broken=""' in dom and f'data-images="{len(_parse(index).images)}"' in dom
    assert 'data-broken="no/such.png"' in bad



def test_fig7_mutations_keep_what_they_should():
    """Fig. 7's proposals come from a real chain state: the lens perturbation moves only x_1,
    the bidirectional mutation keeps x_0 .. x_l and the suffix after the d deleted vertices,
    and the acceptance probabilities are probabilities."""
    from diffusion_course.demo.rendering import _scene
    from diffusion_course.demo.rendering_mlt import mutation_examples

    ex = mutation_examples(_scene("glass_table", 16), seed=0, chains=64, bootstrap=1024)
    x, y, a, _ = ex["lens"]
    assert x.shape == y.shape and 0.0 <= a <= 1.0
    assert torch.equal(x[0], y[0]) and torch.equal(x[2:], y[2:]) and not torch.equal(x[1], y[1])
    x, y, a, ch = ex["bidirectional"]
    l, d, n = ch["l"], ch["d"], ch["n"]
    assert len(y) == len(x) - d + n and 0.0 <= a <= 1.0
    assert torch.equal(x[:l + 1], y[:l + 1])
    assert torch.equal(x[l + d + 1:], y[l + n + 1:])


def test_every_chapter_names_an_exercise_that_exists():
    from diffusion_course.exercises import catalog

    names = set(catalog.load())
    for c in CHAPTERS:
        assert c.exercise is None or c.exercise in names, (c.name, c.exercise)
