"""Checkpoints that survive anything: rotation, verified loads, fallback, stale temporaries."""

import os
import shutil

import pytest
import torch
import yaml

from diffusion_course.errors import EXIT_CHECKPOINT, CheckpointError
from diffusion_course.train import build_config, load_checkpoint, train
from diffusion_course.train.cli import main as train_main
from diffusion_course.train.sample import main as sample_main


def raw(tmp_path, **train_kv):
    return {"model": {"name": "vae", "latent_dim": 2, "hidden": [16], "iwae_k": 4},
            "data": {"name": "digits", "binarize": True},
            "train": {"steps": 12, "batch_size": 32, "eval_every": 4, "checkpoint_every": 4,
                      "eval_size": 32, "progress": False, **train_kv},
            "out_dir": str(tmp_path)}


def test_the_last_two_are_kept_and_a_fresh_run_clears_them(tmp_path):
    train(build_config(raw(tmp_path)))
    names = sorted(p.name for p in tmp_path.glob("checkpoint*"))
    assert names == ["checkpoint.1.pt", "checkpoint.pt"]
    assert load_checkpoint(tmp_path / "checkpoint.pt")["step"] == 12
    assert load_checkpoint(tmp_path / "checkpoint.1.pt")["step"] == 8
    train(build_config(raw(tmp_path, keep_checkpoints=3, steps=4)))  # fresh: old ones go
    assert sorted(p.name for p in tmp_path.glob("checkpoint*")) == ["checkpoint.pt"]


def _damage(path, how):
    data = path.read_bytes()
    if how == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif how == "empty":
        path.write_bytes(b"")
    elif how == "random":
        path.write_bytes(os.urandom(4096))
    else:  # one flipped byte inside the tensor data: torch loads it without complaint
        ck = torch.load(path, weights_only=True)
        key = next(iter(ck["model"]))
        ck["model"][key].view(-1)[0] += 1.0
        torch.save(ck, path)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """One short run, trained once; each case damages its own copy."""
    folder = tmp_path_factory.mktemp("trained")
    train(build_config(raw(folder, steps=4, keep_checkpoints=1)))
    return folder / "checkpoint.pt"


@pytest.mark.parametrize("how,message", [("truncated", "truncated or not a checkpoint"),
                                         ("empty", "is empty"),
                                         ("random", "truncated or not a checkpoint"),
                                         ("flipped", "do not match the SHA-256 digest")])
def test_an_unreadable_checkpoint_is_a_named_error_with_its_own_code(tmp_path, capsys, trained,
                                                                     how, message):
    ck = tmp_path / "checkpoint.pt"
    shutil.copy(trained, ck)
    _damage(ck, how)
    with pytest.raises(CheckpointError, match=message):
        load_checkpoint(ck, training=True)
    out = tmp_path / "s.pt"
    assert sample_main(["--checkpoint", str(ck), "--num", "2", "--out", str(out)]) == 4
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(ck) in err[0] and err[0].startswith("dcourse sample: error:")
    # resuming finds no readable checkpoint: the same code, no traceback
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(raw(tmp_path, steps=8, keep_checkpoints=1)))
    assert train_main(["--config", str(path), "--resume"]) == EXIT_CHECKPOINT


def test_resume_falls_back_to_the_previous_checkpoint_bit_exactly(tmp_path):
    whole = train(build_config(raw(tmp_path / "whole")))
    train(build_config(raw(tmp_path / "cut", steps=8)))  # checkpoints at steps 4 and 8
    _damage(tmp_path / "cut" / "checkpoint.pt", "truncated")
    with pytest.warns(RuntimeWarning, match=r"truncated.*resuming from the older .*checkpoint\.1"
                                            r"\.pt' \(step 4\)"):
        resumed = train(build_config(raw(tmp_path / "cut")), resume=True)
    for k, v in whole.model.state_dict().items():
        assert torch.equal(resumed.model.state_dict()[k], v), k


def test_stale_temporaries_are_removed_at_start(tmp_path):
    tmp_path.mkdir(exist_ok=True)
    stale = [tmp_path / ".checkpoint.pt.ab12cd.tmp", tmp_path / ".metrics.json.x1.tmp"]
    for p in stale:
        p.write_bytes(b"half a file")
    train(build_config(raw(tmp_path, steps=4)))
    assert not any(p.exists() for p in stale)
    assert not list(tmp_path.glob(".*.tmp"))
