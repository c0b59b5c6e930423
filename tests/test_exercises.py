"""The exercise system: regions, catalog, skeletons, --upto, mutants, bad student code.

Everything runs in-process on the library's own text (no workspace is
written into the checkout); the whole file takes a few seconds.
"""

from __future__ import annotations

import pytest

from diffusion_course.exercises import catalog, mutants, overlay
from diffusion_course.exercises.check import check_sources, format_report
from diffusion_course.exercises.regions import (PACKAGE_ROOT, RegionError, library_regions,
                                                module_path, parse, render)
from diffusion_course.exercises.runner import FAIL, NOT_STARTED, PASS

# With a student's workspace active, library modules are the student's: these tests
# judge the reference, so they need the overlay off (DCOURSE_EXERCISES=off).
pytestmark = pytest.mark.skipif(overlay.install() is not None,
                                reason="an exercise workspace shadows library modules; "
                                "run with DCOURSE_EXERCISES=off to test the reference")

EXERCISES = list(catalog.load())


def _library(ex):
    return {m: (module_path(m).read_text(), str(module_path(m))) for m in catalog.exercise(ex).modules}


def _stubbed(ex, from_step=1):
    e = catalog.exercise(ex)
    ids = {s.id for s in e.steps if s.number >= from_step}
    return {m: (render(t, ids), f"<skeleton>/{m}") for m, (t, _) in _library(ex).items()}


# -- regions -------------------------------------------------------------------


def test_every_library_region_parses_and_reference_render_is_identity():
    files = [p for p in PACKAGE_ROOT.rglob("*.py") if "### BEGIN SOLUTION" in p.read_text()
             and "exercises" not in p.relative_to(PACKAGE_ROOT).parts]
    assert files, "the library carries exercise regions"
    for p in files:
        text = p.read_text()
        regions = parse(text, str(p))
        assert regions
        assert render(text) == text
        # every region replaced by its own reference body: the file is unchanged
        assert render(text, replace={r.id: list(r.body) for r in regions}) == text
        for r in regions:
            assert 1 <= len(r.body) <= 15, f"{r.id}: one idea is 1-15 lines"
        # the stubbed file compiles and keeps the markers, so it parses again
        stubbed = render(text, {r.id for r in regions})
        compile(stubbed, str(p), "exec")
        assert [r.id for r in parse(stubbed)] == [r.id for r in regions]


def test_parser_rejects_nesting_unclosed_and_duplicates():
    nested = "### BEGIN SOLUTION a.1\n### BEGIN SOLUTION a.2\n### END SOLUTION\n### END SOLUTION\n"
    with pytest.raises(RegionError, match="never nest"):
        parse(nested)
    with pytest.raises(RegionError, match="no END"):
        parse("    ### BEGIN SOLUTION a.1\n    x = 1\n")
    dup = "### BEGIN SOLUTION a.1\n### END SOLUTION\n### BEGIN SOLUTION a.1\n### END SOLUTION\n"
    with pytest.raises(RegionError, match="twice"):
        parse(dup)
    with pytest.raises(RegionError, match="bad id"):
        parse("### BEGIN SOLUTION Langevin\n### END SOLUTION\n")


def test_default_stub_and_custom_stub():
    text = ("def f(x):\n    ### BEGIN SOLUTION a.1\n    return x\n    ### END SOLUTION\n"
            "def g(x):\n    ### BEGIN SOLUTION a.2\n    return 2 * x\n    ### END SOLUTION\n"
            "    #: y = x  # TODO\n    #: raise NotImplementedError(\"a.2\")\n")
    out = render(text, {"a.1", "a.2"})
    assert 'raise NotImplementedError("a.1")' in out
    assert "    y = x  # TODO\n" in out and "#:" not in out


def test_catalog_covers_every_region_in_course_order():
    cat = catalog.load()
    assert set(library_regions()) == {s.id for e in cat.values() for s in e.steps}
    sections = [e.section for e in cat.values()]
    numbers = [tuple(int(x) for x in s.split()[0].split("-")[0].split(".")) for s in sections]
    assert numbers == sorted(numbers), "exercises follow the course's section order"
    for e in cat.values():
        assert 2 <= len(e.steps) <= 6 and e.title and e.section
        assert all(s.hint and s.title and s.equation and s.reading for s in e.steps)


# -- the guards -------------------------------------------------------------------


@pytest.mark.parametrize("ex", EXERCISES)
def test_reference_passes_every_checker(ex):
    results = check_sources(ex, _library(ex))
    assert [r.status for r in results] == [PASS] * len(results), format_report(ex, results)


@pytest.mark.parametrize("ex", EXERCISES)
def test_fresh_skeleton_is_not_started_everywhere(ex):
    results = check_sources(ex, _stubbed(ex))
    report = format_report(ex, results)
    assert [r.status for r in results] == [NOT_STARTED] * len(results), report
    assert "Traceback" not in report


@pytest.mark.parametrize("ex", EXERCISES)
def test_upto_passes_the_earlier_steps(ex):
    n = len(catalog.exercise(ex).steps)
    for k in range(2, n + 1):
        results = check_sources(ex, _stubbed(ex, from_step=k))
        assert [r.status for r in results] == [PASS] * (k - 1) + [NOT_STARTED] * (n - k + 1), \
            format_report(ex, results)


MUTANTS = mutants.load()


@pytest.mark.parametrize("m", MUTANTS, ids=[f"{m.step}:{m.name}" for m in MUTANTS])
def test_mutant_killed_and_named(m):
    o = mutants.run_mutant(m)
    assert not o.stale, f"stale mutant: {m.find!r} no longer occurs once in region {m.step}"
    assert o.killed, f"{m.step} passes with the mistake {m.name!r}"
    assert o.looks_like == m.name, f"named {o.looks_like!r}; message: {o.message}"


def test_three_mutants_per_exercise():
    for ex in EXERCISES:
        assert sum(m.step.split(".")[0] == ex for m in MUTANTS) >= 3, ex


def test_stale_mutant_is_reported():
    m = mutants.Mutant("langevin.1", "anything", "text that is not in the region", "x")
    o = mutants.run_mutant(m)
    assert o.stale and not o.killed


# -- bad student code -------------------------------------------------------------


def _student(ex, step, body_lines):
    s = catalog.step(step)
    src = _library(ex)
    text = render(src[s.module][0], replace={step: body_lines})
    src[s.module] = (text, f"/student/{s.module.replace('.', '/')}.py")
    return src


@pytest.mark.parametrize("body, expect", [
    (['    raise TypeError("oops")'], "raised TypeError: oops"),
    (["    return x[:1]"], "expected shape"),
    (["    return (x + score).float()"], "expected dtype"),
    (["    return x * float('nan')"], "NaN or infinite"),
    (["    return 'x'"], "expected a torch.Tensor"),
    (["    return x +"], "SyntaxError"),
    (["    import sys", "    sys.exit(3)"], "sys.exit(3)"),
    (["    raise NotImplementedError"], "raised NotImplementedError"),
    (["    raise ValueError('v' * 10000)"], "v ..."),
])
def test_bad_student_code_gets_a_clear_message(body, expect):
    (r,) = check_sources("langevin", _student("langevin", "langevin.1", body), steps={1})
    assert r.status == FAIL and expect in r.message, r.message
    assert "Traceback" not in r.message


def test_endless_loop_hits_the_time_limit_and_printing_is_capped():
    body = ["    while True:", "        print('still going' * 100)"]
    (r,) = check_sources("langevin", _student("langevin", "langevin.1", body), steps={1},
                         time_limit=0.5)
    assert r.status == FAIL and "time limit" in r.message
    assert len(r.output) < 3000 and "more characters not shown" in r.output


def test_library_is_not_modified_by_checking():
    before = {p: p.read_text() for p in PACKAGE_ROOT.rglob("*.py")}
    check_sources("mh", _student("mh", "mh.1", ["    log_ratio = log_prob_old"]))
    assert before == {p: p.read_text() for p in PACKAGE_ROOT.rglob("*.py")}


# -- the integration tier (fresh interpreters with the overlay; slow) --------------

INTEGRATION_MUTANTS = {  # step -> a mutant that its integration checker alone must catch
    "mh.1": "Hastings term left out",
    "ddpm.3": "noise scaled by the variance, not its square root",
    "annealed.2": "relative to the largest sigma instead of the smallest",
    "langevin.1": "noise sqrt(h) instead of sqrt(2h)",
    "langevin.3": "forward and backward proposal terms swapped",
    "hmc.3": "kinetic energy left out of the test",
    "sgld.2": "noise left out (plain SGD)",
    "pathtrace.3": "throughput multiplied by q instead of divided",
    "pssmlt.3": "b from the sum of c, not the mean",
    "score.3": "score subtracted (a gradient-descent sign)",
}


@pytest.mark.slow
@pytest.mark.parametrize("step", sorted(INTEGRATION_MUTANTS))
def test_integration_checker_passes_reference_and_catches_a_mistake(step):
    from diffusion_course.exercises.checks import checks_for
    from diffusion_course.exercises.runner import Context, run_step

    (check,) = [c for c in checks_for(step, ("integration",))]
    ex = step.split(".")[0]
    ref = run_step(step, [check], Context(sources=_library(ex)), time_limit=240)
    assert ref.status == PASS, ref.message
    (m,) = [m for m in MUTANTS if m.step == step and m.name == INTEGRATION_MUTANTS[step]]
    module, text = mutants.mutated_source(m)
    src = _library(ex)
    src[module] = (text, f"<mutant>/{module}")
    bad = run_step(step, [check], Context(sources=src), time_limit=240)
    assert bad.status == FAIL, f"the integration checker of {step} passes {m.name!r}"
