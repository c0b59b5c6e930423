"""The training loop: determinism, exact resume, atomic checkpoints, clean stops."""

import json
import math

import pytest
import torch
import yaml

from diffusion_course.train import NonFiniteLossError, build_config, load_checkpoint, train
from diffusion_course.train import checkpoint as ckpt_mod
from diffusion_course.train.cli import main as train_main
from diffusion_course.train.loop import batch_indices
from diffusion_course.train.sample import main as sample_main


def tiny(tmp_path, model="vae", **train_kv):
    model_cfg = ({"name": "vae", "latent_dim": 2, "hidden": [16], "iwae_k": 10}
                 if model == "vae" else
                 {"name": "hvae", "latent_dims": [3, 2], "hidden": [16], "iwae_k": 10,
                  "kl_warmup_steps": 10, "free_bits": 0.1})
    raw = {"model": model_cfg,
           "data": {"name": "digits", "binarize": True},
           "train": {"steps": 24, "batch_size": 32, "eval_every": 6, "checkpoint_every": 8,
                     "eval_size": 64, "progress": False, **train_kv},
           "out_dir": str(tmp_path)}
    return build_config(raw)


def weights(model):
    return {k: v.clone() for k, v in model.state_dict().items()}


def assert_same(a, b):
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


def strip_time(records):
    return [{k: v for k, v in r.items() if k != "wall_time"} for r in records]


def test_batch_indices_walk_epochs_without_repeats():
    n, b = 37, 8
    rows = torch.cat([batch_indices(s, b, n, seed=3) for s in range(37)])  # 8 epochs exactly
    for epoch in rows.reshape(8, n):
        assert torch.equal(epoch.sort().values, torch.arange(n))
    assert torch.equal(batch_indices(5, b, n, 3), batch_indices(5, b, n, 3))  # pure
    assert not torch.equal(batch_indices(0, b, n, 3), batch_indices(0, b, n, 4))


def test_run_folder_contents_and_determinism(tmp_path):
    r1 = train(tiny(tmp_path / "a"))
    r2 = train(tiny(tmp_path / "b"))
    assert_same(weights(r1.model), weights(r2.model))
    assert strip_time(r1.records) == strip_time(r2.records)
    run = tmp_path / "a"
    for name in ("config.yaml", "checkpoint.pt", "metrics.csv", "metrics.json", "curve.png"):
        assert (run / name).is_file(), name
    # the resolved config rebuilds the same run config
    assert build_config(yaml.safe_load((run / "config.yaml").read_text())) == tiny(run)
    recs = json.loads((run / "metrics.json").read_text())
    assert [r["step"] for r in recs] == [0, 6, 12, 18, 24]
    assert {"elbo", "iwae10", "wall_time", "train_loss"} <= set(recs[-1])
    times = [r["wall_time"] for r in recs]
    assert times == sorted(times) and times[0] == 0.0
    header = (run / "metrics.csv").read_text().splitlines()[0].split(",")
    assert header[:3] == ["step", "wall_time", "train_loss"]
    # training improved the held-out bound on digits
    assert recs[-1]["elbo"] > recs[0]["elbo"] + 1.0  # evaluation noise is ~0.1 nat
    ck = load_checkpoint(run / "checkpoint.pt")
    assert ck["step"] == 24 and ck["config"]["train"]["steps"] == 24


@pytest.mark.parametrize("model,extra", [
    ("vae", {}), ("hvae", {"ema_decay": 0.9}),
    ("vae", {"ema_decay": 0.5, "warmup_steps": 5, "lr_schedule": "cosine", "lr_final_ratio": 0.1}),
])
def test_interrupted_and_resumed_equals_uninterrupted(tmp_path, model, extra):
    full = train(tiny(tmp_path / "full", model, **extra))

    def crash(step, event):
        if step == 13:  # after the checkpoint at step 8, before the one at 16
            raise KeyboardInterrupt

    cfg = tiny(tmp_path / "cut", model, **extra)
    with pytest.raises(KeyboardInterrupt):
        train(cfg, callback=crash)
    assert load_checkpoint(tmp_path / "cut" / "checkpoint.pt")["step"] == 8
    resumed = train(cfg, resume=True)
    assert_same(weights(full.model), weights(resumed.model))
    assert strip_time(full.records) == strip_time(resumed.records)
    # the caller's global generator is not touched by training
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    train(tiny(tmp_path / "again", model, steps=2, **extra))
    assert torch.equal(torch.rand(3), expected)


def test_resume_refuses_a_changed_config(tmp_path):
    train(tiny(tmp_path, steps=8))
    with pytest.raises(ValueError, match=r"train\.lr differs from the checkpoint"):
        train(tiny(tmp_path, steps=16, lr=0.01), resume=True)
    more = train(tiny(tmp_path, steps=16), resume=True)  # more steps is fine
    assert more.step == 16


def test_learning_rate_100x_too_high_stops_cleanly(tmp_path):
    # plain SGD at lr 1.0 (100x a working 1e-2) on the VAE: the loss explodes
    cfg = tiny(tmp_path, optimizer="sgd", lr=1.0, checkpoint_every=2, eval_every=2)
    with pytest.raises(NonFiniteLossError, match=r"non-finite .* at step (\d+).*last good "
                                                 r"checkpoint .* is kept"):
        train(cfg)
    ck = load_checkpoint(tmp_path / "checkpoint.pt")
    assert 0 < ck["step"] < cfg.train.steps
    assert all(torch.isfinite(v).all() for v in ck["model"].values())
    # exit status 1 from the command line, with the same message
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(json.loads(json.dumps({
        "model": {"name": "vae", "latent_dim": 2, "hidden": [16]},
        "data": {"name": "digits", "binarize": True},
        "train": {"steps": 24, "batch_size": 32, "optimizer": "sgd", "lr": 1.0,
                  "progress": False, "eval_size": 64},
        "out_dir": str(tmp_path / "cli")}))))
    assert train_main(["--config", str(path)]) == 3  # EXIT_DIVERGED


def test_checkpoint_write_is_atomic(tmp_path, monkeypatch):
    path = tmp_path / "checkpoint.pt"
    ckpt_mod.save_checkpoint(path, {"step": 1, "w": torch.ones(3)})

    def torn_save(obj, fh):
        fh.write(b"half a checkpoint")
        raise OSError("disk full")

    monkeypatch.setattr(ckpt_mod.torch, "save", torn_save)
    with pytest.raises(OSError):
        ckpt_mod.save_checkpoint(path, {"step": 2, "w": torch.zeros(3)})
    assert load_checkpoint(path)["step"] == 1
    assert [p.name for p in tmp_path.iterdir()] == ["checkpoint.pt"]  # no temp file left


def test_batch_size_one_and_toy_data(tmp_path):
    res = train(tiny(tmp_path / "b1", batch_size=1, steps=5, eval_every=5))
    assert all(math.isfinite(v) for v in res.records[-1].values())
    raw = {"model": {"name": "vae", "latent_dim": 2, "hidden": [16], "likelihood": "gaussian",
                     "iwae_k": 4},
           "data": {"name": "eight_gaussians", "num_train": 256, "num_test": 64},
           "train": {"steps": 4, "batch_size": 16, "eval_every": 2, "progress": False},
           "out_dir": str(tmp_path / "toy")}
    res = train(build_config(raw))
    assert res.model.sample(5).shape == (5, 2)


def test_cuda_request_without_cuda_names_the_key(tmp_path):
    if torch.cuda.is_available():
        pytest.skip("CUDA is available here")
    with pytest.raises(ValueError, match=r"train\.device"):
        train(tiny(tmp_path, device="cuda"))


def test_cli_train_then_sample(tmp_path, capsys):
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump({
        "model": {"name": "vae", "latent_dim": 2, "hidden": [16], "iwae_k": 4},
        "data": {"name": "digits", "binarize": True},
        "train": {"steps": 4, "batch_size": 16, "eval_size": 32, "progress": False},
        "out_dir": str(tmp_path / "run")}))
    assert train_main(["--config", str(path), "--set", "train.steps=3", "--device", "cpu"]) == 0
    assert load_checkpoint(tmp_path / "run" / "checkpoint.pt")["step"] == 3
    assert train_main(["--config", str(path), "--set", "train.stepz=3"]) == 2
    assert "train.stepz: unknown key" in capsys.readouterr().err
    ck = str(tmp_path / "run" / "checkpoint.pt")
    assert sample_main(["--checkpoint", ck, "--num", "9", "--out", str(tmp_path / "s.pt")]) == 0
    s = torch.load(tmp_path / "s.pt")
    assert s.shape == (9, 1, 8, 8) and s.min() >= 0 and s.max() <= 1
    assert sample_main(["--checkpoint", ck, "--num", "9", "--out", str(tmp_path / "s.png")]) == 0
    assert (tmp_path / "s.png").read_bytes()[:4] == b"\x89PNG"
    assert sample_main(["--checkpoint", ck, "--num", "9", "--out", str(tmp_path / "s.jpg")]) == 2


def test_ema_weights_are_kept_and_loaded(tmp_path):
    from diffusion_course.train.sample import load_trained

    res = train(tiny(tmp_path, steps=3, eval_every=3, ema_decay=0.5))
    ck = load_checkpoint(tmp_path / "checkpoint.pt")
    raw, ema = ck["model"], ck["ema"]
    # EMA after 3 steps: 0.125 w0 + 0.125 w1 + 0.25 w2 + 0.5 w3 differs from w3
    assert any(not torch.equal(raw[k], ema[k]) for k in raw)
    assert_same(weights(res.model), ema)  # train() returns the EMA model
    model, _ = load_trained(tmp_path / "checkpoint.pt")
    assert_same(weights(model), ema)
    model, _ = load_trained(tmp_path / "checkpoint.pt", use_ema=False)
    assert_same(weights(model), raw)


@pytest.mark.parametrize("schedule", ["constant", "cosine", "linear"])
def test_learning_rate_schedules_follow_their_formulas(tmp_path, schedule):
    """torch.optim.lr_scheduler gives lr (s+1)/W * lr0 in the warm-up, then the decay."""
    from diffusion_course.train.schedule import build_optimizer, build_scheduler

    cfg = tiny(tmp_path, steps=20, warmup_steps=4, lr=0.1, lr_schedule=schedule,
               lr_final_ratio=0.2)
    opt = build_optimizer(cfg, [torch.nn.Parameter(torch.zeros(1))])
    sched = build_scheduler(cfg, opt)
    lo, decay = 0.1 * 0.2, 20 - 4
    for s in range(20):
        lr = opt.param_groups[0]["lr"]
        k = s - 4
        if s < 4:
            want = 0.1 * (s + 1) / 4
        elif schedule == "cosine":
            want = lo + (0.1 - lo) * (1 + math.cos(math.pi * k / decay)) / 2
        elif schedule == "linear":
            want = 0.1 * (1 + (0.2 - 1) * k / decay)
        else:
            want = 0.1
        assert lr == pytest.approx(want, rel=1e-9), (s, lr, want)
        opt.step()
        sched.step()


def test_ema_is_the_average_of_the_weights_after_each_step(tmp_path):
    """AveragedModel's EMA with decay d, seeded with the initial weights w0:
    after 3 steps it is d^3 w0 + d^2 (1-d) w1 + d (1-d) w2 + (1-d) w3."""
    from diffusion_course.models.registry import build_model
    from diffusion_course.train.loop import _mix

    cfg = tiny(tmp_path / "w", steps=3, eval_every=3)
    torch.manual_seed(_mix(cfg.train.seed, 0))
    w = [build_model(cfg.model_name, cfg.model, (1, 8, 8)).state_dict()]
    for n in (1, 2, 3):  # the run is deterministic: the raw weights after n steps
        train(tiny(tmp_path / f"w{n}", steps=n, eval_every=n))
        w.append(load_checkpoint(tmp_path / f"w{n}" / "checkpoint.pt")["model"])
    d = 0.5
    train(tiny(tmp_path / "ema", steps=3, eval_every=3, ema_decay=d))
    ck = load_checkpoint(tmp_path / "ema" / "checkpoint.pt")
    assert ck["ema_n"] == 4  # the initial weights and one update per step
    coef = [d ** 3, d ** 2 * (1 - d), d * (1 - d), 1 - d]
    for key, value in ck["ema"].items():
        if value.is_floating_point() and key in dict(build_model(
                cfg.model_name, cfg.model, (1, 8, 8)).named_parameters()):
            want = sum(c * wi[key] for c, wi in zip(coef, w))
            torch.testing.assert_close(value, want, rtol=1e-5, atol=1e-6)
        assert torch.equal(ck["model"][key], w[3][key]) or not value.is_floating_point()
