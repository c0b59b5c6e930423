"""Workspace, overlay and the ``dcourse exercise`` commands, on a temporary workspace."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from diffusion_course.exercises import catalog, cli, overlay, workspace
from diffusion_course.exercises.regions import module_path, parse

# With a student's workspace active, library modules are the student's: these tests
# judge the reference, so they need the overlay off (DCOURSE_EXERCISES=off).
pytestmark = pytest.mark.skipif(overlay.install() is not None,
                                reason="an exercise workspace shadows library modules; "
                                "run with DCOURSE_EXERCISES=off to test the reference")

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def ws(tmp_path, monkeypatch):
    # The env var keeps start from writing the checkout's .dcourse-exercises.
    monkeypatch.setenv(overlay.ENV, str(tmp_path / "ws"))
    return tmp_path / "ws"


def _region(path, rid):
    return {r.id: r for r in parse(path.read_text())}[rid]


def test_start_stubs_only_this_exercise_and_keeps_student_edits(ws):
    workspace.start("langevin", ws)
    rules = module_path("diffusion_course.samplers.rules", ws)
    assert 'raise NotImplementedError("langevin.1")' in rules.read_text()
    assert "log_prob_new - log_prob_old" in rules.read_text()  # mh's region keeps its reference
    # the student writes langevin.1, then starts mh, which shares rules.py
    text = rules.read_text().replace('    raise NotImplementedError("langevin.1")',
                                     "    return x + step_size * score + (2.0 * step_size) ** 0.5 * noise")
    rules.write_text(text)
    _, msgs = workspace.start("mh", ws)
    assert "(2.0 * step_size) ** 0.5" in "\n".join(_region(rules, "langevin.1").body)
    assert 'raise NotImplementedError("mh.1")' in rules.read_text()
    # starting langevin again never overwrites
    _, msgs = workspace.start("langevin", ws)
    assert "already started" in msgs[0]
    assert workspace.edited_steps(catalog.exercise("langevin"), ws) == ["langevin.1"]


def test_reset_asks_first_and_force_restubs(ws):
    workspace.start("annealed", ws)
    f = module_path("diffusion_course.samplers.langevin", ws)
    f.write_text(f.read_text().replace('    raise NotImplementedError("annealed.2")',
                                       "    step_scales = levels"))
    assert workspace.reset("annealed", ws, confirm=lambda q: "n") == ["nothing changed"]
    assert "step_scales = levels" in f.read_text()
    workspace.reset("annealed", ws, force=True)
    assert 'raise NotImplementedError("annealed.2")' in f.read_text()
    assert "step_scales = levels\n" not in f.read_text()


def test_upto_keeps_the_reference_of_earlier_steps(ws):
    workspace.start("hmc", ws, upto=2)
    integ = module_path("diffusion_course.samplers.integrators", ws)
    assert _region(integ, "hmc.1").body == catalog.step("hmc.1").region.body
    assert 'raise NotImplementedError("hmc.2")' in module_path("diffusion_course.samplers.hmc", ws).read_text()
    with pytest.raises(ValueError, match="--upto"):
        workspace.start("brownian", ws, upto=7)


def _run(args, env_ws, **kw):
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    env[overlay.ENV] = str(env_ws)
    return subprocess.run([sys.executable, *args], env=env, capture_output=True, text=True,
                          timeout=120, cwd=ROOT, **kw)


def test_overlay_runs_the_students_code_inside_the_real_kernel(ws):
    workspace.start("langevin", ws, upto=2)
    rules = module_path("diffusion_course.samplers.rules", ws)
    # a planted mistake in the student's copy: the noise sqrt(h) instead of sqrt(2h)
    rules.write_text(rules.read_text().replace("(2.0 * step_size) ** 0.5", "step_size ** 0.5", 1))
    code = ("import torch, diffusion_course.samplers.rules as r\n"
            "from diffusion_course.samplers.langevin import ULA\n"
            "print(r.__file__)\n"
            "x = torch.zeros(4, 1, dtype=torch.float64)\n"
            "class T:\n    def grad_log_prob(self, x): return torch.zeros_like(x)\n"
            "k = ULA(step_size=0.5); s = k.init(x, T())\n"
            "s, _ = k.step(s, T(), torch.Generator().manual_seed(0))\n"
            "from diffusion_course.samplers.base import standard_normal\n"
            "xi = standard_normal(x, torch.Generator().manual_seed(0))\n"
            "print(float((s.x / xi).mean()))\n"
            "r.langevin_log_density(x, x, x, 0.1)\n")  # step 2 is still a stub
    out = _run(["-c", code], ws)
    assert out.returncode == 1 and "NotImplementedError: langevin.2" in out.stderr, out.stderr
    assert "exercise step langevin.2 is not written yet" in out.stderr
    path, ratio = out.stdout.split()
    assert Path(path) == rules
    assert abs(float(ratio) - 0.5 ** 0.5) < 1e-6  # the student's sqrt(h), not the reference's 1.0


def test_status_lists_shadowed_modules_and_off_disables(ws, monkeypatch, capsys):
    workspace.start("sgld", ws)
    assert cli.main(["status"]) == 0
    out = capsys.readouterr().out
    assert "overlay:   on" in out
    assert "diffusion_course.optim.loss" in out and "diffusion_course.optim.sgld" in out
    monkeypatch.setenv(overlay.ENV, "off")
    assert overlay.active_workspace() is None and overlay.install() is None


def test_cli_commands(ws, capsys):
    for sub in ("list", "start", "check", "hint", "reveal", "reset", "status"):
        with pytest.raises(SystemExit) as e:
            cli.main([sub, "--help"])
        assert e.value.code == 0
    assert cli.main(["list"]) == 0
    assert "brownian" in capsys.readouterr().out
    assert cli.main(["start", "mh", "--dir", str(ws)]) == 0
    assert cli.main(["check", "mh", "--dir", str(ws)]) == 1
    out = capsys.readouterr().out
    assert out.count("[not started]") == 2 and "hint:" in out
    assert cli.main(["reveal", "mh.2"]) == 0 and "log_uniform < log_ratio" in capsys.readouterr().out
    assert cli.main(["hint", "mh.1"]) == 0 and "Hastings" in capsys.readouterr().out
    assert cli.main(["hint", "mh.9"]) == 2 and "no step 9" in capsys.readouterr().err
    assert cli.main(["start", "nosuch"]) == 2 and "unknown exercise" in capsys.readouterr().err
    # fill the region in with the reference: the step passes
    rules = module_path("diffusion_course.samplers.rules", ws)
    ref = "\n".join(catalog.step("mh.2").region.body)
    rules.write_text(rules.read_text().replace('    raise NotImplementedError("mh.2")', ref))
    assert cli.main(["check", "mh", "--step", "2", "--dir", str(ws)]) == 0
    assert "[PASS] mh.2" in capsys.readouterr().out


def test_notebook_runs_top_to_bottom_with_the_reference_filled_in(ws):
    nbformat = pytest.importorskip("nbformat", reason="nbformat is not installed (dev extra)")
    nbclient = pytest.importorskip("nbclient", reason="nbclient is not installed (dev extra)")
    from diffusion_course.exercises.notebook import write_notebook
    from diffusion_course.exercises.regions import render

    ex = catalog.exercise("mh")
    workspace.start("mh", ws)
    path = write_notebook(ex, ws)
    for module in ex.modules:  # the student's answer: the reference itself
        f = module_path(module, ws)
        f.write_text(render(f.read_text(), replace={s.id: list(s.region.body) for s in ex.steps}))
    nb = nbformat.read(str(path), as_version=4)
    try:
        client = nbclient.NotebookClient(nb, timeout=120, kernel_name="python3",
                                         resources={"metadata": {"path": str(ws)}})
        client.execute()
    except Exception as e:  # no kernel can start here (e.g. no ipykernel): skip, saying why
        started = isinstance(e, nbclient.exceptions.CellExecutionError)
        if not started and "kernel" in f"{type(e).__name__} {e}".lower():
            pytest.skip(f"a Jupyter kernel could not start: {e!r}")
        raise
    text = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code"
                   for o in c.get("outputs", []))
    assert "2/2 steps pass" in text, text
    assert str(module_path("diffusion_course.samplers.rules", ws)) in text  # the overlay's copy
