"""One error style for every ``dcourse`` sub-command: one line naming the input, the
documented exit code, "did you mean" for names, ``--debug`` for the traceback.

Each sub-command is driven in-process (``diffusion_course.cli.main(argv)``) with each
class of bad input; all of them fail before any real work starts.
"""

import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml

from diffusion_course.cli import COMMANDS, main

ROOT = Path(__file__).resolve().parent.parent
NO_CUDA = not torch.cuda.is_available()


def run(capsys, *argv):
    code = main(list(argv))
    # a render that got as far as writing has shown its progress bar (tqdm, on stderr)
    err = [line for line in capsys.readouterr().err.strip().splitlines() if "spp/s" not in line]
    return code, err


def one_line(err, command, *needles):
    assert len(err) == 1, err
    assert err[0].startswith(f"dcourse {command}: error: "), err[0]
    for needle in needles:
        assert needle in err[0], (needle, err[0])


@pytest.fixture
def files(tmp_path):
    """A YAML syntax error, a train config, a study config, a scene with a typo."""
    bad = tmp_path / "bad.yaml"
    bad.write_text("train:\n  steps: [1, 2\n  lr: 0.1\n")
    train = tmp_path / "train.yaml"
    train.write_text(yaml.safe_dump({
        "model": {"name": "vae", "latent_dim": 2, "hidden": [8]},
        "data": {"name": "digits", "binarize": True},
        "train": {"steps": 2, "batch_size": 8, "progress": False, "eval_size": 16},
        "out_dir": str(tmp_path / "run")}))
    study = tmp_path / "study.yaml"
    study.write_text((ROOT / "configs" / "study_funnel.yaml").read_text())
    scene = yaml.safe_load((ROOT / "configs" / "scenes" / "cornell_box.yaml").read_text())
    scene["camera"]["resolutoin"] = scene["camera"].pop("resolution")
    typo = tmp_path / "typo.yaml"
    typo.write_text(yaml.safe_dump(scene))
    return {"bad": str(bad), "train": str(train), "study": str(study), "typo": str(typo),
            "missing": str(tmp_path / "nope.yaml"), "tmp": tmp_path}


def test_unknown_command_suggests_the_nearest(capsys):
    code, err = run(capsys, "trian")
    assert code == 2 and len(err) == 1
    assert "unknown command 'trian'" in err[0] and "did you mean 'train'?" in err[0]


def test_version_and_help_list_the_exit_codes(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.startswith("dcourse 0.")
    for name in COMMANDS:
        assert main([name, "--help"]) == 0, name
        out = capsys.readouterr().out
        assert "exit codes:" in out and "3  training diverged" in out and "--debug" in out, name
    # the tour's help speaks to its user, not of its module's internal contract
    main(["demo", "--help"])
    assert "run(out_dir" not in capsys.readouterr().out


@pytest.mark.parametrize("case", [
    # (command, argv, exit code, words the one line must hold)
    ("train", ["--config", "{missing}"], 2, ["nope.yaml", "does not exist"]),
    ("train", ["--config", "{bad}"], 2, ["bad.yaml", "line 3", "not valid YAML"]),
    ("train", ["--config", "{train}", "--set", "train.stepz=3"], 2,
     ["train.stepz: unknown key", "did you mean 'steps'?"]),
    ("train", ["--config", "{train}", "--set", "train.steps=many"], 2,
     ["train.steps must be an integer"]),
    ("train", ["--config", "{train}", "--set", "train.lr=-1"], 2, ["train.lr must be > 0"]),
    ("train", ["--config", "{train}", "--set", "out_dir={train}/sub"], 2,
     ["out_dir", "cannot be created"]),
    ("train", [], 2, ["--config"]),
    ("sample", ["--checkpoint", "{missing}", "--out", "x.png"], 2, ["nope.yaml", "does not exist"]),
    ("sample", ["--checkpoint", "{train}", "--out", "x.png", "--num", "0"], 2, ["--num must be >= 1"]),
    ("sample", ["--checkpoint", "{train}", "--out", "x.png", "--num", "lots"], 2,
     ["--num", "invalid int value"]),
    ("render", ["--scene", "{missing}", "--spp", "1"], 2, ["nope.yaml", "No such file"]),
    ("render", ["--scene", "{bad}", "--spp", "1"], 2, ["scene file", "bad.yaml", "line 3"]),
    ("render", ["--scene", "{typo}", "--spp", "1"], 2,
     ["camera", "resolutoin", "did you mean 'resolution'?"]),
    ("render", ["--scene", "{typo}", "--spp", "0"], 2, ["--spp"]),
    ("render", ["--scene", str(ROOT / "configs" / "scenes" / "cornell_box.yaml"), "--spp", "1",
                "--resolution", "4", "4", "--out", "{train}/sub"], 2, ["train.yaml", "Not a directory"]),
    ("render", ["--scene", "{typo}", "--spp", "x"], 2, ["--spp", "invalid int value"]),
    ("sgld", ["--config", "{missing}"], 2, ["nope.yaml", "does not exist"]),
    ("sgld", ["--config", "{bad}"], 2, ["line 3", "not valid YAML"]),
    ("sgld", ["--config", str(ROOT / "configs" / "sgld_wells.yaml"), "--set", "chian=3"], 2,
     ["wells.chian: unknown key", "did you mean 'chains'?"]),
    ("sgld", ["--config", str(ROOT / "configs" / "sgld_wells.yaml"), "--set", "chains=many"], 2,
     ["chains must be"]),
    ("sgld", ["--config", str(ROOT / "configs" / "sgld_wells.yaml"), "--set", "chains=0"], 2,
     ["chains"]),
    ("sample-target", ["--config", "{missing}"], 2, ["nope.yaml", "does not exist"]),
    ("sample-target", ["--config", "{bad}"], 2, ["line 3"]),
    ("sample-target", ["--config", "{study}", "--set", "num_sample=3"], 2,
     ["num_sample: unknown key", "did you mean 'num_samples'?"]),
    ("sample-target", ["--config", "{study}", "--set", "chains=many"], 2,
     ["chains must be an integer"]),
    ("sample-target", ["--config", "{study}", "--set", "chains=0"], 2, ["chains must be"]),
    ("sample-target", ["--config", "{study}", "--set", "kernels=[{{name: mlaa}}]"], 2,
     ["kernels[0].name: unknown kernel 'mlaa'", "did you mean 'mala'?"]),
    ("demo", ["--chapter", "samplr"], 2, ["--chapter", "invalid choice"]),
    ("demo", ["--out", "{train}/sub"], 2, ["train.yaml"]),
], ids=lambda c: f"{c[0]}:{' '.join(c[1])[:40]}")
def test_bad_input_is_one_line_with_its_code(capsys, files, case):
    command, argv, code, needles = case
    argv = [a.format(**files) for a in argv]
    got, err = run(capsys, command, *argv)
    assert got == code, err
    one_line(err, command, *needles)


@pytest.mark.skipif(not NO_CUDA, reason="CUDA is available here")
@pytest.mark.parametrize("command,argv", [
    ("train", ["--config", "{train}", "--device", "cuda"]),
    ("train", ["--config", "{train}", "--set", "train.device=cuda"]),
    ("sample", ["--checkpoint", "{train}", "--out", "x.png", "--device", "cuda"]),
    ("render", ["--scene", "{typo}", "--spp", "1", "--device", "cuda"]),
    ("sgld", ["--config", str(ROOT / "configs" / "sgld_wells.yaml"), "--device", "cuda"]),
])
def test_an_unavailable_device_is_refused_up_front(capsys, files, command, argv):
    got, err = run(capsys, command, *[a.format(**files) for a in argv])
    assert got == 2
    one_line(err, command, "cuda")
    assert "CUDA is not available" in err[0] or "is_available() is False" in err[0]


def test_debug_prints_the_traceback(capsys, files):
    code = main(["train", "--config", files["bad"], "--debug"])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" in err and err.strip().splitlines()[-1].startswith(
        "dcourse train: error:")


def test_train_refuses_an_existing_run_folder_without_resume_or_overwrite(capsys, files):
    assert main(["train", "--config", files["train"]]) == 0
    capsys.readouterr()
    code, err = run(capsys, "train", "--config", files["train"])
    assert code == 2
    one_line(err, "train", "already holds a run", "--resume", "--overwrite")
    assert main(["train", "--config", files["train"], "--overwrite"]) == 0
    assert main(["train", "--config", files["train"], "--resume", "--set", "train.steps=3"]) == 0


def test_scripts_share_the_style(files):
    """The scripts are the same commands: one line, the same code, no traceback."""
    for script, argv in [("sgld.py", ["--config", files["missing"]])]:
        proc = subprocess.run([sys.executable, str(ROOT / "scripts" / script), *argv],
                              capture_output=True, text=True, timeout=120,
                              env={"OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"})
        assert proc.returncode == 2, proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr


def test_sample_target_writes_the_error_against_time_figure(tmp_path, capsys):
    import json

    cfg = tmp_path / "study.yaml"
    cfg.write_text(yaml.safe_dump({
        "target": {"name": "gaussian", "dim": 2},
        "kernels": [{"name": "mala", "step_size": 0.5}, {"name": "ula", "step_size": 0.1}],
        "chains": 8, "warmup": 100, "num_samples": 400, "seed": 3, "out_dir": str(tmp_path / "s")}))
    assert main(["sample-target", "--config", str(cfg)]) == 0
    report = json.loads((tmp_path / "s" / "study.json").read_text())
    assert (tmp_path / "s" / "error_vs_time.png").read_bytes()[:4] == b"\x89PNG"
    mala = report["runs"]["mala step_size=0.5"]
    assert mala["num_samples"][-1] == 400 and mala["seconds"] == sorted(mala["seconds"])
    # 8 x 400 MALA draws of N(0, I_2): the standardized mean error has a standard error of
    # about sqrt(tau / 3200) ~ 0.03 for an autocorrelation time tau ~ 3; 0.3 is ~10 of them
    assert mala["final_error"] < 0.3
    assert 0 < mala["accept_rate"] < 1 and report["runs"]["ula step_size=0.1"]["divergences"] == 0
